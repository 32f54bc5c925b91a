"""Trajectory metrics: evo's published KITTI value, a cross-check against evo itself on TUM
files (timestamps, partial overlap, offset), and analytic cases for what evo lacks."""

from __future__ import annotations

import copy
import json

import numpy as np
import pytest
from conftest import real_data
from scipy.spatial.transform import Rotation

from eval.config import EvaluationConfig
from eval.metrics import evaluate, kitti_drift
from eval.sync import AssociationError, associate
from eval.trajectory import NS_PER_S, Trajectory, format_trajectory, read_trajectory

TOLERANCE = 1e-9  # ours vs evo: the same arithmetic up to summation order
STAT_KEYS = ("rmse", "mean", "median", "std", "min", "max", "sse")


def _kitti_pair():
    folder = real_data("trajectories")
    ref = read_trajectory(folder / "KITTI_00_gt.txt", "kitti")
    est = read_trajectory(folder / "KITTI_00_ORB.txt", "kitti")
    return folder, ref, est


def test_kitti_00_orb_reproduces_evo_published_ape():
    folder, ref, est = _kitti_pair()
    metrics = evaluate(ref, est, EvaluationConfig(alignment="se3"))
    assert metrics.matched == 4541 and metrics.alignment.method == "se3"
    assert abs(metrics.ate.rmse - 1.3034497145650266) < 1e-6
    published = json.loads((folder / "KITTI_00_ORB_ape_stats_reference.json").read_text())
    ours = metrics.ate.to_json()
    for key, value in published.items():
        assert abs(ours[key] - value) < 1e-6 * max(1.0, abs(value)), key


def test_kitti_00_orb_drift_matches_the_orb_slam2_paper():
    # ORB-SLAM2 (Mur-Artal & Tardos 2017, Table 2), sequence 00: 0.70 % and 0.25 deg/100 m.
    _, ref, est = _kitti_pair()
    drift = kitti_drift(ref, est)
    assert drift is not None and drift.segments > 3000
    assert round(drift.translation_percent, 2) == 0.70
    assert round(drift.rotation_deg_per_100m, 2) == 0.25


def _vehicle_path(n: int, seed: int) -> np.ndarray:
    """(n, 4, 4) poses of a smooth 3-D survey path: forward speed, wandering yaw, small roll
    and pitch, a slow depth change."""
    rng = np.random.default_rng(seed)
    yaw = np.cumsum(rng.normal(0.0, 0.05, n))
    roll, pitch = rng.normal(0.0, 0.05, n), rng.normal(0.0, 0.05, n)
    speed = 0.5 + 0.3 * rng.random(n)
    steps = np.stack([speed * np.cos(yaw), speed * np.sin(yaw), rng.normal(0.0, 0.05, n)], axis=1)
    poses = np.tile(np.eye(4), (n, 1, 1))
    poses[:, :3, :3] = Rotation.from_euler("xyz", np.stack([roll, pitch, yaw], axis=1)).as_matrix()
    poses[:, :3, 3] = np.cumsum(steps, axis=0)
    return poses


def _estimate_of(poses: np.ndarray, seed: int, scale: float = 1.0) -> np.ndarray:
    """The poses seen from another world frame, with a scale, drift and noise."""
    rng = np.random.default_rng(seed)
    n = poses.shape[0]
    world_est_T_world_ref = np.eye(4)
    world_est_T_world_ref[:3, :3] = Rotation.from_rotvec(rng.normal(0.0, 0.6, 3)).as_matrix()
    world_est_T_world_ref[:3, 3] = rng.normal(0.0, 5.0, 3)
    est = poses.copy()
    est[:, :3, 3] = est[:, :3, 3] * scale + np.cumsum(rng.normal(0.0, 0.03, (n, 3)), axis=0)
    noise = Rotation.from_rotvec(rng.normal(0.0, 0.01, (n, 3))).as_matrix()
    est[:, :3, :3] = est[:, :3, :3] @ noise
    return np.einsum("ij,njk->nik", world_est_T_world_ref, est)


def _write_pair(tmp_path, est_longer: bool, offset_s: float, seed: int = 3):
    """TUM files of a reference and an estimate that overlap partly, with stamp jitter of up
    to 15 ms (so a 10 ms tolerance drops some poses) and the estimate's clock offset."""
    rng = np.random.default_rng(seed)
    n = 400
    poses = _vehicle_path(n, seed)
    stamps_ns = 1_700_000_000 * NS_PER_S + np.cumsum(rng.integers(80, 120, n)) * 1_000_000
    ref_idx = np.arange(0, 330, 2) if est_longer else np.arange(0, 330)
    est_idx = np.arange(40, n)
    jitter_ns = rng.integers(-15_000_000, 15_000_000, est_idx.size)
    est_stamps = stamps_ns[est_idx] + jitter_ns - int(offset_s * NS_PER_S)
    ref = Trajectory(stamps_ns[ref_idx], poses[ref_idx])
    est = Trajectory(est_stamps, _estimate_of(poses[est_idx], seed + 1, scale=0.8))
    ref_path, est_path = tmp_path / "ref.tum", tmp_path / "est.tum"
    ref_path.write_text(format_trajectory(ref, "tum"))
    est_path.write_text(format_trajectory(est, "tum"))
    return ref_path, est_path


def _evo_results(ref_path, est_path, config: EvaluationConfig) -> dict[str, float]:
    """evo's numbers for the same files and settings (association, APE, RPE)."""
    from evo.core import sync
    from evo.core.metrics import PoseRelation, Unit
    from evo.main_ape import ape
    from evo.main_rpe import rpe
    from evo.tools import file_interface

    ref = file_interface.read_tum_trajectory_file(str(ref_path))
    est = file_interface.read_tum_trajectory_file(str(est_path))
    ref, est = sync.associate_trajectories(
        ref, est, max_diff=config.max_diff_s, offset_2=config.offset_s
    )
    align = {
        "align": config.alignment != "none",
        "correct_scale": config.alignment == "sim3",
        "n_to_align": config.n_to_align or -1,
    }
    results = {"matched": ref.num_poses}
    for prefix, relation in (
        ("ate", PoseRelation.translation_part),
        ("ate_full", PoseRelation.full_transformation),
        ("ate_rotation_deg", PoseRelation.rotation_angle_deg),
    ):
        stats = ape(copy.deepcopy(ref), copy.deepcopy(est), relation, **align).stats
        results.update({f"{prefix}.{key}": value for key, value in stats.items()})
    for prefix, relation in (
        ("rpe", PoseRelation.translation_part),
        ("rpe.rotation_deg", PoseRelation.rotation_angle_deg),
    ):
        result = rpe(
            copy.deepcopy(ref),
            copy.deepcopy(est),
            relation,
            delta=config.rpe_delta,
            delta_unit=Unit.frames if config.rpe_delta_unit == "f" else Unit.meters,
            all_pairs=config.rpe_all_pairs,
            **align,
        )
        results.update({f"{prefix}.{key}": value for key, value in result.stats.items()})
    return results


def _ours(ref_path, est_path, config: EvaluationConfig) -> dict[str, float]:
    metrics = evaluate(read_trajectory(ref_path), read_trajectory(est_path), config).to_json()
    flat = {"matched": metrics["matched"]}
    for prefix in ("ate", "ate_full", "ate_rotation_deg", "rpe", "rpe.rotation_deg"):
        node = metrics
        for part in prefix.split("."):
            node = node[part]
        flat.update({f"{prefix}.{key}": node[key] for key in STAT_KEYS})
    return flat


def _max_abs_diff(ours: dict[str, float], theirs: dict[str, float]) -> float:
    assert ours["matched"] == theirs["matched"]
    return max(abs(ours[key] - theirs[key]) / max(1.0, abs(theirs[key])) for key in theirs)


@pytest.mark.parametrize("alignment", ["none", "se3", "sim3"])
@pytest.mark.parametrize("est_longer", [False, True])
def test_ape_and_rpe_in_frames_match_evo(tmp_path, alignment, est_longer):
    pytest.importorskip("evo")
    ref_path, est_path = _write_pair(tmp_path, est_longer, offset_s=0.25)
    config = EvaluationConfig(alignment=alignment, offset_s=0.25, rpe_delta=3, rpe_delta_unit="f")
    ours, theirs = _ours(ref_path, est_path, config), _evo_results(ref_path, est_path, config)
    shorter = 165 if est_longer else 330
    assert 50 < ours["matched"] < shorter  # partial overlap and jitter both dropped poses
    assert _max_abs_diff(ours, theirs) < TOLERANCE


@pytest.mark.parametrize(
    ("alignment", "all_pairs", "n_to_align"),
    [("se3", False, None), ("sim3", False, None), ("sim3", True, None), ("se3", False, 60)],
)
def test_rpe_in_metres_and_partial_alignment_match_evo(tmp_path, alignment, all_pairs, n_to_align):
    pytest.importorskip("evo")
    ref_path, est_path = _write_pair(tmp_path, est_longer=False, offset_s=-1.5)
    config = EvaluationConfig(
        alignment=alignment,
        offset_s=-1.5,
        rpe_delta=5.0,
        rpe_delta_unit="m",
        rpe_all_pairs=all_pairs,
        n_to_align=n_to_align,
    )
    ours, theirs = _ours(ref_path, est_path, config), _evo_results(ref_path, est_path, config)
    assert _max_abs_diff(ours, theirs) < TOLERANCE


def test_association_matches_evo_on_a_tolerance_boundary_and_unsorted_stamps():
    pytest.importorskip("evo")
    from evo.core.sync import matching_time_indices

    from eval.sync import matching_indices

    rng = np.random.default_rng(8)
    # 100 Hz stamps exactly one tolerance apart: evo decides these in float64 seconds.
    stamps_1 = 1_600_000_000.0 + np.arange(200) * 0.01
    stamps_2 = np.concatenate([stamps_1[::3] + 0.01, stamps_1[1::3] + 0.004])
    for second in (np.sort(stamps_2), rng.permutation(stamps_2)):
        for offset in (0.0, -0.01, 0.005):
            ours = matching_indices(stamps_1, second, 0.01, offset)
            theirs = matching_time_indices(stamps_1, second, 0.01, offset)
            assert [a.tolist() for a in ours] == [list(t) for t in theirs]


def test_no_overlap_error_names_both_ranges_and_parameters():
    poses = np.tile(np.eye(4), (5, 1, 1))
    ref = Trajectory(np.arange(5) * NS_PER_S, poses)
    est = Trajectory((100 + np.arange(5)) * NS_PER_S, poses)
    with pytest.raises(AssociationError) as error:
        associate(ref, est, max_diff_s=0.02, offset_s=3.0)
    message = str(error.value)
    assert "[0.000000000, 4.000000000] s" in message
    assert "[100.000000000, 104.000000000] s" in message
    assert "max diff 0.02 s" in message and "offset 3.0 s" in message


def test_4dof_absorbs_yaw_and_translation_but_not_roll():
    ref = Trajectory(np.arange(300) * NS_PER_S, _vehicle_path(300, seed=5))
    world_est_T_world_ref = np.eye(4)
    world_est_T_world_ref[:3, :3] = Rotation.from_euler("z", 1.1).as_matrix()
    world_est_T_world_ref[:3, 3] = (4.0, -7.0, 2.0)
    est = ref.transformed(world_est_T_world_ref)
    config = EvaluationConfig(alignment="4dof")
    assert evaluate(ref, est, config).ate.max < 1e-9
    tilted = np.eye(4)
    tilted[:3, :3] = Rotation.from_euler("x", 0.05).as_matrix()
    est_tilted = est.transformed(tilted)
    assert evaluate(ref, est_tilted, config).ate.rmse > 0.1  # a roll error stays visible
    assert evaluate(ref, est_tilted, EvaluationConfig(alignment="se3")).ate.max < 1e-9


def test_sim3_recovers_scale_and_final_error_is_a_fraction_of_distance():
    ref = Trajectory(np.arange(300) * NS_PER_S, _vehicle_path(300, seed=6))
    scaled = ref.poses.copy()
    scaled[:, :3, 3] *= 0.5
    metrics = evaluate(ref, Trajectory(ref.stamps_ns, scaled), EvaluationConfig(alignment="sim3"))
    assert abs(metrics.alignment.scale - 2.0) < 1e-12 and metrics.ate.max < 1e-9
    assert np.allclose(metrics.est_aligned.positions, metrics.ref_matched.positions, atol=1e-9)
    shifted = ref.poses.copy()
    shifted[-1, :3, 3] += (0.0, 3.0, 4.0)
    metrics = evaluate(ref, Trajectory(ref.stamps_ns, shifted), EvaluationConfig(alignment="none"))
    assert abs(metrics.final_error_m - 5.0) < 1e-12
    expected = 100.0 * 5.0 / ref.path_length_m()
    assert abs(metrics.final_error_percent_of_distance - expected) < 1e-12


def test_drift_of_a_constant_scale_error_on_a_straight_line():
    # 1 m steps along x; the estimate is 2 % too long. A segment of length L ends at the first
    # pose strictly beyond L metres, i.e. L + 1 m later, so its error is 0.02 (L + 1) / L.
    n = 1001
    poses = np.tile(np.eye(4), (n, 1, 1))
    poses[:, 0, 3] = np.arange(n, dtype=float)
    ref = Trajectory(np.arange(n) * NS_PER_S, poses)
    est_poses = poses.copy()
    est_poses[:, 0, 3] *= 1.02
    drift = kitti_drift(ref, Trajectory(ref.stamps_ns, est_poses), (100.0, 200.0), step_frames=10)
    starts = {100.0: len(range(0, n - 101, 10)), 200.0: len(range(0, n - 201, 10))}
    errors = [0.02 * (length + 1) / length for length, k in starts.items() for _ in range(k)]
    assert drift.segments == len(errors)
    assert abs(drift.translation_percent - 100.0 * np.mean(errors)) < 1e-9
    assert drift.rotation_deg_per_100m == 0.0
    assert kitti_drift(ref, ref, (2000.0,)) is None
