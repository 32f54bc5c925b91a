"""report.html from a small run folder; rendered in headless Chromium when installed."""

from __future__ import annotations

import base64
import io
import os
import re
import shutil
import subprocess

import numpy as np
import pytest

from eval.report import REPORT_FILE, render_report, write_report
from eval.trajectory import Trajectory, format_tum
from frontends.observations import PipeEnd, PointKind
from landmarks.types import LandmarkMap, MapPoint, NetPanel, PipeRun
from slam.runfolder import atomic_write_json, atomic_write_text


def _trajectory(positions: np.ndarray) -> Trajectory:
    poses = np.tile(np.eye(4), (len(positions), 1, 1))
    poses[:, :3, 3] = positions
    return Trajectory(np.arange(len(positions), dtype=np.int64) * 200_000_000, poses)


def _maps() -> tuple[LandmarkMap, LandmarkMap]:
    truth = LandmarkMap(
        points=[MapPoint("valve-0", PointKind.VALVE, np.array([10.0, 2.0, -5.0]),
                         attributes={"valve_type": "2way", "axis_world": [1.0, 0, 0]}),
                MapPoint("elbow-0", PointKind.ELBOW, np.array([20.0, 0.0, -5.0]))],
        pipe_runs=[PipeRun("run-0", np.array([0.0, 0, -5]), np.array([20.0, 0, -5]), 0.3,
                           PipeEnd.END, PipeEnd.ELBOW)],
        planes=[NetPanel("panel-0", np.array([0, 1.0, 0]), 8.0,
                         center_world=np.array([10.0, 8.0, -4.0]), size_m=(10.0, 4.0))],
    )
    estimate = LandmarkMap(
        points=[MapPoint("valve-3", PointKind.VALVE, np.array([10.1, 2.0, -5.0]),
                         covariance=np.eye(3) * 0.01, observations=9,
                         attributes={"valve_type": "2way", "axis_world": [1.0, 0.05, 0]}),
                MapPoint("elbow-1", PointKind.ELBOW, np.array([19.9, 0.1, -5.0]), observations=4)],
        pipe_runs=[PipeRun("run-2", np.array([0.5, 0.1, -5]), np.array([19.9, 0.1, -5]), 0.28,
                           PipeEnd.CUT, PipeEnd.ELBOW, observations=30)],
        planes=[NetPanel("panel-1", np.array([0, 1.0, 0.02]), 8.1, observations=5,
                         center_world=np.array([10.0, 8.1, -4.0]), size_m=(9.0, 4.0))],
    )
    return estimate, truth


@pytest.fixture
def run_dir(tmp_path):
    rng = np.random.default_rng(7)
    t = np.linspace(0.0, 1.0, 150)
    gt = np.column_stack([20 * t, 6 * np.sin(2 * np.pi * t), np.full_like(t, -3.0)])
    dr = gt + np.column_stack([np.zeros_like(t), 1.5 * t**2, np.zeros_like(t)])  # drifts
    slam = gt + rng.normal(0.0, 0.05, gt.shape)
    for name, positions in (("gt", gt), ("dr", dr), ("slam", slam)):
        atomic_write_text(tmp_path / f"trajectory_{name}.tum", format_tum(_trajectory(positions)))
    estimate, truth = _maps()
    atomic_write_json(tmp_path / "map.json", estimate.to_json())
    atomic_write_json(tmp_path / "truth.json", truth.to_json())
    atomic_write_json(tmp_path / "metrics.json", {"runtime": {
        "frontends": {"total_s": 3.2, "calls": 150}, "backend_s": 1.4, "batch_s": 0.6,
        "isam2_update_ms_median": 4.1, "isam2_update_ms_p99": None}})
    return tmp_path


def _images(page: str) -> list[np.ndarray]:
    from matplotlib.image import imread

    return [imread(io.BytesIO(base64.b64decode(data)), format="png")
            for data in re.findall(r'src="data:image/png;base64,([^"]+)"', page)]


def test_report_content(run_dir):
    page = render_report(run_dir, run_dir / "truth.json")
    assert page.startswith("<!DOCTYPE html>")
    assert "http" not in page and "<script" not in page  # self-contained, nothing to fetch
    images = _images(page)
    assert len(images) == 4  # top view, errors, map over truth, runtime
    assert all(img.shape[0] > 100 and img.shape[1] > 100 and img.std() > 0.01 for img in images)
    assert "se3 on 150 poses" in page  # the alignment used is stated
    assert "SLAM/DR" in page and "ΔC_Point (cm)" in page
    assert "<td>valve</td><td>1</td><td>1</td><td>1</td><td>0</td><td>0</td>" in page
    assert "<td>frontends</td><td>3.200</td>" in page
    assert "<td>isam2_update_ms_median</td><td>4.100</td>" in page
    # SLAM's ATE is far below DR's in the table: rmse row, ratio below 1.
    ratio = float(re.search(r"<td>ATE rmse \[m\]</td><td>[^<]+</td><td>[^<]+</td><td>([^<]+)",
                            page).group(1))
    assert 0.0 < ratio < 0.3


def test_report_without_ground_truth(run_dir):
    (run_dir / "trajectory_gt.tum").unlink()
    path = write_report(run_dir)
    page = path.read_text()
    assert path.name == REPORT_FILE
    assert "no trajectory_gt.tum" in page and "no ground-truth map given" in page
    assert len(_images(page)) == 2  # trajectories over the estimated map, runtime


def test_report_bad_runtime(run_dir):
    atomic_write_json(run_dir / "metrics.json", {"runtime": {"backend_s": "fast"}})
    with pytest.raises(ValueError, match=r"runtime\.backend_s"):
        render_report(run_dir)


@pytest.mark.skipif(shutil.which("chromium") is None, reason="Debian's chromium not installed")
def test_report_renders_in_headless_chromium(run_dir, tmp_path_factory):
    from matplotlib.image import imread

    report = write_report(run_dir, run_dir / "truth.json")
    profile = tmp_path_factory.mktemp("chromium-profile")
    screenshot = profile / "shot.png"
    command = [
        "chromium", "--headless", "--disable-gpu", "--disable-quic", "--no-first-run",
        "--disable-background-networking", "--disable-component-update", "--disable-sync",
        f"--user-data-dir={profile}", "--enable-logging=stderr", "--v=0",
        "--window-size=1200,1800", f"--screenshot={screenshot}", report.resolve().as_uri(),
    ]
    if os.geteuid() == 0:
        command.insert(1, "--no-sandbox")  # chromium refuses to run as root with the sandbox
    done = subprocess.run(command, capture_output=True, text=True, timeout=120, check=False)
    assert done.returncode == 0, done.stderr[-2000:]
    console = [line for line in done.stderr.splitlines() if "CONSOLE" in line or "Uncaught" in line]
    assert console == []
    pixels = imread(screenshot)
    assert pixels.shape[0] >= 1000 and pixels[..., :3].std() > 0.05  # not blank


def test_report_uses_the_run_config(run_dir):
    from slam.config import dump_config, load_config

    config = load_config(None)
    config.evaluation.alignment = "4dof"
    atomic_write_text(run_dir / "config.yaml", dump_config(config))
    page = render_report(run_dir)  # no ground-truth map: the estimated map under the top view
    assert "4dof on 150 poses" in page
    assert len(_images(page)) == 3  # top view, errors, runtime


def test_report_states_why_errors_are_missing(run_dir):
    # DR stamps an hour after the ground truth: nothing associates.
    late = _trajectory(np.zeros((5, 3)))
    late = Trajectory(late.stamps_ns + 3600 * 10**9, late.poses)
    atomic_write_text(run_dir / "trajectory_dr.tum", format_tum(late))
    page = render_report(run_dir)
    assert "DR: " in page and "SLAM/DR" not in page
    assert "se3 on 150 poses" in page  # SLAM is still evaluated
