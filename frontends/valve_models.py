"""Valve model clouds for the IEA registration (seed 000 registers detected valves against
point-cloud models of 2-way and 3-way valves).

The shipped models (``frontends/valve_models/valve_2way.ply``, ``valve_3way.ply``) are the
simulator's own valve geometry (``sim.sensors.world_pipes``) seen from above, as a downward
stereo rig sees it, at unit pipe diameter in the valve frame: x = flow axis, z = stem (up),
origin = valve centre. Registration scales them by the diameter of the pipe the valve sits on.

Regenerate with ``python -m frontends.valve_models`` (needs the ``sim`` package; the frontend
itself only reads the PLY files).
"""

from __future__ import annotations

from functools import cache
from pathlib import Path

import numpy as np

MODEL_DIR = Path(__file__).with_name("valve_models")
VALVE_TYPES = ("2way", "3way")
MODEL_POINTS = 800  # as the authors' five models


@cache
def load_valve_model(valve_type: str) -> np.ndarray:
    """The (N, 3) model cloud of ``valve_type`` ("2way" | "3way") at unit pipe diameter."""
    if valve_type not in VALVE_TYPES:
        raise ValueError(f"valve model: unknown valve type {valve_type!r}, expected {VALVE_TYPES}")
    import open3d as o3d

    path = MODEL_DIR / f"valve_{valve_type}.ply"
    if not path.is_file():
        raise FileNotFoundError(
            f"{path}: valve model missing (run python -m frontends.valve_models)"
        )
    points = np.asarray(o3d.io.read_point_cloud(str(path)).points)
    if len(points) == 0:
        raise ValueError(f"{path}: valve model has no points")
    points.setflags(write=False)
    return points


def valve_model_points(valve_type: str, port_side: float = 1.0) -> np.ndarray:
    """The model cloud of ``valve_type`` with a 3-way valve's third port on the side
    ``port_side`` (+1: +y of the valve frame, as stored; -1: mirrored to -y)."""
    points = load_valve_model(valve_type)
    return points if port_side > 0 else points * np.array([1.0, -1.0, 1.0])


def render_valve_model(valve_type: str, seed: int = 0, grid: int = 160) -> np.ndarray:
    """Ray-cast the simulator's valve (unit pipe diameter, with a short stub of each joined
    pipe removed) straight down from above; returns :data:`MODEL_POINTS` surface points."""
    from frontends.observations import PointKind
    from landmarks.types import MapPoint, PipeRun
    from sim.sensors.labels import LabelClass
    from sim.sensors.scene import LabelledScene
    from sim.sensors.world_pipes import _valve

    axis = np.array([1.0, 0.0, 0.0])
    point = MapPoint("valve", PointKind.VALVE, np.zeros(3),
                     attributes={"valve_type": valve_type, "axis_world": axis.tolist()})
    joined = [(PipeRun("a", np.zeros(3), axis, 1.0), axis),
              (PipeRun("b", np.zeros(3), -axis, 1.0), -axis)]
    if valve_type == "3way":
        side = np.array([0.0, 1.0, 0.0])
        joined.append((PipeRun("c", np.zeros(3), side, 1.0), side))
    scene = LabelledScene(threads=1)
    for mesh in _valve(point, joined, segments=32):
        scene.add(mesh, LabelClass.VALVE, 1)
    span = np.linspace(-1.8, 1.8, grid)
    gx, gy = np.meshgrid(span, span)
    origins = np.stack([gx.ravel(), gy.ravel(), np.full(gx.size, 5.0)], axis=1)
    hits = scene.cast(origins, np.tile([0.0, 0.0, -1.0], (len(origins), 1)))
    points = hits.points[hits.hit]
    rng = np.random.default_rng(seed)
    return points[rng.choice(len(points), min(MODEL_POINTS, len(points)), replace=False)]


def write_models() -> list[Path]:
    """Render and write both shipped model clouds; returns their paths."""
    import open3d as o3d

    from slam.runfolder import atomic_write_bytes

    MODEL_DIR.mkdir(exist_ok=True)
    written = []
    for valve_type in VALVE_TYPES:
        cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(render_valve_model(valve_type)))
        path = MODEL_DIR / f"valve_{valve_type}.ply"
        tmp = path.with_suffix(".tmp.ply")
        o3d.io.write_point_cloud(str(tmp), cloud, write_ascii=True)
        atomic_write_bytes(path, tmp.read_bytes())
        tmp.unlink()
        written.append(path)
    return written


if __name__ == "__main__":
    for written_path in write_models():
        print(written_path)
