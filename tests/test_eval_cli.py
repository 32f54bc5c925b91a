"""`infraslam eval` and `infraslam compare`: JSON keys, tables, one-line errors."""

from __future__ import annotations

import json

import numpy as np
import pytest
from conftest import real_data, run_cli
from scipy.spatial.transform import Rotation

from eval.trajectory import NS_PER_S, Trajectory, format_trajectory

STATS = {"rmse", "mean", "median", "std", "min", "max"}



def _path(n: int, seed: int, drift_per_step: float) -> Trajectory:
    """A lawnmower-like path at 10 Hz; ``drift_per_step`` adds a random-walk position error."""
    rng = np.random.default_rng(seed)
    yaw = np.cumsum(np.where(np.arange(n) % 100 < 10, np.pi / 10, 0.0))
    poses = np.tile(np.eye(4), (n, 1, 1))
    poses[:, :3, :3] = Rotation.from_euler("z", yaw[:, None]).as_matrix()
    poses[:, 0, 3] = np.cumsum(0.2 * np.cos(yaw))
    poses[:, 1, 3] = np.cumsum(0.2 * np.sin(yaw))
    poses[:, :3, 3] += np.cumsum(rng.normal(0.0, drift_per_step, (n, 3)), axis=0)
    return Trajectory(np.arange(n) * NS_PER_S // 10, poses)


def _write(path, trajectory: Trajectory):
    path.write_text(format_trajectory(trajectory, "tum"))
    return path


def test_eval_json_has_every_key_and_reproduces_evo_on_kitti():
    folder = real_data("trajectories")
    result = run_cli(
        "eval", str(folder / "KITTI_00_gt.txt"), str(folder / "KITTI_00_ORB.txt"),
        "--format", "kitti", "--align", "se3", "--json",
    )
    assert result.returncode == 0, result.stderr
    report = json.loads(result.stdout)
    assert set(report["ate"]) >= STATS and set(report["rpe"]) >= STATS
    assert abs(report["ate"]["rmse"] - 1.3034497145650266) < 1e-6
    assert report["matched"] == 4541 and report["alignment"] == "se3"
    assert report["final_error_percent_of_distance"] > 0.0
    assert report["drift"]["translation_percent"] > 0.0


def test_eval_sim3_json_and_table_euroc_against_tum(tmp_path):
    ref = tmp_path / "gt.csv"
    ref.write_text(format_trajectory(_path(600, 1, 0.0), "euroc"))
    half_scale = _path(600, 2, 0.01).poses.copy()
    half_scale[:, :3, 3] *= 0.5
    est = _write(tmp_path / "est.tum", Trajectory(np.arange(600) * NS_PER_S // 10, half_scale))
    args = ("eval", str(ref), str(est), "--format", "euroc", "--est-format", "tum",
            "--align", "sim3", "--delta", "2", "--delta-unit", "m")
    result = run_cli(*args, "--json")
    assert result.returncode == 0, result.stderr
    report = json.loads(result.stdout)
    assert report["alignment"] == "sim3" and 1.9 < report["scale"] < 2.1
    assert report["rpe"]["delta"] == 2.0 and report["rpe"]["delta_unit"] == "m"
    assert report["matched"] == 600 and report["drift"]["segments"] > 0  # 120 m: 100 m ones
    table = run_cli(*args)
    assert table.returncode == 0, table.stderr
    assert "ATE rmse [m]" in table.stdout and "sim3 (scale" in table.stdout


@pytest.mark.parametrize(
    ("make", "expected"),
    [
        ("missing", "nope.tum: trajectory file not found"),
        ("bad_line", "est.tum:3: expected 8 values, got 7"),
        ("kitti_as_tum", "est.tum:1: expected 8 values, got 12"),
        ("no_overlap", "no matching timestamps: reference [0.000000000, 59.900000000] s"),
    ],
)
def test_eval_errors_are_one_line(tmp_path, make, expected):
    ref = _write(tmp_path / "gt.tum", _path(600, 1, 0.0))
    est = tmp_path / "est.tum"
    if make == "missing":
        est = tmp_path / "nope.tum"
    elif make == "bad_line":
        lines = format_trajectory(_path(5, 1, 0.0), "tum").splitlines()
        lines[2] = lines[2].rsplit(" ", 1)[0]
        est.write_text("\n".join(lines) + "\n")
    elif make == "kitti_as_tum":
        est.write_text(format_trajectory(_path(5, 1, 0.0), "kitti"))
    else:
        late = _path(50, 1, 0.0)
        _write(est, Trajectory(late.stamps_ns + 1000 * NS_PER_S, late.poses))
    result = run_cli("eval", str(ref), str(est))
    assert result.returncode != 0
    assert result.stderr.strip().count("\n") == 0 and expected in result.stderr


def test_compare_prints_dr_and_slam_side_by_side(tmp_path):
    _write(tmp_path / "trajectory_gt.tum", _path(1200, 1, 0.0))
    _write(tmp_path / "trajectory_dr.tum", _path(1200, 1, 0.02))
    _write(tmp_path / "trajectory_slam.tum", _path(1200, 1, 0.002))
    result = run_cli("compare", str(tmp_path), "--json")
    assert result.returncode == 0, result.stderr
    report = json.loads(result.stdout)
    assert report["gt"]["poses"] == 1200
    assert report["dr"]["alignment"] == report["slam"]["alignment"] == "se3"
    assert report["slam"]["ate"]["rmse"] < report["dr"]["ate"]["rmse"]
    assert 0.0 < report["slam_over_dr"]["ate_rmse"] < 1.0
    table = run_cli("compare", str(tmp_path))
    assert table.returncode == 0, table.stderr
    header = table.stdout.splitlines()[1].split()
    assert header == ["metric", "GT", "DR", "SLAM", "SLAM/DR"]
    (tmp_path / "trajectory_slam.tum").unlink()
    missing = run_cli("compare", str(tmp_path))
    assert missing.returncode != 0 and "trajectory_slam.tum" in missing.stderr
    assert missing.stderr.strip().count("\n") == 0
