"""Triangle-mesh primitives in numpy (vertices ``(N, 3)`` metres, triangles ``(M, 3)`` indices).

Kept in numpy rather than open3d's legacy ``TriangleMesh.create_*`` so that every primitive can
be placed, deformed and labelled per triangle before it goes into the ray-casting scene.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class Mesh:
    """A triangle mesh: ``vertices`` (N, 3) float64 and ``triangles`` (M, 3) int64."""

    vertices: np.ndarray
    triangles: np.ndarray

    @property
    def n_triangles(self) -> int:
        """Number of triangles."""
        return len(self.triangles)


def merge(meshes: list[Mesh]) -> Mesh:
    """One mesh holding all of ``meshes`` (triangle order preserved)."""
    offsets = np.cumsum([0] + [len(m.vertices) for m in meshes[:-1]])
    vertices = np.concatenate([m.vertices for m in meshes])
    triangles = np.concatenate([m.triangles + off for m, off in zip(meshes, offsets, strict=True)])
    return Mesh(vertices, triangles)


def orthonormal_basis(axis: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors ``(u, v)`` completing ``axis`` (unit) to a right-handed frame."""
    axis = np.asarray(axis, dtype=float)
    helper = np.array([0.0, 0.0, 1.0]) if abs(axis[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    u = np.cross(axis, helper)
    u /= np.linalg.norm(u)
    return u, np.cross(axis, u)


def grid_triangles(rows: int, cols: int, wrap: bool) -> np.ndarray:
    """Triangles of a ``rows x cols`` vertex grid (row-major); ``wrap`` closes the columns
    (a tube)."""
    c_end = cols if wrap else cols - 1
    r, c = np.meshgrid(np.arange(rows - 1), np.arange(c_end), indexing="ij")
    a = r * cols + c
    b = r * cols + (c + 1) % cols
    d = (r + 1) * cols + c
    e = (r + 1) * cols + (c + 1) % cols
    quads = np.stack([a, b, e, d], axis=-1).reshape(-1, 4)
    return np.concatenate([quads[:, [0, 1, 2]], quads[:, [0, 2, 3]]]).astype(np.int64)


def tube(
    p0: np.ndarray, p1: np.ndarray, radius: float, segments: int = 24, capped: bool = False
) -> Mesh:
    """A cylinder of ``radius`` from ``p0`` to ``p1``; ``capped`` closes both ends with discs."""
    p0, p1 = np.asarray(p0, float), np.asarray(p1, float)
    axis = p1 - p0
    axis /= np.linalg.norm(axis)
    u, v = orthonormal_basis(axis)
    angles = np.linspace(0.0, 2.0 * np.pi, segments, endpoint=False)
    ring = radius * (np.cos(angles)[:, None] * u + np.sin(angles)[:, None] * v)
    vertices = np.concatenate([p0 + ring, p1 + ring])
    triangles = grid_triangles(2, segments, wrap=True)
    mesh = Mesh(vertices, triangles)
    if capped:
        mesh = merge([mesh, disc(p0, -axis, radius, segments), disc(p1, axis, radius, segments)])
    return mesh


def disc(center: np.ndarray, normal: np.ndarray, radius: float, segments: int = 24) -> Mesh:
    """A flat disc (triangle fan) of ``radius`` facing ``normal``."""
    u, v = orthonormal_basis(np.asarray(normal, float) / np.linalg.norm(normal))
    angles = np.linspace(0.0, 2.0 * np.pi, segments, endpoint=False)
    rim = center + radius * (np.cos(angles)[:, None] * u + np.sin(angles)[:, None] * v)
    vertices = np.concatenate([np.asarray(center, float)[None], rim])
    idx = np.arange(segments)
    triangles = np.stack([np.zeros(segments, int), 1 + idx, 1 + (idx + 1) % segments], axis=1)
    return Mesh(vertices, triangles.astype(np.int64))


def ellipsoid(
    center: np.ndarray,
    radii: np.ndarray,
    rotation: np.ndarray | None = None,
    rings: int = 10,
    segments: int = 20,
    roughness: float = 0.0,
    rng: np.random.Generator | None = None,
) -> Mesh:
    """A UV ellipsoid with semi-axes ``radii`` rotated by ``rotation`` (3x3); ``roughness``
    perturbs each vertex radially by that fraction (for rocks; needs ``rng``)."""
    theta = np.linspace(0.0, np.pi, rings + 1)[1:-1]
    phi = np.linspace(0.0, 2.0 * np.pi, segments, endpoint=False)
    t, p = np.meshgrid(theta, phi, indexing="ij")
    unit = np.stack([np.sin(t) * np.cos(p), np.sin(t) * np.sin(p), np.cos(t)], -1).reshape(-1, 3)
    unit = np.concatenate([unit, [[0.0, 0.0, 1.0], [0.0, 0.0, -1.0]]])
    scale = np.ones(len(unit))
    if roughness > 0.0:
        if rng is None:
            raise ValueError("ellipsoid: roughness > 0 needs an rng")
        scale = 1.0 + roughness * rng.uniform(-1.0, 1.0, len(unit))
    local = unit * np.asarray(radii, float) * scale[:, None]
    rotation = np.eye(3) if rotation is None else np.asarray(rotation, float)
    vertices = local @ rotation.T + np.asarray(center, float)
    body = grid_triangles(rings - 1, segments, wrap=True)
    top, bottom = len(unit) - 2, len(unit) - 1
    idx = np.arange(segments)
    last = (rings - 2) * segments
    cap_top = np.stack([np.full(segments, top), (idx + 1) % segments, idx], axis=1)
    cap_bottom = np.stack([np.full(segments, bottom), last + idx, last + (idx + 1) % segments], 1)
    return Mesh(vertices, np.concatenate([body, cap_top, cap_bottom]).astype(np.int64))


def box(center: np.ndarray, half_extents: np.ndarray, rotation: np.ndarray | None = None) -> Mesh:
    """A box with ``half_extents`` along the columns of ``rotation`` (3x3), centred at
    ``center``."""
    corners = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], float)
    rotation = np.eye(3) if rotation is None else np.asarray(rotation, float)
    vertices = (corners * np.asarray(half_extents, float)) @ rotation.T + np.asarray(center, float)
    faces = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    triangles = [(a, b, c) for a, b, c, _ in faces] + [(a, c, d) for a, _, c, d in faces]
    return Mesh(vertices, np.asarray(triangles, dtype=np.int64))
