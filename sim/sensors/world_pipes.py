"""Meshes of the subsea pipe network: runs as cylinders of their diameter, elbows and tees as
socket fittings, valves as body + stem + lever oriented by ``axis_world``, ``handle_world``
and ``valve_type`` (a 3-way valve has a third port), pipe ends as blind flanges.

Proportions follow the PVC / PE fittings of seed 000's pool and sea trials: sockets and valve
bodies are wider than the pipe they join, the valve handle is a quarter-turn lever.
"""

from __future__ import annotations

import numpy as np

from frontends.observations import PointKind
from landmarks.types import LandmarkMap, MapPoint, PipeRun
from sim.sensors.labels import LabelClass
from sim.sensors.meshes import box, ellipsoid, orthonormal_basis, tube
from sim.sensors.scene import LabelledScene

_NODE_TOLERANCE_M = 0.02


def connected_runs(point: MapPoint, runs: list[PipeRun]) -> list[tuple[PipeRun, np.ndarray]]:
    """Runs ending at ``point`` (by node id, else by position), each with its unit direction
    pointing away from the point."""
    found = []
    for run in runs:
        p0, p1 = np.asarray(run.p0_world, float), np.asarray(run.p1_world, float)
        at0 = run.node0 == point.id or np.linalg.norm(p0 - point.p_world) < _NODE_TOLERANCE_M
        at1 = run.node1 == point.id or np.linalg.norm(p1 - point.p_world) < _NODE_TOLERANCE_M
        if at0:
            found.append((run, run.direction_world))
        elif at1:
            found.append((run, -run.direction_world))
    return found


def add_pipe_network(
    scene: LabelledScene, gt_map: LandmarkMap, runs: list[int], segments: int
) -> None:
    """Add the pipe runs with indices ``runs`` (into ``gt_map.pipe_runs``) and every valve,
    elbow, tee and pipe end joined to them."""
    network = [gt_map.pipe_runs[i] for i in runs]
    for i in runs:
        run = gt_map.pipe_runs[i]
        scene.add(
            tube(run.p0_world, run.p1_world, run.diameter_m / 2, segments), LabelClass.PIPE, i + 1
        )
    builders = {
        PointKind.VALVE: _valve,
        PointKind.ELBOW: _fitting,
        PointKind.TEE: _fitting,
        PointKind.PIPE_END: _pipe_end,
    }
    labels = {
        PointKind.VALVE: LabelClass.VALVE,
        PointKind.ELBOW: LabelClass.ELBOW,
        PointKind.TEE: LabelClass.TEE,
        PointKind.PIPE_END: LabelClass.PIPE_END,
    }
    for index, point in enumerate(gt_map.points):
        if point.kind not in builders:
            continue
        joined = connected_runs(point, network)
        if not joined:
            continue
        for mesh in builders[point.kind](point, joined, segments):
            scene.add(mesh, labels[point.kind], index + 1)


def _fitting(point: MapPoint, joined: list[tuple[PipeRun, np.ndarray]], segments: int) -> list:
    """Elbow or tee: a ball at the node and a socket along every joined run."""
    diameter = max(run.diameter_m for run, _ in joined)
    socket_radius = 0.62 * diameter
    meshes = [ellipsoid(point.p_world, np.full(3, socket_radius), rings=8, segments=segments)]
    for _, direction in joined:
        end = point.p_world + direction * 0.9 * diameter
        meshes.append(tube(point.p_world, end, socket_radius, segments, capped=True))
    return meshes


def _valve(point: MapPoint, joined: list[tuple[PipeRun, np.ndarray]], segments: int) -> list:
    """Valve body along ``axis_world``, a third port for a 3-way valve, stem and handle."""
    diameter = max(run.diameter_m for run, _ in joined)
    axis = np.asarray(point.attributes.get("axis_world", joined[0][1]), float)
    axis /= np.linalg.norm(axis)
    centre = np.asarray(point.p_world, float)
    body_radius = 0.75 * diameter
    meshes = [tube(centre - axis * diameter, centre + axis * diameter, body_radius, segments, True)]
    # The stem points up, square to the body.
    up = np.array([0.0, 0.0, 1.0]) - axis * axis[2]
    up = up / np.linalg.norm(up) if np.linalg.norm(up) > 1e-6 else orthonormal_basis(axis)[0]
    if point.attributes.get("valve_type") == "3way":
        ports = [d for _, d in joined if abs(float(d @ axis)) < 0.9]
        port = ports[0] if ports else np.cross(up, axis)
        meshes.append(tube(centre, centre + port * 1.0 * diameter, 0.6 * diameter, segments, True))
    stem_top = centre + up * (body_radius + 0.5 * diameter)
    meshes.append(tube(centre, stem_top, 0.12 * diameter, 12, capped=True))
    # The quarter-turn lever points along ``handle_world`` (along the axis when open).
    handle = np.asarray(point.attributes.get("handle_world", axis), float)
    handle = handle - up * (handle @ up)
    handle = handle / np.linalg.norm(handle) if np.linalg.norm(handle) > 1e-6 else axis
    rotation = np.column_stack([handle, np.cross(up, handle), up])
    lever = np.array([0.9 * diameter, 0.09 * diameter, 0.05 * diameter])
    meshes.append(box(stem_top + handle * 0.6 * diameter, lever, rotation))
    return meshes


def _pipe_end(point: MapPoint, joined: list[tuple[PipeRun, np.ndarray]], segments: int) -> list:
    """A blind flange closing the pipe end."""
    run, direction = joined[0]
    centre = np.asarray(point.p_world, float)
    return [tube(centre - direction * 0.04, centre, 0.65 * run.diameter_m, segments, capped=True)]
