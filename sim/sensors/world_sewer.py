"""Mesh of a sewer pipe (seed 002: 18-inch concrete): the interior as an oval tube with open
section joints and wall defects, plus the outer wall seen from outside.

Cross-section: r(theta) = R (1 + ovality / 2 cos 2 theta), theta from the horizontal, so the
pipe is squashed vertically (the usual deflection of a buried pipe) and
(Dmax - Dmin) / D = ovality. Defects by ``defect_type``: ``crack`` a narrow groove along the
pipe, ``fracture`` a wider, rougher groove, ``surface_damage`` a rough spalled patch, ``deposit``
a mound on the wall growing into the pipe; anything else is treated as surface damage.
Joint landmarks (``defect_type`` ``joint``, on the axis) label their joint ring.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from frontends.observations import PointKind
from landmarks.types import LandmarkMap, PipeRun
from sim.sensors.appearance import pattern
from sim.sensors.labels import LabelClass
from sim.sensors.meshes import Mesh, grid_triangles, tube


@dataclass(frozen=True)
class SewerGeometry:
    """Parameters of one sewer mesh (lengths in metres)."""

    ovality: float
    joint_spacing_m: float
    joint_gap_m: float
    joint_depth_m: float
    outer_radius_m: float
    facets: int
    ring_step_m: float
    defect_size_m: float  # used when a defect point has no ``size_m`` attribute


def sewer_frame(run: PipeRun) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(axis, horizontal, up)`` unit vectors of a sewer run (theta = 0 is ``horizontal``)."""
    axis = run.direction_world
    horizontal = np.cross([0.0, 0.0, 1.0], axis)
    if np.linalg.norm(horizontal) < 1e-6:
        horizontal = np.array([1.0, 0.0, 0.0])
    horizontal /= np.linalg.norm(horizontal)
    return axis, horizontal, np.cross(axis, horizontal)


def sewer_meshes(
    run: PipeRun, run_index: int, gt_map: LandmarkMap, geometry: SewerGeometry
) -> list[tuple[Mesh, np.ndarray, np.ndarray]]:
    """The interior and outer wall of ``run`` as ``(mesh, per-triangle class, per-triangle
    instance)`` items."""
    axis, horizontal, up = sewer_frame(run)
    p0 = np.asarray(run.p0_world, float)
    radius = run.diameter_m / 2
    rings = max(2, round(run.length_m / geometry.ring_step_m) + 1)
    s = np.linspace(0.0, run.length_m, rings)
    theta = np.linspace(0.0, 2.0 * np.pi, geometry.facets, endpoint=False)
    S, T = np.meshgrid(s, theta, indexing="ij")
    r = radius * (1.0 + geometry.ovality / 2 * np.cos(2.0 * T))
    label = np.full(S.shape, LabelClass.SEWER_WALL, np.uint8)
    instance = np.full(S.shape, run_index + 1, np.uint32)
    # Open joints between sections: a shallow groove all round.
    phase = (
        np.mod(S + geometry.joint_spacing_m / 2, geometry.joint_spacing_m)
        - geometry.joint_spacing_m / 2
    )
    joint = (
        (np.abs(phase) < geometry.joint_gap_m / 2)
        & (geometry.joint_gap_m < S)
        & (run.length_m - geometry.joint_gap_m > S)
    )
    r = np.where(joint, r + geometry.joint_depth_m, r)
    label[joint] = LabelClass.SEWER_JOINT
    instance[joint] = 0
    for index, point in enumerate(gt_map.points):
        if point.kind != PointKind.DEFECT:
            continue
        rel = np.asarray(point.p_world, float) - p0
        s0 = float(rel @ axis)
        lateral = rel - s0 * axis
        if not (0.0 <= s0 <= run.length_m) or np.linalg.norm(lateral) > radius * 1.5:
            continue
        if point.attributes.get("defect_type") == "joint":
            # Joint landmarks sit on the axis at the centre of their joint ring.
            ring = joint & (np.abs(S - s0) < geometry.joint_gap_m)
            instance[ring] = index + 1
            continue
        theta0 = float(np.arctan2(lateral @ up, lateral @ horizontal))
        size = float(point.attributes.get("size_m", geometry.defect_size_m))
        delta, mask = _defect_relief(
            S - s0,
            _wrap(T - theta0) * radius,
            size,
            str(point.attributes.get("defect_type", "")),
            S,
            T,
        )
        r = r + delta
        label[mask] = LabelClass.DEFECT
        instance[mask] = index + 1
    directions = np.cos(T)[..., None] * horizontal + np.sin(T)[..., None] * up
    vertices = (p0 + S[..., None] * axis + r[..., None] * directions).reshape(-1, 3)
    triangles = grid_triangles(rings, geometry.facets, wrap=True)
    # A triangle takes the highest-coded label among its vertices (defect > joint > wall), so
    # a feature narrower than a ring step still labels the triangles it displaces.
    vertex_labels = label.reshape(-1)[triangles]
    pick = np.argmax(vertex_labels, axis=1)
    rows = np.arange(len(triangles))
    tri_label = vertex_labels[rows, pick]
    tri_instance = instance.reshape(-1)[triangles][rows, pick]
    outer = tube(p0, np.asarray(run.p1_world, float), geometry.outer_radius_m, geometry.facets // 2)
    items = [
        (Mesh(vertices, triangles), tri_label, tri_instance),
        (
            outer,
            np.full(outer.n_triangles, LabelClass.SEWER_WALL, np.uint8),
            np.full(outer.n_triangles, run_index + 1, np.uint32),
        ),
    ]
    return items


def _wrap(angle: np.ndarray) -> np.ndarray:
    return (angle + np.pi) % (2.0 * np.pi) - np.pi


def _defect_relief(
    along: np.ndarray, around: np.ndarray, size: float, kind: str, S: np.ndarray, T: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Radial displacement (outward positive) and mask of one defect, from its offsets along
    and around the wall (metres)."""
    texture = pattern(np.stack([S, T * 0.3, np.zeros_like(S)], -1).reshape(-1, 3), 0.02)
    texture = texture.reshape(S.shape)
    if kind in ("crack", "fracture"):
        width = 0.006 if kind == "crack" else 0.02
        depth = 0.006 if kind == "crack" else 0.015
        # A crack wanders around the line along the pipe.
        wander = 0.3 * width * np.sin(along / max(size, 1e-3) * 7.0)
        mask = (np.abs(along) < size / 2) & (np.abs(around - wander) < width / 2 + 0.004)
        return np.where(mask, depth * (1.0 + 0.3 * texture), 0.0), mask
    if kind == "deposit":
        d2 = (along / (size / 2)) ** 2 + (around / (size / 2)) ** 2
        mask = d2 < 1.0
        return np.where(mask, -0.5 * size * (1.0 - d2) * (1.0 + 0.2 * texture), 0.0), mask
    d2 = (along / (size / 2)) ** 2 + (around / (size / 2)) ** 2
    mask = d2 < 1.0
    return np.where(mask, 0.008 * (1.0 + texture), 0.0), mask
