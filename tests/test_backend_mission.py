"""``run_mission`` on a short simulated mission with oracle observations: the run folder, the
metrics keys, and SLAM against DR."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from eval.trajectory import read_trajectory
from slam.config import load_config
from slam.mission import MissionError
from slam.pipeline import run_mission


@pytest.fixture(scope="module")
def mission(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from sim.mission import simulate

    config = load_config(None)
    config.sim.duration_s = 90.0
    config.sim.sensors.enabled = False  # navigation, ground truth and oracle only: fast
    out = tmp_path_factory.mktemp("sim")
    return simulate(config, out, seed=3).mission_path


@pytest.fixture(scope="module")
def run(mission: Path, tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict]:
    out = tmp_path_factory.mktemp("run")
    result = run_mission(mission, load_config(None), out, progress=False)
    return out, result.metrics


def test_run_folder_has_every_output(run: tuple[Path, dict]) -> None:
    out, metrics = run
    for name in (
        "config.yaml",
        "trajectory_slam.tum",
        "trajectory_dr.tum",
        "trajectory_gt.tum",
        "map.json",
        "metrics.json",
    ):
        assert (out / name).is_file(), name
    assert json.loads((out / "metrics.json").read_text()) == json.loads(json.dumps(metrics))
    assert len(read_trajectory(out / "trajectory_slam.tum")) == len(
        read_trajectory(out / "trajectory_dr.tum")
    )


def test_metrics_have_the_required_keys(run: tuple[Path, dict]) -> None:
    _, metrics = run
    assert metrics["complete"] is True
    for name in ("slam", "dr"):
        assert metrics["trajectory"][name]["ate_rmse_m"] > 0.0
    for values in metrics["map"].values():
        for key in ("precision", "recall", "position_rmse_m", "duplicates"):
            assert key in values
    assert "direction_err_deg" in metrics["pipes"] and "length_err_m" in metrics["pipes"]
    for key in ("isam2_update_ms_median", "isam2_update_ms_p99", "backend_s"):
        assert metrics["runtime"][key] > 0.0


def test_slam_is_better_than_dead_reckoning_and_maps_without_duplicates(
    run: tuple[Path, dict],
) -> None:
    _, metrics = run
    trajectory = metrics["trajectory"]
    assert trajectory["slam"]["ate_rmse_m"] < trajectory["dr"]["ate_rmse_m"]
    for kind in ("valve", "elbow", "tee"):
        if kind in metrics["map"] and metrics["map"][kind]["n_gt"]:
            assert metrics["map"][kind]["duplicates"] == 0
    assert abs(metrics["backend"]["isam2_batch_cost_gap"]) < 0.01


def test_sensors_frontends_are_refused_plainly(mission: Path, tmp_path: Path) -> None:
    with pytest.raises(MissionError, match="--frontends sensors"):
        run_mission(mission, load_config(None), tmp_path / "r", frontends="sensors", progress=False)
    metrics = json.loads((tmp_path / "r" / "metrics.json").read_text())
    assert metrics["complete"] is False and "sensors" in metrics["error"]
