"""Mesh of a fish-farm net panel: a square twine grid of the configured cell size (seed 003:
1.5 cm) with mild out-of-plane billowing and the ground-truth holes cut out.

Each twine between two knots is a flat ribbon of the twine's thickness lying in the (deformed)
panel surface; a hole removes every twine piece whose middle lies inside its circle, which
leaves the ragged edge of a real tear.
"""

from __future__ import annotations

import numpy as np

from frontends.observations import PointKind
from landmarks.types import LandmarkMap, NetPanel
from sim.sensors.meshes import Mesh
from sim.sensors.vectors import rotate


def panel_frame(panel: NetPanel) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``(centre, u, v, n)``: the panel centre, its width and height axes (as ``sim.layout``
    defines them) and its unit normal."""
    if panel.center_world is None:
        raise ValueError(f"net panel {panel.id!r}: center_world is needed to build its mesh")
    u, v = panel.axes_world()
    return np.asarray(panel.center_world, float), u, v, np.cross(u, v)


def panel_holes(gt_map: LandmarkMap, panel: NetPanel) -> list[tuple[int, np.ndarray, float]]:
    """The holes of ``panel``: ``(index in gt_map.points, centre, radius)``."""
    holes = []
    for index, point in enumerate(gt_map.points):
        if point.kind != PointKind.HOLE or point.attributes.get("panel", panel.id) != panel.id:
            continue
        holes.append(
            (index, np.asarray(point.p_world, float), float(point.attributes["diameter_m"]) / 2)
        )
    return holes


def billow(s: np.ndarray, t: np.ndarray, amplitude: float) -> np.ndarray:
    """Out-of-plane displacement at normalised panel coordinates ``s, t`` in [0, 1]: a bulge
    pinned at the frame plus a long ripple (current on a moored panel)."""
    bulge = np.sin(np.pi * s) * np.sin(np.pi * t)
    ripple = np.sin(2.0 * np.pi * (1.3 * s + 0.6 * t) + 0.7) * np.sin(np.pi * s)
    return amplitude * (0.75 * bulge + 0.25 * ripple)


def billowed(panel: NetPanel, p_world: np.ndarray, amplitude: float) -> np.ndarray:
    """Points (N, 3) of the panel's plane moved onto its billowed surface (as the mesh and
    :func:`twine_coverage` draw it)."""
    width, height = map(float, panel.size_m)
    centre, u, v, n = panel_frame(panel)
    rel = np.asarray(p_world, float) - centre
    return p_world + billow(rel @ u / width + 0.5, rel @ v / height + 0.5, amplitude)[:, None] * n


def net_panel_mesh(
    panel: NetPanel,
    holes: list[tuple[int, np.ndarray, float]],
    cell_m: float,
    twine_m: float,
    deformation_m: float,
) -> Mesh:
    """The twine grid of ``panel`` (needs ``size_m``) with ``holes`` cut out (the pieces
    :func:`hole_tables` marks)."""
    if panel.size_m is None:
        raise ValueError(f"net panel {panel.id!r}: size_m is needed to build its mesh")
    width, height = panel.size_m
    centre, u, v, n = panel_frame(panel)
    removed_h, removed_v, _ = hole_tables(panel, holes, cell_m, margin_cells=0.0)
    nv, nu = removed_v.shape[0], removed_h.shape[1]
    S, T = np.meshgrid(np.linspace(0.0, 1.0, nu + 1), np.linspace(0.0, 1.0, nv + 1))
    knots = (
        centre
        + ((S - 0.5) * width)[..., None] * u
        + ((T - 0.5) * height)[..., None] * v
        + billow(S, T, deformation_m)[..., None] * n
    )  # (rows, columns, 3)
    # Twines along u, one per knot row; then along v, one per knot column.
    rows = _ribbons(knots, v * twine_m / 2, ~removed_h)
    columns = _ribbons(knots.transpose(1, 0, 2), u * twine_m / 2, ~removed_v.T)
    return Mesh(
        np.concatenate([rows.vertices, columns.vertices]),
        np.concatenate([rows.triangles, columns.triangles + len(rows.vertices)]),
    )


def _ribbons(centres: np.ndarray, half_width: np.ndarray, keep: np.ndarray) -> Mesh:
    """Flat ribbons along each line of knot ``centres`` (lines, knots, 3), keeping the pieces
    between consecutive knots where ``keep`` (lines, knots - 1) is set."""
    lines, count = centres.shape[:2]
    vertices = np.concatenate(
        [(centres - half_width).reshape(-1, 3), (centres + half_width).reshape(-1, 3)]
    )
    line, knot = np.meshgrid(np.arange(lines), np.arange(count - 1), indexing="ij")
    a = (line * count + knot)[keep]
    b = a + 1
    c, d = a + lines * count, b + lines * count
    triangles = np.concatenate([np.stack([a, b, d], 1), np.stack([a, d, c], 1)])
    return Mesh(vertices, triangles.astype(np.int64))


def hole_tables(
    panel: NetPanel, holes: list[tuple[int, np.ndarray, float]], cell_m: float, margin_cells: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Lookup tables of a panel's twine grid: ``removed_h`` (rows + 1, cols) and ``removed_v``
    (rows, cols + 1) mark twine pieces cut by a hole (middle-in-circle, as the mesh), and
    ``hole_of_cell`` (rows, cols) the hole (index in ``holes``, -1 none) within
    ``margin_cells`` of each cell centre."""
    width, height = panel.size_m
    centre, u, v, _ = panel_frame(panel)
    nu, nv = max(1, round(width / cell_m)), max(1, round(height / cell_m))
    step_u, step_v = width / nu, height / nv
    removed_h = np.zeros((nv + 1, nu), bool)
    removed_v = np.zeros((nv, nu + 1), bool)
    hole_of_cell = np.full((nv, nu), -1, np.int64)
    rows_h, cols_h = np.meshgrid(np.arange(nv + 1), np.arange(nu) + 0.5, indexing="ij")
    rows_v, cols_v = np.meshgrid(np.arange(nv) + 0.5, np.arange(nu + 1), indexing="ij")
    rows_c, cols_c = np.meshgrid(np.arange(nv) + 0.5, np.arange(nu) + 0.5, indexing="ij")
    for k, (_, hole_centre, radius) in enumerate(holes):
        ha = (hole_centre - centre) @ u + width / 2
        hb = (hole_centre - centre) @ v + height / 2
        removed_h |= np.hypot(cols_h * step_u - ha, rows_h * step_v - hb) < radius
        removed_v |= np.hypot(cols_v * step_u - ha, rows_v * step_v - hb) < radius
        near = np.hypot(cols_c * step_u - ha, rows_c * step_v - hb) < radius + margin_cells * step_u
        hole_of_cell[near] = k
    return removed_h, removed_v, hole_of_cell


def twine_coverage(
    panel: NetPanel,
    holes: list[tuple[int, np.ndarray, float]],
    tables: tuple[np.ndarray, np.ndarray, np.ndarray],
    cell_m: float,
    twine_m: float,
    deformation_m: float,
    origin: np.ndarray,
    directions: np.ndarray,
    pixel_angle_rad: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Analytic, anti-aliased counterpart of :func:`net_panel_mesh` for a camera: the fraction
    of each pixel's footprint covered by twine, the distance to the net along each ray (inf
    where a ray misses the panel) and the index of the hole (in ``holes``) each ray passes
    through (-1: none).

    ``directions`` (N, 3) are unit rays from ``origin``; ``pixel_angle_rad`` is the angle one
    pixel subtends; ``tables`` are the panel's :func:`hole_tables` (with a margin of at least
    one cell). A ray meets the billowed surface after one fixed-point step from the plane (the
    billowing is smooth and centimetres deep). A twine of width ``w`` at distance ``x`` from the
    footprint centre covers ``overlap([x - f/2, x + f/2], [-w/2, w/2]) / f`` of a footprint of
    size ``f``.
    """
    width, height = map(float, panel.size_m)
    centre, u, v, n = panel_frame(panel)
    removed_h, removed_v, hole_of_cell = tables
    nv, nu = hole_of_cell.shape
    step_u, step_v = width / nu, height / nv
    # Everything per ray in panel coordinates, float32 1-D arrays (the camera has 300k rays);
    # the scalars as Python floats, as numpy ones would promote the arrays to float64.
    d_u, d_v, d_n = rotate(
        np.asarray(directions, np.float32), np.stack([u, v, n]).astype(np.float32)
    ).T
    o_u, o_v, o_n = ((np.asarray(origin, float) - centre) @ np.stack([u, v, n], 1)).tolist()
    facing = np.abs(d_n) > 1e-6
    inv_n = np.where(facing, 1.0 / np.where(facing, d_n, 1.0), 0.0).astype(np.float32)
    t = -o_n * inv_n
    w = billow((o_u + t * d_u) / width + 0.5, (o_v + t * d_v) / height + 0.5, deformation_m)
    t = (w - o_n) * inv_n
    a = o_u + t * d_u + width / 2  # from the panel's lower-left corner
    b = o_v + t * d_v + height / 2
    inside = facing & (t > 0.0) & (a >= 0.0) & (a < width) & (b >= 0.0) & (b < height)
    footprint = np.maximum(t * pixel_angle_rad / np.maximum(np.abs(d_n), 0.2), 1e-6)

    def lines(x: np.ndarray, step: float) -> tuple[np.ndarray, np.ndarray]:
        nearest = np.round(x / step)
        distance = np.abs(x - nearest * step)
        low = np.maximum(distance - footprint / 2, -twine_m / 2)
        high = np.minimum(distance + footprint / 2, twine_m / 2)
        return np.clip((high - low) / footprint, 0.0, 1.0), nearest

    cover_h, row = lines(b, step_v)  # twines along u, one per knot row
    cover_v, col = lines(a, step_u)  # twines along v, one per knot column
    cell_i = np.clip(np.where(inside, a / step_u, 0), 0, nu - 1).astype(np.int64)
    cell_j = np.clip(np.where(inside, b / step_v, 0), 0, nv - 1).astype(np.int64)
    row = np.clip(np.where(inside, row, 0), 0, nv).astype(np.int64)
    col = np.clip(np.where(inside, col, 0), 0, nu).astype(np.int64)
    cover_h = np.where(removed_h[row, cell_i], 0.0, cover_h)
    cover_v = np.where(removed_v[cell_j, col], 0.0, cover_v)
    coverage = 1.0 - (1.0 - cover_h) * (1.0 - cover_v)
    # Exact outline test only for rays near a hole.
    candidate = hole_of_cell[cell_j, cell_i]
    in_hole = np.full(len(t), -1, np.int64)
    for k, (_, hole_centre, radius) in enumerate(holes):
        near = np.flatnonzero(inside & (candidate == k))
        ha = (hole_centre - centre) @ u + width / 2
        hb = (hole_centre - centre) @ v + height / 2
        in_hole[near[np.hypot(a[near] - ha, b[near] - hb) < radius]] = k
    return np.where(inside, coverage, 0.0), np.where(inside, t, np.inf), in_hole
