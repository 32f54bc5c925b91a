"""Factors: analytic Jacobians against numerical ones, native-factor conventions, gauges."""

from __future__ import annotations

import gtsam
import numpy as np
import pytest

from slam import factors
from slam.backend_config import FactorsConfig
from slam.graph import L, N, R, X


def _random_pose(rng: np.random.Generator, scale: float = 2.0) -> gtsam.Pose3:
    return gtsam.Pose3.Expmap(np.concatenate([rng.normal(0, 0.5, 3), rng.normal(0, scale, 3)]))


def _numerical(error, values: gtsam.Values, key: int, dim: int, eps: float = 1e-6) -> np.ndarray:
    """Central differences of ``error(values)`` over the tangent space of ``key``."""
    columns = []
    for i in range(dim):
        delta = np.zeros(dim)
        delta[i] = eps
        plus, minus = gtsam.Values(values), gtsam.Values(values)
        plus.update(key, _retract(values, key, delta))
        minus.update(key, _retract(values, key, -delta))
        columns.append((error(plus) - error(minus)) / (2 * eps))
    return np.column_stack(columns)


def _retract(values: gtsam.Values, key: int, delta: np.ndarray):
    symbol = chr(gtsam.Symbol(key).chr())
    if symbol in "xr":
        return values.atPose3(key).retract(delta)
    if symbol == "n":
        return values.atOrientedPlane3(key).retract(delta)
    return values.atPoint3(key) + delta


def _check_jacobians(factor: gtsam.CustomFactor, values: gtsam.Values, dims: list[int]) -> None:
    linear = factor.linearize(values)
    A, b = linear.jacobian()
    offset = 0
    for key, dim in zip(factor.keys(), dims, strict=True):
        numerical = _numerical(lambda v: factor.unwhitenedError(v), values, key, dim)
        np.testing.assert_allclose(A[:, offset : offset + dim], numerical, atol=1e-6, rtol=1e-5)
        offset += dim
    np.testing.assert_allclose(-b, factor.unwhitenedError(values), atol=1e-9)


def test_pipe_factor_jacobians_match_numerical() -> None:
    rng = np.random.default_rng(3)
    config = FactorsConfig(robust_kernel="none")
    for _ in range(5):
        world_T_body, world_T_line = _random_pose(rng), _random_pose(rng)
        samples = rng.normal(0, 2.0, (6, 3))
        covs = np.array([np.diag(rng.uniform(1e-4, 1e-2, 3)) for _ in range(6)])
        cross = factors.line_frame_covariances(
            world_T_body.rotation().matrix(), world_T_line.rotation().matrix(), covs
        )
        factor = factors.pipe_factor(X(0), R(0), [(samples, factors.whitening(cross))], config)
        values = gtsam.Values()
        values.insert(X(0), world_T_body)
        values.insert(R(0), world_T_line)
        assert factor.dim() == 12
        _check_jacobians(factor, values, [6, 6])


def _pipe_observation(
    rng: np.random.Generator,
    world_T_body: gtsam.Pose3,
    world_T_line: gtsam.Pose3,
    count: int,
    offset_m: float,
) -> tuple[np.ndarray, np.ndarray]:
    """``count`` body-frame samples ``offset_m`` off a run's axis, with their whitening."""
    p_line = np.column_stack(
        [np.full(count, offset_m), rng.normal(0.0, 0.01, count), np.linspace(-1.0, 1.0, count)]
    )
    p_world = p_line @ world_T_line.rotation().matrix().T + world_T_line.translation()
    world_T_body_m = world_T_body.matrix()
    samples = (p_world - world_T_body_m[:3, 3]) @ world_T_body_m[:3, :3]
    covs = np.array([np.diag(rng.uniform(1e-4, 4e-4, 3)) for _ in range(count)])
    cross = factors.line_frame_covariances(
        world_T_body.rotation().matrix(), world_T_line.rotation().matrix(), covs
    )
    return samples, factors.whitening(cross)


def _robust_pipe_factor(
    samples: np.ndarray, weights: np.ndarray, config: FactorsConfig
) -> gtsam.CustomFactor:
    """One observation's factor under GTSAM's own robust noise model (the reference)."""

    def error(_factor: gtsam.CustomFactor, values: gtsam.Values, H: list | None) -> np.ndarray:
        residual, J_x, J_l = factors.pipe_error(
            samples, weights, values.atPose3(X(0)), values.atPose3(R(0)), H is not None
        )
        if H is not None:
            H[0], H[1] = J_x, J_l
        return residual

    noise = factors.robust(gtsam.noiseModel.Unit.Create(2 * len(samples)), config)
    return gtsam.CustomFactor(noise, [X(0), R(0)], error)


def _information(linear: gtsam.GaussianFactor) -> tuple[np.ndarray, np.ndarray]:
    A, b = linear.jacobian()
    return A.T @ A, A.T @ b


@pytest.mark.parametrize("kernel", ["huber", "cauchy", "none"])
def test_pipe_factor_of_several_observations_is_one_robust_factor_each(kernel: str) -> None:
    """Observations grouped in one factor keep their own robust weights: its error and its
    linearisation are those of one GTSAM robust factor per observation."""
    rng = np.random.default_rng(13)
    config = FactorsConfig(robust_kernel=kernel)
    world_T_body, world_T_line = _random_pose(rng), _random_pose(rng)
    values = gtsam.Values()
    values.insert(X(0), world_T_body)
    values.insert(R(0), world_T_line)
    # Inside the kernel's quadratic zone, just past it, and far out (a wrong association).
    observations = [
        _pipe_observation(rng, world_T_body, world_T_line, count, offset)
        for count, offset in ((5, 0.002), (8, 0.03), (3, 0.5))
    ]
    grouped = factors.pipe_factor(X(0), R(0), observations, config)
    separate = [_robust_pipe_factor(s, w, config) for s, w in observations]
    assert grouped.error(values) == pytest.approx(sum(f.error(values) for f in separate), 1e-12)
    information, gradient = _information(grouped.linearize(values))
    parts = [_information(f.linearize(values)) for f in separate]
    np.testing.assert_allclose(information, sum(p[0] for p in parts), rtol=1e-10, atol=1e-9)
    np.testing.assert_allclose(gradient, sum(p[1] for p in parts), rtol=1e-10, atol=1e-9)
    # The residual check sees each observation's own whitened chi-square.
    for (chi2, dof), (samples, weights) in zip(
        factors.pipe_chi2(observations, world_T_body, world_T_line), observations, strict=True
    ):
        residual, _, _ = factors.pipe_error(samples, weights, world_T_body, world_T_line)
        assert dof == 2 * len(samples) and chi2 == pytest.approx(residual @ residual, 1e-12)


def test_pipe_residual_is_the_whitened_cross_axis_offset() -> None:
    world_T_line = factors.line_pose(np.zeros(3), np.array([1.0, 0.0, 0.0]))
    samples_world = np.array([[0.0, 0.3, 0.0], [5.0, 0.3, 0.0], [2.0, 0.3, 0.0]])
    weights = factors.whitening(np.tile(np.eye(2) * 0.1**2, (3, 1, 1)))
    residual, _, _ = factors.pipe_error(samples_world, weights, gtsam.Pose3(), world_T_line)
    # 0.3 m across the axis at sigma 0.1 m: 3 sigma per sample, nothing along the axis.
    np.testing.assert_allclose(np.linalg.norm(residual.reshape(3, 2), axis=1), 3.0)


def test_node_on_line_and_point_on_plane_jacobians() -> None:
    rng = np.random.default_rng(5)
    values = gtsam.Values()
    values.insert(L(0), rng.normal(0, 2.0, 3))
    values.insert(R(0), _random_pose(rng))
    _check_jacobians(factors.node_on_line_factor(L(0), R(0), 0.01), values, [3, 6])
    values.insert(N(0), gtsam.OrientedPlane3(gtsam.Unit3(rng.normal(0, 1, 3)), 1.5))
    _check_jacobians(factors.point_on_plane_factor(L(0), N(0), 0.02), values, [3, 3])


def test_point_factor_chi2_matches_the_cartesian_mahalanobis_distance() -> None:
    rng = np.random.default_rng(7)
    world_T_body = _random_pose(rng)
    p_body = np.array([1.0, -0.5, 2.5])
    cov = np.diag([0.02, 0.03, 0.05]) ** 2
    factor = factors.point_factor(X(0), L(0), p_body, cov, FactorsConfig(robust_kernel="none"))
    offset = np.array([0.01, -0.02, 0.03])
    values = gtsam.Values()
    values.insert(X(0), world_T_body)
    values.insert(L(0), world_T_body.transformFrom(p_body + offset))
    expected = offset @ np.linalg.solve(cov, offset)
    assert factors.whitened_chi2(factor, values) == pytest.approx(expected, rel=0.05)


def test_attitude_factor_is_zero_at_the_true_roll_and_pitch_for_any_yaw() -> None:
    roll, pitch = 0.1, -0.2
    factor = factors.attitude_factor(X(0), roll, pitch, 0.01)
    for yaw in (0.0, 1.0, -2.5):
        values = gtsam.Values()
        values.insert(X(0), gtsam.Pose3(gtsam.Rot3.Ypr(yaw, pitch, roll), np.zeros(3)))
        assert factors.whitened_chi2(factor, values) < 1e-12


def test_depth_factor_constrains_z_only() -> None:
    factor = factors.depth_factor(X(0), -5.0, 0.01)
    values = gtsam.Values()
    values.insert(X(0), gtsam.Pose3(gtsam.Rot3(), np.array([30.0, -12.0, -5.0])))
    assert factors.whitened_chi2(factor, values) < 1e-4


def test_once_seen_run_with_cut_ends_is_solvable() -> None:
    """A run seen once with both ends cut: iSAM2 must not find an indeterminant system."""
    config = FactorsConfig()
    samples = np.array([[1.0, s, -2.0] for s in np.linspace(-1.0, 1.0, 5)])
    covs = np.tile(np.eye(3) * 0.02**2, (5, 1, 1))
    graph = gtsam.NonlinearFactorGraph()
    graph.add(factors.pose_prior(X(0), np.eye(4), np.full(6, 0.01)))
    line = factors.line_pose(samples.mean(axis=0), np.array([0.0, 1.0, 0.0]))
    graph.add(factors.run_gauge_prior(R(0), line, config))
    cross = factors.line_frame_covariances(np.eye(3), line.rotation().matrix(), covs)
    graph.add(factors.pipe_factor(X(0), R(0), [(samples, factors.whitening(cross))], config))
    values = gtsam.Values()
    values.insert(X(0), gtsam.Pose3())
    values.insert(R(0), line.retract(np.array([0.0, 0.0, 0.0, 0.05, -0.05, 0.0])))
    isam = gtsam.ISAM2()
    isam.update(graph, values)
    estimate = isam.calculateEstimatePose3(R(0))
    # Back on the axis (cross offset removed); the marginal along the axis stays wide, finite.
    assert np.linalg.norm(estimate.translation()[[0, 2]] - [1.0, -2.0]) < 1e-3
    marginal = isam.marginalCovariance(R(0))
    assert np.all(np.isfinite(marginal)) and marginal[5, 5] > 1.0


def test_once_seen_point_landmark_is_solvable() -> None:
    graph = gtsam.NonlinearFactorGraph()
    graph.add(factors.pose_prior(X(0), np.eye(4), np.full(6, 0.01)))
    p_body, cov = np.array([2.0, 0.0, -1.0]), np.eye(3) * 1e-4
    graph.add(factors.point_factor(X(0), L(0), p_body, cov, FactorsConfig()))
    values = gtsam.Values()
    values.insert(X(0), gtsam.Pose3())
    values.insert(L(0), np.array([2.1, 0.1, -1.0]))
    params = gtsam.ISAM2Params()
    params.setRelinearizeThreshold(1e-4)
    params.relinearizeSkip = 1
    isam = gtsam.ISAM2(params)
    isam.update(graph, values)
    for _ in range(3):  # relinearise: bearing-range is nonlinear and we start 10 cm off
        isam.update()
    np.testing.assert_allclose(isam.calculateEstimatePoint3(L(0)), [2.0, 0.0, -1.0], atol=1e-3)


def test_closed_form_2x2_whitening_matches_the_cholesky_inverse() -> None:
    rng = np.random.default_rng(11)
    a = rng.normal(0, 1, (20, 2, 2))
    covariances = a @ a.transpose(0, 2, 1) + 1e-3 * np.eye(2)
    weights = factors.whitening(covariances)
    np.testing.assert_allclose(weights, np.linalg.inv(np.linalg.cholesky(covariances)), atol=1e-9)
    whitened = weights @ covariances @ weights.transpose(0, 2, 1)
    np.testing.assert_allclose(whitened, np.tile(np.eye(2), (20, 1, 1)), atol=1e-9)
