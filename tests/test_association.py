"""Association: chi-square gating, the validation-count confirmation, line fits, PCM, pipe
junctions and duplicate runs."""

from __future__ import annotations

import dataclasses

import numpy as np
from backend_scene import make_scene
from test_backend_scene import _feed as feed

from frontends.observations import PipeEnd, PipeObservation, PointKind
from landmarks.association import (
    Associator,
    axis_fit,
    chi2_gate,
    consistent_subset,
    lines_d2,
)
from slam.backend import Backend
from slam.backend_config import AssociationConfig, BackendConfig

SIGMA = 0.02


def _no_drift(_track):
    return np.zeros((3, 3))


def test_chi2_gate_matches_known_quantiles() -> None:
    assert abs(chi2_gate(0.99, 3) - 11.3449) < 1e-3
    assert abs(chi2_gate(0.99, 2) - 9.2103) < 1e-3


def test_point_gating_accepts_inside_and_rejects_outside_the_gate() -> None:
    config = AssociationConfig(track_sigma_floor_m=0.01)
    associator = Associator(config)
    cov = np.eye(3) * SIGMA**2
    track = associator.new_point(PointKind.VALVE, np.zeros(3), cov, frame=0)
    # Innovation sigma per axis: sqrt(0.02^2 + 0.02^2 + 0.01^2) = 0.03 m; the 3-dof gate is
    # sqrt(11.34) = 3.37 sigma = 0.10 m.
    inside, outside = np.array([0.05, 0.0, 0.0]), np.array([0.15, 0.0, 0.0])
    assert associator.match_point(PointKind.VALVE, inside, cov, _no_drift) is track
    assert associator.match_point(PointKind.VALVE, outside, cov, _no_drift) is None
    # Per class: an elbow at the same place is not this valve.
    assert associator.match_point(PointKind.ELBOW, inside, cov, _no_drift) is None

    # The vehicle's drift since the last sighting widens the gate.
    def drift(_track):
        return np.eye(3) * 0.1**2

    assert associator.match_point(PointKind.VALVE, outside, cov, drift) is track


def test_validation_count_drops_once_seen_candidates_every_k_frames() -> None:
    config = AssociationConfig(confirm_count=2, confirm_check_every=5)
    associator = Associator(config)
    cov = np.eye(3) * SIGMA**2
    once = associator.new_point(PointKind.VALVE, np.zeros(3), cov, frame=0)
    twice = associator.new_point(PointKind.VALVE, np.array([5.0, 0.0, 0.0]), cov, frame=0)
    twice.seen(2)
    young = associator.new_point(PointKind.VALVE, np.array([9.0, 0.0, 0.0]), cov, frame=3)
    associator.prune(4)  # not a check frame: nothing happens
    assert len(associator.points[PointKind.VALVE]) == 3
    associator.prune(5)
    kept = associator.points[PointKind.VALVE]
    assert once not in kept and twice in kept and young in kept
    assert associator.dropped == 1
    assert twice.count == 2 and once.count == 1


def test_weighted_axis_fit_trusts_precise_samples_over_elevation_noise() -> None:
    rng = np.random.default_rng(1)
    direction = np.array([1.0, 0.0, 0.0])
    # A stereo view (2 cm everywhere) and a sonar view (0.5 m in elevation) of one pipe.
    precise, vague = np.diag([0.02, 0.02, 0.02]) ** 2, np.diag([0.02, 0.02, 0.5]) ** 2
    along = np.linspace(0.0, 4.0, 12)
    covariances = np.array([precise if i % 3 == 0 else vague for i in range(12)])
    samples = np.array(
        [
            s * direction + rng.multivariate_normal(np.zeros(3), c)
            for s, c in zip(along, covariances, strict=True)
        ]
    )
    _, d_plain, _ = axis_fit(samples)
    _, d_weighted, d_cov = axis_fit(samples, covariances)
    angle_weighted = np.degrees(np.arccos(abs(d_weighted @ direction)))
    angle_plain = np.degrees(np.arccos(abs(d_plain @ direction)))
    sigma_deg = np.degrees(np.sqrt(np.linalg.eigvalsh(d_cov).max()))
    assert angle_weighted <= 3.0 * sigma_deg < 2.0
    assert angle_plain > 2.0 * angle_weighted


def test_a_zero_length_view_has_an_unknown_direction() -> None:
    """A frontend's pipe of two identical samples (seen from a stereo extraction) must not
    break the fit: its direction comes out unknown."""
    samples = np.array([[1.0, 2.0, -3.0], [1.0, 2.0, -3.0]])
    covs = np.tile(np.eye(3) * SIGMA**2, (2, 1, 1))
    point, _, direction_cov = axis_fit(samples, covs)
    assert np.allclose(point, samples[0])
    assert np.sqrt(np.linalg.eigvalsh(direction_cov).max()) > 1.0


def test_pipe_observation_matches_its_run_not_a_parallel_one() -> None:
    associator = Associator(AssociationConfig())
    covs = np.tile(np.eye(3) * SIGMA**2, (6, 1, 1))
    line = np.outer(np.linspace(0.0, 3.0, 6), [1.0, 0.0, 0.0])
    near = associator.new_run(line, covs, frame=0)
    far = associator.new_run(line + np.array([0.0, 1.0, 0.0]), covs, frame=0)
    seen = line + np.array([1.0, 0.02, 0.0])  # overlaps the first, 2 cm off its axis
    assert associator.match_run(seen, covs, _no_drift) is near
    assert associator.match_run(seen + np.array([0.0, 0.98, 0.0]), covs, _no_drift) is far
    # No overlap along the axis (beyond the allowed gap): a different run.
    assert associator.match_run(seen + np.array([10.0, 0.0, 0.0]), covs, _no_drift) is None


def test_pcm_keeps_the_largest_consistent_set() -> None:
    cov = np.eye(3) * 0.05**2
    offsets = np.array([[1.0, 0.0, 0.0], [1.02, 0.01, 0.0], [0.98, -0.02, 0.0], [-2.0, 1.0, 0.0]])
    chosen = consistent_subset(offsets, np.tile(cov, (4, 1, 1)), 0.99)
    assert chosen == [0, 1, 2]


def test_pipe_determined_bounds_agree_with_the_eigenvalues() -> None:
    """The diagonal / trace shortcuts decide exactly as the largest eigenvalue does."""
    config = AssociationConfig()
    associator = Associator(config)
    rng = np.random.default_rng(4)
    limit = config.run_seed_max_sigma_m**2
    for scale in (0.05, 0.15, 0.25, 0.4, 1.0):
        for _ in range(20):
            a = rng.normal(0, scale, (8, 3, 3))
            covariances = a @ a.transpose(0, 2, 1) / 3.0
            expected = np.linalg.eigvalsh(covariances).max() <= limit
            assert associator.determined(covariances) == expected


def test_a_real_end_where_a_run_stops_is_a_junction_but_not_one_inside_it() -> None:
    """Past a run's end, an observation continues the run unless it says it starts there."""
    associator = Associator(AssociationConfig())
    covs = np.tile(np.eye(3) * SIGMA**2, (6, 1, 1))
    run = associator.new_run(np.outer(np.linspace(0.0, 3.0, 6), [1.0, 0.0, 0.0]), covs, 0)
    beyond = np.outer(np.linspace(3.1, 5.0, 6), [1.0, 0.0, 0.0])
    across = np.outer(np.linspace(1.0, 5.0, 6), [1.0, 0.0, 0.0])
    cut, valve = (PipeEnd.CUT, PipeEnd.CUT), (PipeEnd.VALVE, PipeEnd.CUT)
    # The next run of a straight line through a valve: it starts where this one stops.
    assert associator.match_run(beyond, covs, _no_drift, valve) is None
    assert associator.match_run(beyond[::-1], covs, _no_drift, valve[::-1]) is None
    # The same view with its start cut by the field of view goes on along the run.
    assert associator.match_run(beyond, covs, _no_drift, cut) is run
    # A claimed end 2 m inside the run is contradicted by it: the view continues the run.
    assert associator.match_run(across, covs, _no_drift, valve) is run
    # Once a node closes the end, nothing reaching past it joins.
    run.high_closed = True
    assert associator.match_run(beyond, covs, _no_drift, cut) is None


def test_overlapping_runs_on_one_line_are_duplicates_unless_a_node_joins_them() -> None:
    associator = Associator(AssociationConfig())
    covs = np.tile(np.eye(3) * SIGMA**2, (6, 1, 1))
    x, y = np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0])
    first = associator.new_run(np.outer(np.linspace(0.0, 3.0, 6), x), covs, 0)
    second = associator.new_run(np.outer(np.linspace(2.0, 5.0, 6), x) + 0.01 * y, covs, 1)
    beside = associator.new_run(np.outer(np.linspace(0.0, 3.0, 6), x) + 0.5 * y, covs, 2)
    for run in (first, second, beside):
        run.key = run.id  # confirmed
    assert [r.id for r in associator.duplicate_candidates(first)] == [second.id, beside.id]
    sigma = np.eye(3) * 0.02**2, np.eye(3) * 0.01**2
    gate = chi2_gate(0.99, 4)
    assert lines_d2(first, second, (sigma, sigma), 0.05, 0.03) < gate
    assert lines_d2(first, beside, (sigma, sigma), 0.05, 0.03) > gate
    # Runs either side of one valve meet there: never duplicates, whatever their extents.
    first.nodes[99], second.nodes[99] = 1, 0
    assert [r.id for r in associator.duplicate_candidates(first)] == [beside.id]


def test_one_early_false_end_claim_does_not_split_the_pipe() -> None:
    """A view that calls the pipe's far end real where it went on out of range (as a sonar
    does on half its traces) must not close the run there: every later view reaches past it."""
    scene = make_scene(seed=0, loops=1)
    # The run is confirmed by then; the view reaches 1.5 m from the first elbow.
    early = [o for o in scene.observations if isinstance(o, PipeObservation)][8]
    assert early.ends == (PipeEnd.ELBOW, PipeEnd.CUT)
    claims = dataclasses.replace(early, ends=(PipeEnd.ELBOW, PipeEnd.END))
    observations = [claims if o is early else o for o in scene.observations]
    scene = dataclasses.replace(scene, observations=observations)
    backend = Backend(BackendConfig(), lambda frame: np.eye(4), world_T_body0=scene.truth.poses[0])
    result = feed(backend, scene)
    (run,) = result.map.pipe_runs
    assert abs(run.length_m - np.linalg.norm(scene.run[1] - scene.run[0])) < 0.05


def test_a_run_started_past_a_false_junction_is_merged_once_the_runs_overlap() -> None:
    """A view that wrongly says the pipe starts at the valve in its middle starts a second run
    there; once the first run has grown into it, the two are found to be one line and merged."""
    scene = make_scene(seed=0, loops=1)
    p0, p1 = scene.run
    along = (p1 - p0) / np.linalg.norm(p1 - p0)
    samples = p0 + np.outer(np.linspace(3.0, 5.0, 9), along)  # from the valve at 3 m onwards

    def false_start(index: int) -> tuple[PipeObservation, None]:
        body_T_world = np.linalg.inv(scene.truth.poses[index])
        body = samples @ body_T_world[:3, :3].T + body_T_world[:3, 3]
        covs = np.tile(np.eye(3) * SIGMA**2, (len(body), 1, 1))
        ends = (PipeEnd.VALVE, PipeEnd.CUT)
        stamp = int(scene.truth.stamps_ns[index])
        return PipeObservation(stamp, "base_link", body, covs, 0.2, ends), None

    # Seen in two keyframes while the first run still ends more than a metre short of it.
    extra = {index: [false_start(index)] for index in (15, 22)}
    backend = Backend(BackendConfig(), lambda frame: np.eye(4), world_T_body0=scene.truth.poses[0])
    result = feed(backend, scene, extra=extra)
    assert result.stats["runs_merged"] >= 1
    (run,) = result.map.pipe_runs
    assert abs(run.length_m - np.linalg.norm(p1 - p0)) < 0.05
