"""Association: chi-square gating, the validation-count confirmation, line fits, PCM."""

from __future__ import annotations

import numpy as np

from frontends.observations import PointKind
from landmarks.association import Associator, axis_fit, chi2_gate, consistent_subset
from slam.backend_config import AssociationConfig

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
