"""Timestamp association of a reference and an estimated trajectory.

The semantics are evo's ``associate_trajectories`` (nearest-time method), so numbers agree
with evo to the last bit:

- the trajectory with fewer poses is the one iterated (ties: the estimate); each of its poses
  is matched to the nearest pose of the other one, if that is within ``max_diff_s``. So every
  pose of the shorter trajectory is used at most once; a pose of the longer one can in
  principle be the nearest of two (only when ``max_diff_s`` exceeds half the spacing);
- ``offset_s`` is added to the estimate's stamps (``t_ref ~ t_est + offset_s``);
- stamps are compared as float64 seconds, exactly as evo parses them from the file text, so
  a difference of exactly ``max_diff_s`` is decided the same way;
- poses outside the other's time range +- ``max_diff_s`` are dropped (partial overlap);
- unsorted stamps fall back to a linear nearest search (first minimum), as evo does.

When nothing matches, :class:`AssociationError` names both time ranges and the parameters.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from eval.trajectory import NS_PER_S, Trajectory


class AssociationError(ValueError):
    """No pose pair within the time tolerance; the message has both ranges and the parameters."""


@dataclass(frozen=True)
class Association:
    """Matched pairs: ``ref.subset(ref_indices)`` and ``est.subset(est_indices)`` align."""

    ref_indices: np.ndarray
    est_indices: np.ndarray

    def __len__(self) -> int:
        return int(self.ref_indices.shape[0])


def stamps_seconds(trajectory: Trajectory) -> np.ndarray:
    """Stamps as the float64 seconds nearest to the exact ns value (Python's int division is
    correctly rounded; numpy's ``ns / 1e9`` is not once ns exceeds 2**53, i.e. Unix time)."""
    return np.array([int(ns) / NS_PER_S for ns in trajectory.stamps_ns], dtype=np.float64)


def matching_indices(
    stamps_1: np.ndarray, stamps_2: np.ndarray, max_diff_s: float, offset_2_s: float
) -> tuple[np.ndarray, np.ndarray]:
    """For each stamp of ``stamps_1``, the nearest of ``stamps_2 + offset_2_s`` within
    ``max_diff_s``; returns the index arrays (into 1, into 2) of the matches."""
    stamps_1 = np.asarray(stamps_1, dtype=np.float64)
    stamps_2 = np.asarray(stamps_2, dtype=np.float64) + offset_2_s
    if stamps_1.size == 0 or stamps_2.size == 0:
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
    if not np.all(np.diff(stamps_2) >= 0):
        # Unsorted: nearest by brute force; argmin keeps the first of equal distances.
        # Row chunks bound the memory of the distance matrix.
        nearest = np.concatenate([
            np.argmin(np.abs(stamps_2[None, :] - chunk[:, None]), axis=1)
            for chunk in np.array_split(stamps_1, -(-stamps_1.size * stamps_2.size // 2**22))
        ])
        keep = np.abs(stamps_2[nearest] - stamps_1) <= max_diff_s
        return np.flatnonzero(keep), nearest[keep].astype(np.int64)
    upper = np.minimum(np.searchsorted(stamps_2, stamps_1, side="right"), stamps_2.size - 1)
    diff_upper = stamps_2[upper] - stamps_1
    diff_lower = np.full(stamps_1.shape, np.inf)
    has_lower = upper > 0
    diff_lower[has_lower] = stamps_1[has_lower] - stamps_2[upper[has_lower] - 1]
    in_range = (stamps_1 >= stamps_2[0] - max_diff_s) & (stamps_1 <= stamps_2[-1] + max_diff_s)
    take_upper = in_range & (diff_upper <= max_diff_s) & (diff_upper < diff_lower)
    take_lower = in_range & ~take_upper & (diff_lower <= max_diff_s) & (diff_lower <= diff_upper)
    matched = take_upper | take_lower
    best = np.where(take_upper, upper, upper - 1)
    return np.flatnonzero(matched), best[matched].astype(np.int64)


def _time_range(stamps_s: np.ndarray) -> str:
    if stamps_s.size == 0:
        return "empty"
    return f"[{stamps_s.min():.9f}, {stamps_s.max():.9f}] s ({stamps_s.size} poses)"


def associate(
    ref: Trajectory, est: Trajectory, max_diff_s: float = 0.01, offset_s: float = 0.0
) -> Association:
    """Pair the poses of ``ref`` and ``est`` by nearest stamp (evo's semantics, see the module
    docstring); raises :class:`AssociationError` when no pair is within ``max_diff_s``."""
    ref_s, est_s = stamps_seconds(ref), stamps_seconds(est)
    est_longer = len(est) > len(ref)
    if est_longer:
        ref_idx, est_idx = matching_indices(ref_s, est_s, max_diff_s, offset_s)
    else:
        est_idx, ref_idx = matching_indices(est_s, ref_s, max_diff_s, -offset_s)
    if ref_idx.size == 0:
        raise AssociationError(
            f"no matching timestamps: reference {_time_range(ref_s)}, estimate "
            f"{_time_range(est_s)} (+ offset {offset_s} s), max diff {max_diff_s} s; "
            "check --offset / --max-diff and that both files use the same clock"
        )
    return Association(ref_idx.astype(np.int64), est_idx.astype(np.int64))
