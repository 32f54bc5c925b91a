"""`infraslam demo` end to end on a short simulated mission (sensors off to stay fast)."""

from __future__ import annotations

import json
import os

from conftest import run_cli


def test_demo_runs_end_to_end_and_slam_beats_dead_reckoning(tmp_path):
    env = {
        **os.environ,
        "INFRASLAM_SIM__DURATION_S": "60",
        "INFRASLAM_SIM__SENSORS__ENABLED": "false",
    }
    result = run_cli("demo", "-o", str(tmp_path), env=env, timeout_s=600)
    assert result.returncode == 0, result.stderr[-2000:]
    assert "SLAM/DR" in result.stdout
    assert "not in this demo yet" in result.stdout
    run = tmp_path / "run"
    for name in (
        "config.yaml",
        "map.json",
        "metrics.json",
        "trajectory_slam.tum",
        "trajectory_dr.tum",
        "trajectory_gt.tum",
        "report.html",
        "recording.rrd",
        "map.geojson",
        "inventory.csv",
        "map.ply",
    ):
        assert (run / name).is_file(), name
    metrics = json.loads((run / "metrics.json").read_text())
    slam = metrics["trajectory"]["slam"]["ate_rmse_m"]
    dr = metrics["trajectory"]["dr"]["ate_rmse_m"]
    assert slam < dr
