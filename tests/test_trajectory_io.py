"""Trajectory type and its file formats: exact round trips and clear errors."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from eval.trajectory import (
    Trajectory,
    TrajectoryFormatError,
    format_trajectory,
    read_trajectory,
)


def _random_trajectory(n: int = 50, seed: int = 4) -> Trajectory:
    rng = np.random.default_rng(seed)
    stamps = 1_615_300_348_362_890_959 + np.cumsum(rng.integers(1, 200_000_000, n))
    poses = np.tile(np.eye(4), (n, 1, 1))
    poses[:, :3, :3] = Rotation.random(n, random_state=seed).as_matrix()
    poses[:, :3, 3] = rng.normal(scale=30.0, size=(n, 3))
    return Trajectory(stamps, poses)


@pytest.mark.parametrize("fmt", ["tum", "kitti", "euroc"])
def test_round_trip_is_exact(tmp_path, fmt):
    trajectory = _random_trajectory()
    path = tmp_path / f"t.{fmt}"
    path.write_text(format_trajectory(trajectory, fmt))
    back = read_trajectory(path, fmt)
    if fmt == "kitti":
        assert np.array_equal(back.stamps_ns, np.arange(len(trajectory)) * 1_000_000_000)
        assert np.array_equal(back.poses[:, :3, :], trajectory.poses[:, :3, :])
    else:
        assert np.array_equal(back.stamps_ns, trajectory.stamps_ns)
        assert np.allclose(back.poses, trajectory.poses, atol=1e-15, rtol=0)
        # Writing what was read gives the same text: the file is a fixed point.
        assert format_trajectory(back, fmt) == path.read_text()


def test_tum_keeps_nanoseconds_of_large_stamps(tmp_path):
    path = tmp_path / "t.tum"
    path.write_text("1615300348.362890959 1 2 3 0 0 0 1\n")
    trajectory = read_trajectory(path)
    assert trajectory.stamps_ns[0] == 1_615_300_348_362_890_959
    assert "1615300348.362890959" in format_trajectory(trajectory)


def test_bad_line_names_file_and_line(tmp_path):
    path = tmp_path / "bad.tum"
    path.write_text("# header\n0.0 1 2 3 0 0 0 1\n0.1 1 2 x 0 0 0 1\n")
    with pytest.raises(TrajectoryFormatError, match=r"bad\.tum:3"):
        read_trajectory(path)
    path.write_text("0.0 1 2 3\n")
    with pytest.raises(TrajectoryFormatError, match=r"bad\.tum:1: expected 8 values"):
        read_trajectory(path)
    with pytest.raises(FileNotFoundError, match=r"nope\.tum"):
        read_trajectory(tmp_path / "nope.tum")


def test_path_length_and_positions():
    poses = np.tile(np.eye(4), (3, 1, 1))
    poses[1, :3, 3] = [3.0, 4.0, 0.0]
    poses[2, :3, 3] = [3.0, 4.0, 12.0]
    trajectory = Trajectory(np.array([0, 1, 2]), poses)
    assert trajectory.path_length_m() == pytest.approx(17.0)
    assert trajectory.positions.shape == (3, 3)
