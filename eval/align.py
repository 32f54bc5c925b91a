"""Alignment of an estimated trajectory to its reference before absolute errors.

The estimate lives in its own world frame (DR and SLAM start wherever they were
initialised), so ATE is taken after mapping it onto the reference with a transform fitted
to the matched positions (least squares on positions, orientations do not take part):

- ``none``: no transform; use when both are already in the same frame (e.g. DR and SLAM
  initialised from the ground-truth start pose) and the offset is part of the error.
- ``se3``: rotation + translation (Umeyama 1991 without scale; evo ``-a``).
- ``sim3``: rotation + translation + one scale (Umeyama with scale; evo ``-as``), for
  monocular estimates whose scale is unobservable. As in evo, the scale multiplies the
  estimate's positions only; orientations are rotated, never scaled.
- ``4dof``: yaw about z + translation (closed form). For vehicles whose roll, pitch
  (AHRS) and depth (pressure) are absolute: a full rotation would hide their errors.

``n_to_align`` fits the transform to the first N matched poses only (evo ``--n_to_align``)
and applies it to all of them, which shows how the error grows away from the start.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import get_args

import numpy as np

from eval.config import AlignmentMethod
from eval.trajectory import Trajectory

ALIGNMENT_METHODS: tuple[str, ...] = get_args(AlignmentMethod)


@dataclass(frozen=True)
class Alignment:
    """``p_ref = scale * R @ p_est + t`` with ``[R | t]`` the 4x4 ``rigid``, fitted by ``method``
    on the first ``n_used`` matched poses."""

    method: AlignmentMethod
    rigid: np.ndarray
    scale: float
    n_used: int

    @staticmethod
    def of(
        method: AlignmentMethod,
        rotation: np.ndarray,
        translation: np.ndarray,
        scale: float,
        n_used: int,
    ) -> Alignment:
        """Build from the rotation and translation parts."""
        rigid = np.eye(4)
        rigid[:3, :3] = rotation
        rigid[:3, 3] = translation
        return Alignment(method, rigid, float(scale), int(n_used))

    def apply(self, est: Trajectory) -> Trajectory:
        """``est`` expressed in the reference frame: positions scaled (Sim(3) only), then the
        rigid transform left-multiplied; orientations are only rotated, as in evo."""
        poses = est.poses.copy()
        poses[:, :3, 3] *= self.scale
        return Trajectory(est.stamps_ns, np.einsum("ij,njk->nik", self.rigid, poses))


def umeyama(
    p_est: np.ndarray, p_ref: np.ndarray, with_scale: bool
) -> tuple[np.ndarray, np.ndarray, float]:
    """Least-squares ``(R, t, s)`` with ``p_ref ~ s R p_est + t`` (Umeyama 1991, eqs. 34-43),
    for (N, 3) point sets; raises ValueError when the points are degenerate (collinear)."""
    n = p_est.shape[0]
    mean_est = p_est.mean(axis=0)
    mean_ref = p_ref.mean(axis=0)
    centred_est = p_est - mean_est
    sigma_est = np.linalg.norm(centred_est) ** 2 / n
    cov = (p_ref - mean_ref).T @ centred_est / n
    u, d, vt = np.linalg.svd(cov)
    if np.count_nonzero(d > np.finfo(d.dtype).eps) < 2:
        raise ValueError(
            f"alignment: the {n} matched positions are degenerate (collinear or one point); "
            "use --align none or more poses"
        )
    s = np.eye(3)
    if np.linalg.det(u) * np.linalg.det(vt) < 0.0:
        s[2, 2] = -1.0  # a reflection would fit better; force a proper rotation
    rotation = u @ s @ vt
    scale = float(np.trace(np.diag(d) @ s) / sigma_est) if with_scale else 1.0
    translation = mean_ref - scale * rotation @ mean_est
    return rotation, translation, scale


def yaw_translation(p_est: np.ndarray, p_ref: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Least-squares yaw ``R_z`` and ``t`` with ``p_ref ~ R_z p_est + t``. z does not depend on
    the yaw, so the yaw is the 2-D Procrustes angle of the centred xy components."""
    centred_est = p_est - p_est.mean(axis=0)
    centred_ref = p_ref - p_ref.mean(axis=0)
    cross = np.sum(centred_est[:, 0] * centred_ref[:, 1] - centred_est[:, 1] * centred_ref[:, 0])
    dot = np.sum(centred_est[:, 0] * centred_ref[:, 0] + centred_est[:, 1] * centred_ref[:, 1])
    yaw = np.arctan2(cross, dot)
    c, s = np.cos(yaw), np.sin(yaw)
    rotation = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    return rotation, p_ref.mean(axis=0) - rotation @ p_est.mean(axis=0)


def fit_alignment(
    ref: Trajectory, est: Trajectory, method: AlignmentMethod, n_to_align: int | None = None
) -> Alignment:
    """Fit ``method`` to matched (equal-length) ``ref`` and ``est``, on the first
    ``n_to_align`` poses when given (all otherwise)."""
    if method not in ALIGNMENT_METHODS:
        raise ValueError(
            f"alignment: unknown method {method!r}, expected one of {ALIGNMENT_METHODS}"
        )
    if len(ref) != len(est):
        raise ValueError(f"alignment: {len(ref)} reference poses but {len(est)} estimated poses")
    n_used = len(est) if n_to_align is None else min(int(n_to_align), len(est))
    if method == "none":
        return Alignment(method, np.eye(4), 1.0, 0)
    p_est, p_ref = est.positions[:n_used], ref.positions[:n_used]
    if method == "4dof":
        if n_used < 2:
            raise ValueError(f"alignment 4dof: needs at least 2 poses, got {n_used}")
        rotation, translation = yaw_translation(p_est, p_ref)
        return Alignment.of(method, rotation, translation, 1.0, n_used)
    rotation, translation, scale = umeyama(p_est, p_ref, with_scale=method == "sim3")
    return Alignment.of(method, rotation, translation, scale, n_used)
