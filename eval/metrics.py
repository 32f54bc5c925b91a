"""Trajectory error metrics: ATE (APE), RPE, KITTI drift and final-position error.

numpy and scipy only (no GTSAM). The definitions are evo's (APE / RPE, ``evo.core.metrics``)
and the KITTI odometry devkit's (drift), so results compare with numbers published with those
tools:

- ATE: ``|p_est - p_ref|`` per matched pose after alignment (evo APE, translation part);
  ``ate_full`` is evo's full-transformation variant ``|inv(est) ref - I|_F`` (unitless) and
  ``ate_rotation_deg`` the angle of ``inv(R_est) R_ref``.
- RPE: ``E = inv(inv(Q_i) Q_j) inv(P_i) P_j`` over pose pairs (i, j) picked on the aligned
  estimate (evo's default): every ``delta`` frames, or each time ``delta`` metres were
  travelled; ``all_pairs`` uses every start pose (metres: nearest path distance within 10 %).
- Drift (KITTI): sub-sequences starting every ``drift_step_frames`` poses, each ending at the
  first pose past ``L`` metres of reference path; mean of translation error / L (in %) and
  rotation error / L (in deg per 100 m) over all of them.
- Final error: distance between the last matched aligned estimate and reference positions,
  also as a percentage of the reference path length over the matched poses.

Statistics are evo's: rmse, mean, median, std (population, ddof = 0), min, max, sse.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from eval.align import Alignment, fit_alignment
from eval.config import KITTI_SEGMENT_LENGTHS_M, EvaluationConfig
from eval.sync import associate
from eval.trajectory import NS_PER_S, Trajectory

# evo accepts an all-pairs metre delta when the path distance is within 10 % of it.
RPE_REL_DELTA_TOL = 0.1


@dataclass(frozen=True)
class ErrorStats:
    """Summary of an error array (evo's statistics; std is the population std)."""

    rmse: float
    mean: float
    median: float
    std: float
    min: float
    max: float
    sse: float
    count: int

    @staticmethod
    def of(errors: np.ndarray) -> ErrorStats:
        """The statistics of a non-empty 1-D error array."""
        errors = np.asarray(errors, dtype=float)
        if errors.size == 0:
            raise ValueError("error statistics of an empty error array")
        squared = errors**2
        return ErrorStats(
            rmse=float(np.sqrt(np.mean(squared))),
            mean=float(np.mean(errors)),
            median=float(np.median(errors)),
            std=float(np.std(errors)),
            min=float(np.min(errors)),
            max=float(np.max(errors)),
            sse=float(np.sum(squared)),
            count=int(errors.size),
        )

    def to_json(self) -> dict[str, Any]:
        """The statistics as a JSON object."""
        return asdict(self)


def _inverse(poses: np.ndarray) -> np.ndarray:
    inverse = np.tile(np.eye(4), (poses.shape[0], 1, 1))
    rotation_t = np.transpose(poses[:, :3, :3], (0, 2, 1))
    inverse[:, :3, :3] = rotation_t
    inverse[:, :3, 3] = -np.einsum("nij,nj->ni", rotation_t, poses[:, :3, 3])
    return inverse


def _relative(poses_a: np.ndarray, poses_b: np.ndarray) -> np.ndarray:
    """``inv(a) @ b`` for stacks of rigid transforms."""
    return _inverse(poses_a) @ poses_b


def _rotation_angles_rad(rotations: np.ndarray) -> np.ndarray:
    return np.linalg.norm(Rotation.from_matrix(rotations).as_rotvec(), axis=1)


def ate_errors(ref: Trajectory, est_aligned: Trajectory) -> np.ndarray:
    """Translation APE per matched pose, metres."""
    return np.linalg.norm(est_aligned.positions - ref.positions, axis=1)


def ate_full_errors(ref: Trajectory, est_aligned: Trajectory) -> np.ndarray:
    """evo's full-transformation APE ``|inv(est) ref - I|_F`` per pose (unitless)."""
    error = _relative(est_aligned.poses, ref.poses) - np.eye(4)
    return np.linalg.norm(error, axis=(1, 2))


def ate_rotation_errors_rad(ref: Trajectory, est_aligned: Trajectory) -> np.ndarray:
    """Rotation angle of ``inv(R_est) R_ref`` per pose, radians."""
    rotations = np.transpose(est_aligned.poses[:, :3, :3], (0, 2, 1)) @ ref.poses[:, :3, :3]
    return _rotation_angles_rad(rotations)


def _cumulative_distances(positions: np.ndarray) -> np.ndarray:
    steps = np.linalg.norm(np.diff(positions, axis=0), axis=1)
    return np.concatenate([[0.0], np.cumsum(steps)])


def rpe_pairs(
    poses: np.ndarray, delta: float, delta_unit: str, all_pairs: bool = False
) -> np.ndarray:
    """(K, 2) index pairs ``(i, j)`` at ``delta`` frames (``f``) or metres travelled (``m``),
    with evo's rules; raises ValueError when none exist."""
    n = poses.shape[0]
    if delta_unit == "f":
        if float(delta) != int(delta) or delta < 1:
            raise ValueError(f"RPE: delta in frames must be a positive integer, got {delta}")
        step = int(delta)
        starts = np.arange(n - step) if all_pairs else np.arange(0, n, step)[:-1]
        pairs = np.stack([starts, starts + step], axis=1) if starts.size else np.zeros((0, 2))
    elif delta_unit == "m":
        pairs = _pairs_by_path(poses[:, :3, 3], float(delta), all_pairs)
    else:
        raise ValueError(f"RPE: delta unit must be 'f' (frames) or 'm' (metres): {delta_unit!r}")
    if len(pairs) == 0:
        raise ValueError(
            f"RPE: delta = {delta} ({delta_unit}) gives no pose pair among {n} matched poses; "
            "use a smaller --delta"
        )
    return np.asarray(pairs, dtype=np.int64).reshape(-1, 2)


def _pairs_by_path(positions: np.ndarray, delta: float, all_pairs: bool) -> list[tuple[int, int]]:
    if all_pairs:
        distances = _cumulative_distances(positions)
        tolerance = delta * RPE_REL_DELTA_TOL
        pairs = []
        for i in range(distances.size - 1):
            ahead = distances[i + 1 :] - distances[i]
            nearest = int(np.argmin(np.abs(ahead - delta)))
            if abs(ahead[nearest] - delta) <= tolerance:
                pairs.append((i, i + 1 + nearest))
        return pairs
    # Consecutive: a new pair end each time the path since the last end reaches delta.
    # A running sum (not cumulative differences) reproduces evo's float arithmetic.
    steps = np.linalg.norm(np.diff(positions, axis=0), axis=1)
    ends = [0]
    travelled = 0.0
    for i, step in enumerate(steps.tolist(), start=1):
        travelled += step
        if travelled >= delta:
            ends.append(i)
            travelled = 0.0
    return list(itertools.pairwise(ends))


@dataclass(frozen=True)
class RpeResult:
    """Relative pose error over the pairs at ``delta`` (``delta_unit`` f or m)."""

    translation: ErrorStats
    rotation_deg: ErrorStats
    delta: float
    delta_unit: str
    all_pairs: bool
    pairs: int

    def to_json(self) -> dict[str, Any]:
        """The translation statistics at the top level (metres), then the rotation and setup."""
        return {
            **self.translation.to_json(),
            "rotation_deg": self.rotation_deg.to_json(),
            "delta": self.delta,
            "delta_unit": self.delta_unit,
            "all_pairs": self.all_pairs,
            "pairs": self.pairs,
        }


def rpe(
    ref: Trajectory,
    est_aligned: Trajectory,
    delta: float = 1.0,
    delta_unit: str = "f",
    all_pairs: bool = False,
) -> RpeResult:
    """RPE of matched trajectories, pairs picked on the estimate as evo does by default."""
    pairs = rpe_pairs(est_aligned.poses, delta, delta_unit, all_pairs)
    ref_rel = _relative(ref.poses[pairs[:, 0]], ref.poses[pairs[:, 1]])
    est_rel = _relative(est_aligned.poses[pairs[:, 0]], est_aligned.poses[pairs[:, 1]])
    error = _relative(ref_rel, est_rel)
    return RpeResult(
        translation=ErrorStats.of(np.linalg.norm(error[:, :3, 3], axis=1)),
        rotation_deg=ErrorStats.of(np.rad2deg(_rotation_angles_rad(error[:, :3, :3]))),
        delta=int(delta) if delta_unit == "f" else float(delta),
        delta_unit=delta_unit,
        all_pairs=all_pairs,
        pairs=int(pairs.shape[0]),
    )


@dataclass(frozen=True)
class KittiDrift:
    """KITTI odometry drift: mean relative errors over sub-sequences of fixed lengths."""

    translation_percent: float
    rotation_deg_per_100m: float
    segments: int
    segment_lengths_m: tuple[float, ...]

    def to_json(self) -> dict[str, Any]:
        """The drift as a JSON object."""
        return {**asdict(self), "segment_lengths_m": list(self.segment_lengths_m)}


def kitti_drift(
    ref: Trajectory,
    est_aligned: Trajectory,
    segment_lengths_m: Sequence[float] = KITTI_SEGMENT_LENGTHS_M,
    step_frames: int = 10,
) -> KittiDrift | None:
    """KITTI devkit drift (``calcSequenceErrors``); None when the reference path is shorter
    than every segment length."""
    distances = _cumulative_distances(ref.positions)
    firsts, lasts, lengths = [], [], []
    for first in range(0, len(ref), step_frames):
        for length in segment_lengths_m:
            # First pose strictly beyond `length` metres of path from `first`.
            last = int(np.searchsorted(distances, distances[first] + length, side="right"))
            if last < len(ref):
                firsts.append(first)
                lasts.append(last)
                lengths.append(float(length))
    if not firsts:
        return None
    ref_delta = _relative(ref.poses[firsts], ref.poses[lasts])
    est_delta = _relative(est_aligned.poses[firsts], est_aligned.poses[lasts])
    error = _relative(est_delta, ref_delta)
    lengths_array = np.array(lengths)
    cos_angle = np.clip(0.5 * (np.trace(error[:, :3, :3], axis1=1, axis2=2) - 1.0), -1.0, 1.0)
    rotation_per_m = np.arccos(cos_angle) / lengths_array
    translation_per_m = np.linalg.norm(error[:, :3, 3], axis=1) / lengths_array
    return KittiDrift(
        translation_percent=float(100.0 * translation_per_m.mean()),
        rotation_deg_per_100m=float(100.0 * np.rad2deg(rotation_per_m.mean())),
        segments=len(firsts),
        segment_lengths_m=tuple(float(v) for v in segment_lengths_m),
    )


@dataclass(frozen=True)
class TrajectoryMetrics:
    """Every trajectory metric of one estimate against one reference, with how it was computed.
    ``ref_matched`` and ``est_aligned`` are the matched poses (estimate after alignment), for
    plots of the error against time or distance."""

    ref_matched: Trajectory
    est_aligned: Trajectory
    alignment: Alignment
    matched: int
    ref_poses: int
    est_poses: int
    max_diff_s: float
    offset_s: float
    ate: ErrorStats
    ate_full: ErrorStats
    ate_rotation_deg: ErrorStats
    rpe: RpeResult
    drift: KittiDrift | None
    distance_m: float
    final_error_m: float
    duration_s: float

    @property
    def final_error_percent_of_distance(self) -> float | None:
        """Final-position error over the reference path length, in %; None for no motion."""
        if self.distance_m <= 0.0:
            return None
        return 100.0 * self.final_error_m / self.distance_m

    def to_json(self) -> dict[str, Any]:
        """One JSON object (plain numbers, None for undefined values; no NaN)."""
        return {
            "alignment": self.alignment.method,
            "scale": self.alignment.scale,
            "aligned_poses": self.alignment.n_used,
            "ref_T_est": self.alignment.rigid.tolist(),
            "matched": self.matched,
            "ref_poses": self.ref_poses,
            "est_poses": self.est_poses,
            "max_diff_s": self.max_diff_s,
            "offset_s": self.offset_s,
            "ate": self.ate.to_json(),
            "ate_full": self.ate_full.to_json(),
            "ate_rotation_deg": self.ate_rotation_deg.to_json(),
            "rpe": self.rpe.to_json(),
            "drift": None if self.drift is None else self.drift.to_json(),
            "distance_m": self.distance_m,
            "duration_s": self.duration_s,
            "final_error_m": self.final_error_m,
            "final_error_percent_of_distance": self.final_error_percent_of_distance,
        }


def evaluate(
    ref: Trajectory, est: Trajectory, config: EvaluationConfig | None = None
) -> TrajectoryMetrics:
    """Associate, align and measure ``est`` against ``ref`` (reference first, like evo)."""
    config = config or EvaluationConfig()
    pairs = associate(ref, est, config.max_diff_s, config.offset_s)
    ref_matched = ref.subset(pairs.ref_indices)
    est_matched = est.subset(pairs.est_indices)
    alignment = fit_alignment(ref_matched, est_matched, config.alignment, config.n_to_align)
    est_aligned = alignment.apply(est_matched)
    stamps = ref_matched.stamps_ns
    rotation_errors_deg = np.rad2deg(ate_rotation_errors_rad(ref_matched, est_aligned))
    return TrajectoryMetrics(
        ref_matched=ref_matched,
        est_aligned=est_aligned,
        alignment=alignment,
        matched=len(pairs),
        ref_poses=len(ref),
        est_poses=len(est),
        max_diff_s=config.max_diff_s,
        offset_s=config.offset_s,
        ate=ErrorStats.of(ate_errors(ref_matched, est_aligned)),
        ate_full=ErrorStats.of(ate_full_errors(ref_matched, est_aligned)),
        ate_rotation_deg=ErrorStats.of(rotation_errors_deg),
        rpe=rpe(
            ref_matched, est_aligned, config.rpe_delta, config.rpe_delta_unit, config.rpe_all_pairs
        ),
        drift=kitti_drift(
            ref_matched, est_aligned, config.drift_segment_lengths_m, config.drift_step_frames
        ),
        distance_m=ref_matched.path_length_m(),
        final_error_m=float(np.linalg.norm(est_aligned.positions[-1] - ref_matched.positions[-1])),
        duration_s=int(stamps.max() - stamps.min()) / NS_PER_S,
    )
