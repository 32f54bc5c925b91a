"""The rerun recording of a run (``recording.rrd``), written without a viewer or network.

Entity layout (transforms on parents, data on children; one entity per landmark class):

- ``map``: the world frame, ENU (``ViewCoordinates.RIGHT_HAND_Z_UP``), static;
- ``map/trajectory/<name>``: the whole path as a static line strip, and
  ``map/trajectory/<name>/position``: the position over time (``send_columns``, one batch);
- ``map/body/<name>``: ``world_T_body`` over time as a Transform3D (a moving axis triad);
- ``map/landmarks/<class>`` and ``map/ground_truth/<class>``: the final map, static; point
  classes as Points3D with their ids as labels, ``pipe_run`` and ``panel`` as line strips;
- ``map/sensors/<sensor>`` (Transform3D ``world_T_sensor``) with ``.../points`` under it, and
  ``sensors/<sensor>/image``: every ``frame_stride``-th sensor frame on the ``time`` line.

The ``time`` timeline holds the integer-nanosecond stamps as timestamps.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from eval.trajectory import Trajectory
from landmarks.export import CLASS_COLORS, panel_corners
from landmarks.types import LandmarkMap
from slam.runfolder import atomic_temp_path

TIMELINE = "time"
TRAJECTORY_COLORS = {"gt": (0.1, 0.1, 0.1), "dr": (0.85, 0.2, 0.2), "slam": (0.1, 0.4, 0.9)}
_OTHER_COLOR = (0.5, 0.5, 0.5)


@dataclass(frozen=True)
class SensorFrame:
    """One sensor frame to show: an image, or points in the sensor frame with the sensor pose."""

    stamp_ns: int
    sensor: str
    image: np.ndarray | None = None  # (H, W) or (H, W, 3) uint8
    points_sensor: np.ndarray | None = None  # (N, 3) metres, sensor frame
    world_T_sensor: np.ndarray | None = None  # (4, 4), needed with points_sensor


def _rgb8(color: tuple[float, float, float]) -> list[int]:
    return [round(255 * c) for c in color]


def _time_column(stamps_ns: np.ndarray):
    import rerun as rr

    stamps = np.asarray(stamps_ns, np.int64).astype("datetime64[ns]")  # exact, no float seconds
    return rr.TimeColumn(TIMELINE, timestamp=stamps)


def _log_trajectory(rec, name: str, trajectory: Trajectory) -> None:
    import rerun as rr

    color = _rgb8(TRAJECTORY_COLORS.get(name, _OTHER_COLOR))
    rec.log(f"map/trajectory/{name}", rr.LineStrips3D([trajectory.positions], colors=[color]),
            static=True)
    times = [_time_column(trajectory.stamps_ns)]
    rec.send_columns(f"map/trajectory/{name}/position", indexes=times,
                     columns=rr.Points3D.columns(positions=trajectory.positions))
    rec.send_columns(
        f"map/body/{name}", indexes=times,
        columns=rr.Transform3D.columns(translation=trajectory.positions,
                                       quaternion=trajectory.quaternions_xyzw()),
    )
    rec.log(f"map/body/{name}", rr.TransformAxes3D(0.5), static=True)


def _log_map(rec, root: str, landmark_map: LandmarkMap) -> None:
    import rerun as rr

    kinds = sorted({str(p.kind) for p in landmark_map.points})
    for kind in kinds:
        points = [p for p in landmark_map.points if str(p.kind) == kind]
        rec.log(f"{root}/{kind}", rr.Points3D(
            [p.p_world for p in points], labels=[p.id for p in points],
            colors=[_rgb8(CLASS_COLORS[kind])], radii=[0.08],
        ), static=True)
    if landmark_map.pipe_runs:
        runs = landmark_map.pipe_runs
        rec.log(f"{root}/pipe_run", rr.LineStrips3D(
            [[r.p0_world, r.p1_world] for r in runs], labels=[r.id for r in runs],
            radii=[max(r.diameter_m, 0.01) / 2 for r in runs],
            colors=[_rgb8(CLASS_COLORS["pipe_run"])],
        ), static=True)
    outlines = [(p.id, panel_corners(p)) for p in landmark_map.planes]
    outlines = [(i, c) for i, c in outlines if c is not None]
    if outlines:
        rec.log(f"{root}/panel", rr.LineStrips3D(
            [np.vstack([c, c[:1]]) for _, c in outlines], labels=[i for i, _ in outlines],
            colors=[_rgb8(CLASS_COLORS["panel"])],
        ), static=True)


def _log_frames(rec, frames: Sequence[SensorFrame], stride: int) -> None:
    import rerun as rr

    by_sensor: dict[str, list[SensorFrame]] = {}
    for frame in frames:
        by_sensor.setdefault(frame.sensor, []).append(frame)
    for sensor, sensor_frames in by_sensor.items():
        for frame in sorted(sensor_frames, key=lambda f: f.stamp_ns)[::stride]:
            rec.set_time(TIMELINE, timestamp=np.datetime64(int(frame.stamp_ns), "ns"))
            if frame.image is not None:
                rec.log(f"sensors/{sensor}/image", rr.Image(frame.image))
            if frame.points_sensor is not None:
                if frame.world_T_sensor is None:
                    raise ValueError(f"sensor frame {sensor}@{frame.stamp_ns}: points need "
                                     "world_T_sensor")
                pose = np.asarray(frame.world_T_sensor, float)
                rec.log(f"map/sensors/{sensor}",
                        rr.Transform3D(translation=pose[:3, 3], mat3x3=pose[:3, :3]))
                rec.log(f"map/sensors/{sensor}/points", rr.Points3D(frame.points_sensor))


def write_recording(
    path: str | Path,
    trajectories: Mapping[str, Trajectory],
    landmark_map: LandmarkMap | None = None,
    ground_truth_map: LandmarkMap | None = None,
    frames: Sequence[SensorFrame] = (),
    frame_stride: int = 10,
    recording_id: str | None = None,
) -> Path:
    """Write ``recording.rrd`` (atomically) from trajectories (``gt``, ``dr``, ``slam``, ...),
    the final map, the ground-truth map and sensor frames (every ``frame_stride``-th per sensor).
    """
    import rerun as rr

    if frame_stride < 1:
        raise ValueError(f"frame_stride must be >= 1, got {frame_stride}")
    path = Path(path)
    tmp = atomic_temp_path(path)
    # A stream of its own, never the global one, and no spawn/connect: a file sink only.
    # No recording properties: they would hold the wall-clock time of writing, not of the run.
    rec = rr.RecordingStream("infraslam", recording_id=recording_id, send_properties=False)
    try:
        rec.save(tmp)
        rec.log("map", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        for name, trajectory in trajectories.items():
            if len(trajectory):
                _log_trajectory(rec, name, trajectory)
        if landmark_map is not None:
            _log_map(rec, "map/landmarks", landmark_map)
        if ground_truth_map is not None:
            _log_map(rec, "map/ground_truth", ground_truth_map)
        _log_frames(rec, frames, frame_stride)
        rec.flush()
        rec.disconnect()  # ends the file sink: the footer is written and the file closed
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    return path
