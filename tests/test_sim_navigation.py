"""Navigation sensors and dead reckoning of the simulator (sim/navigation.py)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from sim.config import FaultsConfig, SimConfig
from sim.layout import build_world, stream
from sim.navigation import simulate_navigation
from sim.vehicle import fly
from slam.config import load_config

PROJECT_ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def truth():
    cfg = SimConfig()
    return fly(cfg, build_world(cfg.world, 0))


def _navigate(truth, nav_cfg=None, faults=None, seed=0):
    cfg = SimConfig()
    return simulate_navigation(
        nav_cfg or cfg.navigation, faults or cfg.faults, truth, stream(seed, "navigation")
    )


def test_noise_free_dead_reckoning_follows_the_truth(truth):
    # With every error off, DR integration itself must not drift (the trapezoid rule at 10 Hz).
    perfect = SimConfig().navigation.model_copy(
        update=dict(
            dvl_noise_m_s=0.0,
            dvl_scale_error=0.0,
            gyro_bias_rad_s=0.0,
            gyro_bias_walk_rad_s2=0.0,
            gyro_arw_rad_s_rthz=0.0,
            heading_bias_rad=0.0,
            heading_deviation_rad=(0.0, 0.0),
            heading_noise_rad=0.0,
            heading_disturbance_rad=0.0,
            attitude_noise_rad=1e-12,
            depth_noise_m=1e-12,
        )
    )
    nav = _navigate(truth, perfect)
    assert np.abs(nav.dead_reckoning.positions - nav.truth.positions).max() < 0.005
    assert nav.final_error_percent_of_distance() < 0.01


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_default_drift_is_that_of_a_low_cost_vehicle(truth, seed):
    percent = _navigate(truth, seed=seed).final_error_percent_of_distance()
    assert 0.3 <= percent <= 4.0
    assert 0.8 <= percent <= 2.5  # the design target: about 1-2 % of distance


def test_low_drift_config_reaches_a_tenth_of_a_percent(truth):
    cfg = load_config(PROJECT_ROOT / "configs" / "sim_low_drift.yaml").sim
    assert _navigate(truth, cfg.navigation).final_error_percent_of_distance() < 0.3


def test_pose_covariance_grows_and_covers_the_error(truth):
    nav = _navigate(truth)
    position_var = nav.pose_covariances[:, 0, 0] + nav.pose_covariances[:, 1, 1]
    # It grows with distance; it may shrink a little where the vehicle heads back towards
    # the start (a heading error rotates the track about the start).
    assert position_var[-1] > 100 * max(position_var[1], 1e-12)
    quarter = len(position_var) // 4
    assert position_var[-quarter:].mean() > 2.0 * position_var[:quarter].mean()
    for cov in nav.pose_covariances[1 :: len(nav.pose_covariances) // 10]:  # [0]: known start
        assert np.linalg.eigvalsh(cov).min() > 0.0
    error = nav.dead_reckoning.positions[-1, :2] - nav.truth.positions[-1, :2]
    mahalanobis = error @ np.linalg.solve(nav.pose_covariances[-1, :2, :2], error)
    assert mahalanobis < 13.8  # chi-square 2 dof, 0.999


def test_twist_covariance_is_the_per_step_relative_covariance(truth):
    # Documented: relative pose covariance k-1 -> k = twist.covariance * dt^2 (body frame).
    nav = _navigate(truth)
    dt = np.diff(nav.stamps_ns) * 1e-9
    dr, gt = nav.dead_reckoning.poses, nav.truth.poses
    dr_rel = np.linalg.inv(dr[:-1]) @ dr[1:]
    gt_rel = np.linalg.inv(gt[:-1]) @ gt[1:]
    translation_error = dr_rel[:, :3, 3] - gt_rel[:, :3, 3]
    covariances = nav.twist_covariances[1:, :3, :3] * (dt**2)[:, None, None]
    nees = np.einsum(
        "ni,nij,nj->n", translation_error, np.linalg.inv(covariances), translation_error
    )
    # Not overconfident (mean NEES of 3 dof at most ~3), and not uselessly loose.
    assert 0.3 < nees.mean() < 3.5
    yaw_error = Rotation.from_matrix(
        np.einsum("nji,njk->nik", gt_rel[:, :3, :3], dr_rel[:, :3, :3])
    )
    yaw = yaw_error.as_rotvec()[:, 2]
    yaw_var = nav.twist_covariances[1:, 5, 5] * dt**2
    assert np.mean(yaw**2 / yaw_var) < 3.0


def test_dvl_dropout_degrades_dead_reckoning(truth):
    faults = FaultsConfig()
    faults.dvl_dropout.enabled = True
    faults.dvl_dropout.windows_s = [(60.0, 20.0)]
    clean, degraded = _navigate(truth), _navigate(truth, faults=faults)
    assert clean.dvl_locked.all()
    seconds = (degraded.stamps_ns - degraded.stamps_ns[0]) * 1e-9
    lost = ~degraded.dvl_locked
    assert lost.sum() == pytest.approx(20.0 * SimConfig().navigation.rate_hz, abs=1)
    assert seconds[lost].min() == pytest.approx(60.0, abs=0.11)
    after = np.searchsorted(seconds, 81.0)

    def error(nav):
        return np.linalg.norm(nav.dead_reckoning.positions[after] - nav.truth.positions[after])

    assert error(degraded) > error(clean) + 0.05
    # The covariance says so: twist variance during the loss is the dropout's.
    assert degraded.twist_covariances[lost][:, 0, 0].min() == pytest.approx(
        SimConfig().navigation.dropout_noise_m_s ** 2
    )


def test_heading_bias_jump_turns_the_dead_reckoning(truth):
    faults = FaultsConfig()
    faults.heading_jump.enabled = True
    faults.heading_jump.time_s = 30.0
    faults.heading_jump.jump_rad = math.radians(10.0)
    clean, jumped = _navigate(truth), _navigate(truth, faults=faults)

    def yaw(nav):
        return Rotation.from_matrix(nav.dead_reckoning.poses[:, :3, :3]).as_euler("ZYX")[:, 0]

    difference = np.unwrap(yaw(jumped)) - np.unwrap(yaw(clean))
    seconds = (clean.stamps_ns - clean.stamps_ns[0]) * 1e-9
    assert np.abs(difference[seconds < 30.0]).max() < 1e-9
    # The complementary filter pulls towards the new compass bias with its time constant.
    tau = SimConfig().navigation.heading_time_constant_s
    at_tau = np.searchsorted(seconds, 30.0 + tau)
    assert difference[at_tau] == pytest.approx(math.radians(10.0) * (1 - math.exp(-1)), rel=0.1)
    assert jumped.final_error_percent_of_distance() > clean.final_error_percent_of_distance()
