"""recording.rrd: written offline, read back with the rerun SDK."""

from __future__ import annotations

import numpy as np
import pytest
from rerun.chunk import RrdReader

from eval.recording import SensorFrame, write_recording
from eval.trajectory import Trajectory
from frontends.observations import PointKind
from landmarks.types import LandmarkMap, MapPoint, NetPanel, PipeRun


def _trajectory(n: int, offset: float) -> Trajectory:
    poses = np.tile(np.eye(4), (n, 1, 1))
    poses[:, 0, 3] = np.linspace(0.0, 10.0, n) + offset
    return Trajectory(np.arange(n, dtype=np.int64) * 100_000_000, poses)


def _map() -> LandmarkMap:
    return LandmarkMap(
        points=[MapPoint(f"valve-{i}", PointKind.VALVE, np.array([i, 1.0, -2.0])) for i in range(3)]
        + [MapPoint("elbow-0", PointKind.ELBOW, np.array([5.0, 0.0, -2.0]))],
        pipe_runs=[PipeRun("run-0", np.zeros(3), np.array([5.0, 0, -2]), 0.2)],
        planes=[NetPanel("panel-0", np.array([0, 1.0, 0]), 4.0, center_world=np.array([0, 4.0, -2]),
                         size_m=(3.0, 2.0))],
    )


def test_recording_entities(tmp_path):
    frames = [
        SensorFrame(i * 100_000_000, "stereo", image=np.full((8, 12, 3), i, np.uint8),
                    points_sensor=np.random.default_rng(i).normal(size=(20, 3)),
                    world_T_sensor=np.eye(4))
        for i in range(25)
    ]
    path = write_recording(
        tmp_path / "recording.rrd",
        {"gt": _trajectory(50, 0.0), "dr": _trajectory(50, 0.3), "slam": _trajectory(50, 0.1)},
        landmark_map=_map(), ground_truth_map=_map(), frames=frames, frame_stride=10,
        recording_id="test",
    )
    assert [p.name for p in tmp_path.iterdir()] == ["recording.rrd"]  # no temporary left
    reader = RrdReader(path)
    (entry,) = reader.recordings()
    assert entry.application_id == "infraslam"
    entities = set(reader.store().schema().entity_paths())
    for name in ("gt", "dr", "slam"):
        assert {f"/map/trajectory/{name}", f"/map/trajectory/{name}/position",
                f"/map/body/{name}"} <= entities
    for root in ("landmarks", "ground_truth"):
        # One entity per class, never one per landmark.
        assert {e for e in entities if e.startswith(f"/map/{root}/")} == {
            f"/map/{root}/valve", f"/map/{root}/elbow", f"/map/{root}/pipe_run",
            f"/map/{root}/panel"}
    assert {"/map", "/map/sensors/stereo", "/map/sensors/stereo/points",
            "/sensors/stereo/image"} <= entities

    rows: dict[str, int] = {}
    for chunk in reader.stream():
        rows[chunk.entity_path] = rows.get(chunk.entity_path, 0) + chunk.num_rows
        if chunk.entity_path == "/map/trajectory/slam/position":
            assert chunk.timeline_names == ["time"]
    assert rows["/map/trajectory/slam/position"] == 50  # batched: every pose, one time each
    assert rows["/sensors/stereo/image"] == 3  # frames 0, 10 and 20 of 25


def test_points_without_pose_are_refused(tmp_path):
    frame = SensorFrame(0, "lidar", points_sensor=np.zeros((3, 3)))
    with pytest.raises(ValueError, match="need world_T_sensor"):
        write_recording(tmp_path / "recording.rrd", {}, frames=[frame])
    assert list(tmp_path.iterdir()) == []
