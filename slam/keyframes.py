"""Keyframes from dead reckoning, and the DR delta from a keyframe to any stamp.

Odometry increments are chained into a DR trajectory (``world_T_body`` in the frame of the
first pose). A new keyframe is made whenever the motion since the last keyframe crosses the
distance, angle or time threshold. An observation stamped between keyframes attaches to the
nearest keyframe through the interpolated DR delta, whose covariance is the keyframe
interval's covariance scaled by the fraction of the interval it spans.
"""

from __future__ import annotations

import bisect
from dataclasses import dataclass

import gtsam
import numpy as np

from frontends.observations import Odometry
from slam.backend_config import KeyframeConfig


def compose_covariance(cov_ab: np.ndarray, b_T_c: np.ndarray, cov_bc: np.ndarray) -> np.ndarray:
    """Covariance of ``a_T_c = a_T_b b_T_c`` (right perturbations, independent parts)."""
    adjoint = gtsam.Pose3(b_T_c).inverse().AdjointMap()
    return adjoint @ cov_ab @ adjoint.T + cov_bc


def _rigid_inverse(a_T_b: np.ndarray) -> np.ndarray:
    """``b_T_a`` of a 4 x 4 rigid transform (transpose, not a general inverse)."""
    b_T_a = np.eye(4)
    b_T_a[:3, :3] = a_T_b[:3, :3].T
    b_T_a[:3, 3] = -(a_T_b[:3, :3].T @ a_T_b[:3, 3])
    return b_T_a


@dataclass(frozen=True)
class Keyframe:
    """A keyframe: its index, stamp and DR pose."""

    index: int
    stamp_ns: int
    world_T_body_dr: np.ndarray


@dataclass(frozen=True)
class KeyframeEdge:
    """The DR motion between two consecutive keyframes."""

    previous: Keyframe
    current: Keyframe
    previous_T_current: np.ndarray
    covariance: np.ndarray  # (6, 6) Pose3 tangent order


class Keyframer:
    """Chains odometry, makes keyframes, and interpolates DR poses between them."""

    def __init__(self, config: KeyframeConfig, world_T_body0: np.ndarray, stamp0_ns: int) -> None:
        self.config = config
        self._stamps: list[int] = [int(stamp0_ns)]
        self._poses: list[np.ndarray] = [np.asarray(world_T_body0, dtype=float)]
        self.keyframes: list[Keyframe] = [Keyframe(0, int(stamp0_ns), self._poses[0])]
        self._keyframe_stamps: list[int] = [int(stamp0_ns)]
        self._edge_covariances: list[np.ndarray] = []  # edge i joins keyframe i and i + 1
        self._open_covariance = np.zeros((6, 6))

    @property
    def last(self) -> Keyframe:
        """The newest keyframe."""
        return self.keyframes[-1]

    @property
    def latest_stamp_ns(self) -> int:
        """The stamp DR has reached."""
        return self._stamps[-1]

    def add(self, odometry: Odometry) -> KeyframeEdge | None:
        """Chain one increment; return the new keyframe's edge when one is made."""
        if odometry.end_ns <= self._stamps[-1]:
            return None  # stale or duplicated increment: DR already covers this stamp
        pose = self._poses[-1] @ odometry.start_T_end
        self._open_covariance = compose_covariance(
            self._open_covariance, odometry.start_T_end, odometry.covariance
        )
        self._stamps.append(int(odometry.end_ns))
        self._poses.append(pose)
        last = self.last
        delta = _rigid_inverse(last.world_T_body_dr) @ pose
        angle = np.linalg.norm(gtsam.Rot3.Logmap(gtsam.Rot3(delta[:3, :3])))
        if (
            np.linalg.norm(delta[:3, 3]) < self.config.distance_m
            and angle < self.config.angle_rad
            and (odometry.end_ns - last.stamp_ns) * 1e-9 < self.config.interval_s
        ):
            return None
        current = Keyframe(len(self.keyframes), int(odometry.end_ns), pose)
        edge = KeyframeEdge(last, current, delta, self._open_covariance)
        self.keyframes.append(current)
        self._keyframe_stamps.append(current.stamp_ns)
        self._edge_covariances.append(self._open_covariance)
        self._open_covariance = np.zeros((6, 6))
        return edge

    def dr_pose(self, stamp_ns: int) -> np.ndarray:
        """DR ``world_T_body`` at ``stamp_ns``, interpolated on SE(3) (clamped to the ends)."""
        i = bisect.bisect_right(self._stamps, stamp_ns)
        if i == 0:
            return self._poses[0]
        if i == len(self._stamps):
            return self._poses[-1]
        t0, t1 = self._stamps[i - 1], self._stamps[i]
        fraction = (stamp_ns - t0) / (t1 - t0)
        pose0 = gtsam.Pose3(self._poses[i - 1])
        step = gtsam.Pose3.Logmap(pose0.between(gtsam.Pose3(self._poses[i])))
        return pose0.compose(gtsam.Pose3.Expmap(fraction * step)).matrix()

    def attach(self, stamp_ns: int) -> tuple[Keyframe, np.ndarray, np.ndarray]:
        """The keyframe nearest ``stamp_ns``, ``keyframe_T_body`` then, and its covariance."""
        i = bisect.bisect_right(self._keyframe_stamps, stamp_ns)
        # Candidates: the keyframe before the stamp and the one after it (if made yet).
        before = self.keyframes[max(i - 1, 0)]
        after = self.keyframes[i] if 0 < i < len(self.keyframes) else None
        if after is not None and abs(after.stamp_ns - stamp_ns) < abs(stamp_ns - before.stamp_ns):
            keyframe, interval = after, self._edge_covariances[after.index - 1]
            span = after.stamp_ns - before.stamp_ns
        elif after is not None:
            keyframe, interval = before, self._edge_covariances[before.index]
            span = after.stamp_ns - before.stamp_ns
        else:
            keyframe, interval = before, self._open_covariance
            span = max(self.latest_stamp_ns - before.stamp_ns, 1)
        fraction = min(abs(stamp_ns - keyframe.stamp_ns) / max(span, 1), 1.0)
        keyframe_T_body = _rigid_inverse(keyframe.world_T_body_dr) @ self.dr_pose(stamp_ns)
        return keyframe, keyframe_T_body, fraction * interval
