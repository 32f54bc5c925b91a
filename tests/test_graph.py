"""SlamGraph: the batch refinement against GTSAM's optimiser, and custom factors under iSAM2."""

from __future__ import annotations

import gtsam
import numpy as np
import pytest

from slam import factors
from slam.backend_config import FactorsConfig, SolverConfig
from slam.graph import R, SlamGraph, X


def _pipe_chain(graph: SlamGraph, rng: np.random.Generator, poses: int) -> None:
    """A short run seen from a chain of keyframes, odometry between them, initial values off."""
    config = FactorsConfig()
    line = factors.line_pose(np.array([0.0, 2.0, -1.0]), np.array([1.0, 0.0, 0.0]))
    graph.add(factors.pose_prior(X(0), np.eye(4), np.full(6, 0.01)))
    graph.add(factors.run_gauge_prior(R(0), line, config))
    graph.add_value(R(0), line.retract(rng.normal(0, 0.03, 6)))
    covs = np.tile(np.eye(3) * 0.02**2, (6, 1, 1))
    for i in range(poses):
        world_T_body = gtsam.Pose3(gtsam.Rot3(), np.array([0.5 * i, 0.0, 0.0]))
        graph.add_value(X(i), world_T_body.retract(rng.normal(0, 0.02, 6)))
        if i:
            step = np.eye(4)
            step[0, 3] = 0.5
            graph.add(factors.odometry_factor(X(i - 1), X(i), step, np.eye(6) * 0.01**2))
        samples_world = np.column_stack(
            [np.linspace(-1.0, 1.0, 6) + 0.5 * i, np.full(6, 2.0), np.full(6, -1.0)]
        )
        samples_body = samples_world - world_T_body.translation() + rng.normal(0, 0.02, (6, 3))
        cross = factors.line_frame_covariances(np.eye(3), line.rotation().matrix(), covs)
        graph.add(
            factors.pipe_factor(X(i), R(0), [(samples_body, factors.whitening(cross))], config)
        )


def test_batch_refine_reaches_gtsams_levenberg_marquardt_optimum() -> None:
    graph = SlamGraph(SolverConfig())
    _pipe_chain(graph, np.random.default_rng(2), poses=8)
    graph.update()
    refined, isam_cost, batch_cost = graph.batch_refine(50)
    reference = gtsam.LevenbergMarquardtOptimizer(
        graph.active_graph(), graph.estimate(), gtsam.LevenbergMarquardtParams()
    ).optimize()
    assert batch_cost <= isam_cost
    assert batch_cost == pytest.approx(graph.active_graph().error(reference), rel=1e-6)
    for i in range(8):
        assert refined.atPose3(X(i)).equals(reference.atPose3(X(i)), 1e-5)


def test_isam2_evaluates_custom_factors_on_its_own_linearisation_point() -> None:
    """No copy of the whole estimate per custom-factor call (that made long missions quadratic):
    the Values a relinearisation hands to Python is iSAM2's linearisation point itself."""
    graph = SlamGraph(SolverConfig(relinearize_skip=1))
    seen: list[bool] = []

    def error(_factor: gtsam.CustomFactor, values: gtsam.Values, H: list | None) -> np.ndarray:
        seen.append(values is graph.isam.getLinearizationPoint())
        if H is not None:
            H[0] = np.eye(6)
        return gtsam.Pose3.Logmap(values.atPose3(X(0)))

    graph.add_value(X(0), gtsam.Pose3(gtsam.Rot3(), np.array([0.3, 0.0, 0.0])))
    graph.add(gtsam.CustomFactor(gtsam.noiseModel.Unit.Create(6), [X(0)], error))
    graph.update()
    graph.relinearise()  # the pose moved by 0.3 m: relinearised, the factor evaluated again
    assert len(seen) >= 2 and all(seen)


def test_a_factor_of_several_observations_is_checked_observation_by_observation() -> None:
    """One pipe factor holds three observations of a run, the middle one 0.5 m off its axis
    (25 sigma): the residual check names that one and passes the others."""
    config = FactorsConfig()
    graph = SlamGraph(SolverConfig())
    line = factors.line_pose(np.array([0.0, 2.0, -1.0]), np.array([1.0, 0.0, 0.0]))
    graph.add(factors.pose_prior(X(0), np.eye(4), np.full(6, 0.01)))
    graph.add(factors.run_gauge_prior(R(0), line, config))
    graph.add_value(X(0), gtsam.Pose3())
    graph.add_value(R(0), line)
    covs = np.tile(np.eye(3) * 0.02**2, (6, 1, 1))
    weights = factors.whitening(
        factors.line_frame_covariances(np.eye(3), line.rotation().matrix(), covs)
    )
    on_axis = np.column_stack([np.linspace(-1.0, 1.0, 6), np.full(6, 2.0), np.full(6, -1.0)])
    off_axis = on_axis + np.array([0.0, 0.5, 0.0])
    observations = [(on_axis, weights), (off_axis, weights), (on_axis, weights)]

    def parts(values: gtsam.Values) -> list[tuple[float, int]]:
        return factors.pipe_chi2(observations, values.atPose3(X(0)), values.atPose3(R(0)))

    record = graph.add(
        factors.pipe_factor(X(0), R(0), observations, config), check=True, parts=parts
    )
    graph.update()
    assert graph.due_checks(0, 0.9999) == [record]
    assert record.failed == [1]
