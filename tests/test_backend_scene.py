"""The Backend on a small synthetic scene: accuracy, confirmation, undoing a wrong association,
odometry dropouts, and the keyframer."""

from __future__ import annotations

import numpy as np
import pytest
from backend_scene import POINT_SIGMA_M, Scene, make_scene

from eval.metrics import evaluate
from frontends.observations import Odometry, PointKind, PointObservation
from slam.backend import Backend, BackendResult, _Estimate, _Item
from slam.backend_config import BackendConfig, KeyframeConfig
from slam.keyframes import Keyframer


def _feed(
    backend: Backend, scene: Scene, drop: slice | None = None, extra: dict | None = None
) -> BackendResult:
    """Feed the scene in time order; ``drop`` removes odometry messages (a DVL dropout: the
    next increment then spans the gap); ``extra`` maps an odometry index to observations
    forced onto a landmark id."""
    observations = sorted(scene.observations, key=lambda o: o.stamp_ns)
    odometry = list(scene.odometry)
    if drop is not None:
        gap = odometry[drop]
        merged = gap[0].start_T_end
        for increment in gap[1:]:
            merged = merged @ increment.start_T_end
        spanning = Odometry(gap[0].start_ns, gap[-1].end_ns, merged, sum(i.covariance for i in gap))
        odometry[drop] = [spanning]
    j = k = 0
    for i, increment in enumerate(odometry):
        while j < len(observations) and observations[j].stamp_ns <= increment.end_ns:
            backend.add_observation(observations[j])
            j += 1
        while k < len(scene.depths) and scene.depths[k].stamp_ns <= increment.end_ns:
            backend.add_absolute(scene.depths[k])
            k += 1
        for observation, landmark in (extra or {}).get(i, []):
            backend.add_observation(observation, landmark=landmark)
        backend.add_odometry(increment)
    return backend.finish()


def _feed_prefix(backend: Backend, scene: Scene, count: int) -> None:
    """Feed the scene's first ``count`` odometry messages with their observations and depths
    (no ``finish``)."""
    for i, increment in enumerate(scene.odometry[:count]):
        for observation in scene.observations:
            if increment.start_ns < observation.stamp_ns <= increment.end_ns:
                backend.add_observation(observation)
        backend.add_absolute(scene.depths[i])
        backend.add_odometry(increment)


@pytest.fixture(scope="module")
def scene() -> Scene:
    return make_scene(seed=0)


@pytest.fixture(scope="module")
def result(scene: Scene) -> BackendResult:
    backend = Backend(BackendConfig(), lambda frame: np.eye(4), world_T_body0=scene.truth.poses[0])
    return _feed(backend, scene)


def test_slam_beats_dead_reckoning(scene: Scene, result: BackendResult) -> None:
    slam = evaluate(scene.truth, result.trajectory).ate.rmse
    dr = evaluate(scene.truth, result.dr_trajectory).ate.rmse
    assert slam < 0.25 * dr
    assert slam < 0.08


def test_map_has_every_landmark_once_and_the_pipe_between_its_elbows(
    scene: Scene, result: BackendResult
) -> None:
    points = result.map.points
    assert sorted(p.kind for p in points) == sorted(kind for kind, _ in scene.points.values())
    for kind, p_true in scene.points.values():
        nearest = min(np.linalg.norm(p.p_world - p_true) for p in points if p.kind == kind)
        assert nearest < 0.1
        assert all(p.covariance is not None and p.observations > 0 for p in points)
    (run,) = result.map.pipe_runs
    assert {run.node0, run.node1} == {p.id for p in points if p.kind == PointKind.ELBOW}
    true_length = np.linalg.norm(scene.run[1] - scene.run[0])
    assert abs(run.length_m - true_length) < 0.05
    assert run.diameter_m == pytest.approx(0.2)


def test_isam2_estimate_is_close_to_the_batch_optimum(result: BackendResult) -> None:
    assert result.batch_cost <= result.isam2_cost
    assert (result.isam2_cost - result.batch_cost) / result.batch_cost < 0.01
    assert np.median(result.update_ms) > 0.0


def test_a_false_positive_seen_once_never_enters_the_map(scene: Scene) -> None:
    stamp = int(scene.truth.stamps_ns[40])
    ghost = PointObservation(
        stamp, "base_link", PointKind.TEE, np.array([1.0, 2.0, -3.0]), np.eye(3) * 1e-4
    )
    scene_with_ghost = Scene(
        scene.truth,
        scene.odometry,
        scene.depths,
        [*scene.observations, ghost],
        scene.points,
        scene.run,
    )
    backend = Backend(BackendConfig(), lambda frame: np.eye(4), world_T_body0=scene.truth.poses[0])
    result = _feed(backend, scene_with_ghost)
    assert not result.map.points_of(PointKind.TEE)
    assert backend.associator.dropped >= 1


def test_injected_wrong_association_is_detected_and_undone(scene: Scene) -> None:
    """Force an observation 1.5 m from a confirmed valve onto it: the residual check removes it."""
    backend = Backend(BackendConfig(), lambda frame: np.eye(4), world_T_body0=scene.truth.poses[0])
    wrong: dict[int, list] = {}

    def inject(index: int) -> None:
        valve = next(p for p in backend.map().points if p.kind == PointKind.VALVE)
        body_T_world = np.linalg.inv(scene.truth.poses[index])
        p_body = (
            body_T_world[:3, :3] @ (valve.p_world + np.array([1.5, 0.0, 0.0])) + body_T_world[:3, 3]
        )
        observation = PointObservation(
            int(scene.truth.stamps_ns[index]),
            "base_link",
            PointKind.VALVE,
            p_body,
            np.eye(3) * POINT_SIGMA_M**2,
        )
        wrong[index] = [(observation, valve.id)]

    # Run the first 150 odometry messages, then force the wrong observation onto the first
    # confirmed valve and feed the rest.
    _feed_prefix(backend, scene, 150)
    inject(150)
    rest = Scene(
        scene.truth,
        scene.odometry[150:],
        scene.depths[150:],
        [o for o in scene.observations if o.stamp_ns > scene.odometry[149].end_ns],
        scene.points,
        scene.run,
    )
    result = _feed(backend, rest, extra={0: wrong[150]})
    assert result.stats["undone"] >= 1
    for kind, p_true in scene.points.values():
        if kind == PointKind.VALVE:
            assert min(np.linalg.norm(p.p_world - p_true) for p in result.map.points_of(kind)) < 0.1


def test_dvl_dropout_does_not_break_the_run(scene: Scene) -> None:
    backend = Backend(BackendConfig(), lambda frame: np.eye(4), world_T_body0=scene.truth.poses[0])
    result = _feed(backend, scene, drop=slice(20, 50))
    slam = evaluate(scene.truth, result.trajectory).ate.rmse
    assert slam < 0.15
    assert len(result.map.points) == len(scene.points)


def test_keyframer_thresholds_and_attachment() -> None:
    config = KeyframeConfig(distance_m=1.0, angle_rad=1.0, interval_s=100.0)
    keyframer = Keyframer(config, np.eye(4), 0)
    step = np.eye(4)
    step[0, 3] = 0.3
    cov = np.eye(6) * 1e-4
    edges = [keyframer.add(Odometry(k * 10**9, (k + 1) * 10**9, step, cov)) for k in range(7)]
    made = [e for e in edges if e is not None]
    # 0.3 m a step: a keyframe every 4 steps (1.2 m >= 1.0 m).
    assert [e.current.stamp_ns for e in made] == [4 * 10**9]
    np.testing.assert_allclose(made[0].previous_T_current[0, 3], 1.2)
    # Rotation noise adds up; heading noise also moves the end sideways (the lever arm).
    np.testing.assert_allclose(made[0].covariance[:3, :3], 4 * cov[:3, :3], rtol=1e-9)
    assert made[0].covariance[3, 3] == pytest.approx(4e-4)
    assert made[0].covariance[4, 4] > 4e-4
    # 3.5 s: the nearest keyframe is at 4 s, 0.15 m ahead; an eighth of the interval's covariance.
    keyframe, kf_T_body, delta_cov = keyframer.attach(int(3.5 * 10**9))
    assert keyframe.stamp_ns == 4 * 10**9
    np.testing.assert_allclose(kf_T_body[0, 3], -0.15, atol=1e-9)
    np.testing.assert_allclose(delta_cov, made[0].covariance * 0.125, rtol=1e-6, atol=1e-12)


def test_drift_since_a_track_was_seen_restarts_when_it_is_seen_again(scene: Scene) -> None:
    """A track seen twice in one keyframe: the second observation gets no drift, not the
    drift since the sighting before (which the first observation of the keyframe cached)."""
    backend = Backend(BackendConfig(), lambda frame: np.eye(4), world_T_body0=scene.truth.poses[0])
    for increment in scene.odometry[:60]:
        backend.add_odometry(increment)
    first, last = 1, backend.keyframer.last.index
    observation = PointObservation(0, "base_link", PointKind.VALVE, np.zeros(3), np.eye(3))
    track = backend.associator.new_point(PointKind.VALVE, np.zeros(3), np.eye(3), first)
    backend._seen(track, _Item(first, observation, np.zeros(3), np.eye(3)))
    drift = backend._relative_pose_cov(track, last)
    assert np.trace(drift[3:, 3:]) > 1e-4  # DR drifted between the two keyframes
    backend._seen(track, _Item(last, observation, np.zeros(3), np.eye(3)))
    np.testing.assert_array_equal(backend._relative_pose_cov(track, last), np.zeros((6, 6)))
    # A later keyframe's drift is measured from the new sighting.
    for increment in scene.odometry[60:80]:
        backend.add_odometry(increment)
    later = backend._relative_pose_cov(track, backend.keyframer.last.index)
    now = backend._pose_covariance(backend.keyframer.last.index)
    assert np.trace(later) < np.trace(now - backend._pose_covariance(first))


def test_observations_kept_by_a_partial_undo_stay_in_the_map_before_the_next_update(
    scene: Scene,
) -> None:
    """A run's observations of one keyframe are one factor; undoing one of them requeues the
    others for the next update, and a map asked for meanwhile still holds their samples."""
    backend = Backend(BackendConfig(), lambda frame: np.eye(4), world_T_body0=scene.truth.poses[0])
    _feed_prefix(backend, scene, 150)
    record = next(
        r for records in backend._run_factors.values() for r in records if len(r.tag[1]) >= 2
    )
    track, items = record.tag[0], record.tag[1]
    estimate = _Estimate(backend)
    before = len(estimate.run(track)[1])
    record.failed = [0]
    backend._undo(record)
    assert len(estimate.run(track)[1]) == before - len(items[0].p_kf)
    backend.map()
