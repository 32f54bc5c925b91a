"""Factors of the graph: native GTSAM factors where they exist, vectorised custom ones elsewhere.

Conventions: Pose3 tangent vectors are ``[omega, v]`` (rotation first) with right
perturbation ``T * Exp(xi)``, i.e. to first order ``R' = R (I + [omega]x)`` and
``t' = t + R v``. A pipe run is a ``Pose3`` whose z axis is the pipe axis and whose origin
lies on it; only its x/y (the two directions across the axis) are observable, so rotation
about and translation along its own z are gauges fixed by a weak prior (:func:`run_gauge_prior`).

Every custom factor's residual is whitened inside the factor (its noise model is unit), so
its analytic Jacobians can be compared with numerical ones exactly.
"""

from __future__ import annotations

import gtsam
import numpy as np

from slam.backend_config import FactorsConfig

_UP = np.array([0.0, 0.0, 1.0])
# Inverse weight of the unconstrained components of a partial prior: large enough to carry
# no information, small enough to keep the linear system well scaled.
_FREE_SIGMA = 1e4


def skew(v: np.ndarray) -> np.ndarray:
    """``[v]x`` for one vector (3,) or a stack (N, 3) -> (N, 3, 3)."""
    v = np.asarray(v, dtype=float)
    out = np.zeros((*v.shape[:-1], 3, 3))
    out[..., 0, 1], out[..., 0, 2] = -v[..., 2], v[..., 1]
    out[..., 1, 0], out[..., 1, 2] = v[..., 2], -v[..., 0]
    out[..., 2, 0], out[..., 2, 1] = -v[..., 1], v[..., 0]
    return out


def whitening(covariances: np.ndarray) -> np.ndarray:
    """Stacked whitening matrices ``W`` with ``W C W^T = I`` for (N, k, k) covariances.

    ``W`` is the inverse of the lower Cholesky factor; for 2 x 2 (a pipe sample's cross-axis
    covariance, once per sample of every pipe observation) in closed form.
    """
    covariances = np.asarray(covariances, dtype=float)
    if covariances.shape[-1] != 2:
        return np.linalg.inv(np.linalg.cholesky(covariances))
    l00 = np.sqrt(covariances[..., 0, 0])
    l10 = covariances[..., 1, 0] / l00
    l11 = np.sqrt(covariances[..., 1, 1] - l10 * l10)
    weights = np.zeros(covariances.shape)
    weights[..., 0, 0], weights[..., 1, 1] = 1.0 / l00, 1.0 / l11
    weights[..., 1, 0] = -l10 / (l00 * l11)
    return weights


def gaussian(covariance: np.ndarray) -> gtsam.noiseModel.Gaussian:
    """A full-covariance Gaussian noise model."""
    return gtsam.noiseModel.Gaussian.Covariance(np.asarray(covariance, dtype=float))


def _kernel(config: FactorsConfig) -> gtsam.noiseModel.mEstimator.Base | None:
    """The configured robust kernel (None for ``none``)."""
    if config.robust_kernel == "none":
        return None
    return {
        "huber": gtsam.noiseModel.mEstimator.Huber,
        "cauchy": gtsam.noiseModel.mEstimator.Cauchy,
    }[config.robust_kernel].Create(config.robust_k)


def robust(noise: gtsam.noiseModel.Base, config: FactorsConfig) -> gtsam.noiseModel.Base:
    """Wrap ``noise`` in the configured robust kernel (or return it unchanged for ``none``)."""
    kernel = _kernel(config)
    return noise if kernel is None else gtsam.noiseModel.Robust.Create(kernel, noise)


def whitened_chi2(factor: gtsam.NonlinearFactor, values: gtsam.Values) -> float:
    """Squared Mahalanobis norm of a factor's residual under its Gaussian (not robust) model."""
    noise = factor.noiseModel()
    if isinstance(noise, gtsam.noiseModel.Robust):
        noise = noise.noise()
    residual = noise.whiten(factor.unwhitenedError(values))
    return float(residual @ residual)


# ----------------------------------------------------------------- vehicle factors


def odometry_factor(
    key0: int, key1: int, start_T_end: np.ndarray, covariance: np.ndarray
) -> gtsam.BetweenFactorPose3:
    """Dead-reckoning increment between two keyframes (covariance in Pose3 tangent order)."""
    return gtsam.BetweenFactorPose3(key0, key1, gtsam.Pose3(start_T_end), gaussian(covariance))


def pose_prior(key: int, world_T_body: np.ndarray, sigmas: np.ndarray) -> gtsam.PriorFactorPose3:
    """A prior on a pose (sigmas rx ry rz x y z)."""
    noise = gtsam.noiseModel.Diagonal.Sigmas(np.asarray(sigmas, dtype=float))
    return gtsam.PriorFactorPose3(key, gtsam.Pose3(world_T_body), noise)


def depth_factor(key: int, z_world_m: float, sigma_m: float) -> gtsam.PoseTranslationPrior3D:
    """Absolute depth: a translation prior that constrains world z only (x, y carry no weight)."""
    noise = gtsam.noiseModel.Diagonal.Sigmas(np.array([_FREE_SIGMA, _FREE_SIGMA, sigma_m]))
    return gtsam.PoseTranslationPrior3D(key, np.array([0.0, 0.0, z_world_m]), noise)


def attitude_factor(
    key: int, roll_rad: float, pitch_rad: float, sigma_rad: float
) -> gtsam.AttitudeFactorPose3:
    """Roll and pitch from the AHRS: world up seen in the body frame (yaw stays free)."""
    cr, sr, cp, sp = np.cos(roll_rad), np.sin(roll_rad), np.cos(pitch_rad), np.sin(pitch_rad)
    # R = Rz(yaw) Ry(pitch) Rx(roll); R^T e_z does not depend on yaw.
    up_body = np.array([-sp, sr * cp, cr * cp])
    noise = gtsam.noiseModel.Isotropic.Sigma(2, sigma_rad)
    return gtsam.AttitudeFactorPose3(key, gtsam.Unit3(_UP), noise, gtsam.Unit3(up_body))


def position_factor(key: int, p_world: np.ndarray, covariance: np.ndarray) -> gtsam.GPSFactor:
    """Absolute position fix (USBL, GNSS) of ``base_link``."""
    return gtsam.GPSFactor(key, np.asarray(p_world, dtype=float), gaussian(covariance))


# ----------------------------------------------------------------- point landmarks


def bearing_range_covariance(p_body: np.ndarray, covariance: np.ndarray) -> np.ndarray:
    """Cartesian covariance of ``p_body`` mapped to (bearing tangent, range), first order."""
    r = float(np.linalg.norm(p_body))
    u = p_body / r
    basis = gtsam.Unit3(u).basis()
    jacobian = np.vstack([basis.T @ (np.eye(3) - np.outer(u, u)) / r, u[None, :]])
    return jacobian @ covariance @ jacobian.T


def point_factor(
    pose_key: int,
    point_key: int,
    p_body: np.ndarray,
    covariance: np.ndarray,
    config: FactorsConfig,
) -> gtsam.BearingRangeFactor3D:
    """A point landmark seen from a keyframe: native bearing-range factor, robust kernel."""
    p_body = np.asarray(p_body, dtype=float)
    noise = robust(gaussian(bearing_range_covariance(p_body, covariance)), config)
    r = float(np.linalg.norm(p_body))
    return gtsam.BearingRangeFactor3D(pose_key, point_key, gtsam.Unit3(p_body / r), r, noise)


# ----------------------------------------------------------------- pipe runs


def line_frame_covariances(
    world_R_body: np.ndarray, world_R_line: np.ndarray, covariances_body: np.ndarray
) -> np.ndarray:
    """(N, 2, 2) covariances of body-frame samples across a run's axis (line x/y)."""
    line_R_body = world_R_line.T @ world_R_body
    full = line_R_body @ covariances_body @ line_R_body.T
    return full[:, :2, :2]


# d q / d (line perturbation), rows x and y of ``[[q]x, -I]``, as ``q @ _LINE_B + _LINE_C``
# flattened to (2 * 6,): one matrix product instead of filling entries one by one.
_LINE_B = np.zeros((3, 12))
_LINE_B[2, 1], _LINE_B[1, 2], _LINE_B[2, 6], _LINE_B[0, 8] = -1.0, 1.0, 1.0, -1.0
_LINE_C = np.zeros(12)
_LINE_C[3] = _LINE_C[10] = -1.0


def pipe_levers(samples_body: np.ndarray) -> np.ndarray:
    """(N, 3, 6) ``[-[p_i]x, I]``: d(R p_i + t)/d(body perturbation) up to the body rotation."""
    samples_body = np.asarray(samples_body, dtype=float)
    levers = np.zeros((samples_body.shape[0], 3, 6))
    levers[:, :, :3] = -skew(samples_body)
    levers[:, :, 3:] = np.eye(3)
    return levers


def pipe_error(
    samples_body: np.ndarray,
    weights: np.ndarray,
    world_T_body: gtsam.Pose3,
    world_T_line: gtsam.Pose3,
    want_jacobians: bool = False,
    levers: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None]:
    """Whitened point-to-line residuals (2N,) of body samples against a run, with Jacobians.

    ``weights`` are (N, 2, 2) whitening matrices of the cross-axis residuals. The residual of
    sample i is ``W_i P q_i`` with ``q_i = line_R^T (body_R p_i + body_t - line_t)`` and ``P``
    keeping x, y. Jacobians (2N, 6) are with respect to the body pose and the line pose.
    ``levers`` (:func:`pipe_levers` of the samples) may be passed precomputed. Written with
    as few numpy calls as possible: iSAM2 and the batch refinement call it from C++ for every
    relinearisation, and with a handful of samples the call overhead is what costs.
    """
    line_T_body = world_T_line.between(world_T_body).matrix()
    line_R_body = line_T_body[:3, :3]
    q = samples_body @ line_R_body.T + line_T_body[:3, 3]
    residual = (weights @ q[:, :2, None]).reshape(-1)
    if not want_jacobians:
        return residual, None, None
    n = samples_body.shape[0]
    if levers is None:
        levers = pipe_levers(samples_body)
    # [d q_xy / d body | d q_xy / d line] (N, 2, 12), whitened in one product.
    dq = np.concatenate([line_R_body[:2] @ levers, (q @ _LINE_B + _LINE_C).reshape(n, 2, 6)], 2)
    jacobian = (weights @ dq).reshape(2 * n, 12)
    return residual, jacobian[:, :6], jacobian[:, 6:]


def pipe_factor(
    pose_key: int,
    run_key: int,
    observations: list[tuple[np.ndarray, np.ndarray]],
    config: FactorsConfig,
) -> gtsam.CustomFactor:
    """One factor for the pipe observations of one run from one keyframe: 2 point-to-line
    residuals per axis sample, each observation (samples_body (N, 3), whitening weights
    (N, 2, 2)) under its own robust weight.

    It is exactly the sum of one robust factor per observation, in fewer factors: iSAM2 scans
    every factor of each variable it re-eliminates, and a run is re-eliminated most updates,
    so its factor count sets the cost of an update. GTSAM's robust noise model weighs a factor
    as a whole, so the kernel is applied here per observation i, as GTSAM would on a factor of
    its own: linearised, its block is scaled by ``sqrt(w(|e_i|))`` (``Robust.WhitenSystem``);
    evaluated without Jacobians, by ``sqrt(2 rho(|e_i|)) / |e_i|``, so that the factor's error
    (half its squared norm) is ``sum_i rho(|e_i|)``. (With a kernel the Jacobians are thus
    GTSAM's reweighted ones, not derivatives of that scaled residual: check them numerically
    with ``robust_kernel="none"``.) The kernel being inside the factor, :func:`whitened_chi2`
    would see its scaled residual: check the observations with :func:`pipe_chi2`.
    """
    samples_body = np.concatenate([np.asarray(s, dtype=float) for s, _ in observations])
    weights = np.concatenate([np.asarray(w, dtype=float) for _, w in observations])
    levers = pipe_levers(samples_body)
    kernel = _kernel(config)
    starts = _starts(observations)
    sizes = np.array([2 * len(s) for s, _ in observations])

    def error(factor: gtsam.CustomFactor, values: gtsam.Values, H: list | None) -> np.ndarray:
        residual, J_x, J_l = pipe_error(
            samples_body,
            weights,
            values.atPose3(pose_key),
            values.atPose3(run_key),
            want_jacobians=H is not None,
            levers=levers,
        )
        if kernel is not None:
            norms = np.sqrt(np.add.reduceat(residual * residual, starts))
            if H is None:
                scales = [_loss_scale(kernel, norm) for norm in norms.tolist()]
            else:
                scales = [np.sqrt(kernel.weight(norm)) for norm in norms.tolist()]
            scale = np.repeat(scales, sizes)
            residual = residual * scale
            if H is not None:
                J_x, J_l = J_x * scale[:, None], J_l * scale[:, None]
        if H is not None:
            H[0], H[1] = J_x, J_l
        return residual

    noise = gtsam.noiseModel.Unit.Create(2 * samples_body.shape[0])
    return gtsam.CustomFactor(noise, [pose_key, run_key], error)


def _starts(observations: list[tuple[np.ndarray, np.ndarray]]) -> np.ndarray:
    """Where each observation's residuals start in its pipe factor's (2 a sample)."""
    return np.cumsum([0] + [2 * len(s) for s, _ in observations[:-1]])


def _loss_scale(kernel: gtsam.noiseModel.mEstimator.Base, norm: float) -> float:
    """Scale of a whitened residual of norm ``norm`` that makes half its square the kernel's
    loss (1 at zero, where every kernel is quadratic)."""
    return float(np.sqrt(2.0 * kernel.loss(norm)) / norm) if norm > 0.0 else 1.0


def pipe_chi2(
    observations: list[tuple[np.ndarray, np.ndarray]],
    world_T_body: gtsam.Pose3,
    world_T_line: gtsam.Pose3,
) -> list[tuple[float, int]]:
    """(whitened chi-square, degrees of freedom) of each observation of a :func:`pipe_factor`."""
    samples_body = np.concatenate([s for s, _ in observations])
    weights = np.concatenate([w for _, w in observations])
    residual, _, _ = pipe_error(samples_body, weights, world_T_body, world_T_line)
    chi2 = np.add.reduceat(residual * residual, _starts(observations))
    return [(c, 2 * len(s)) for c, (s, _) in zip(chi2.tolist(), observations, strict=True)]


def run_gauge_prior(
    run_key: int, world_T_line: gtsam.Pose3, config: FactorsConfig
) -> gtsam.PriorFactorPose3:
    """Weak prior on a run: it fixes the two unobservable directions (about and along its
    axis) and keeps the four observable ones well conditioned while few samples see them."""
    sigmas = np.array(
        [
            config.run_prior_sigma_rad,
            config.run_prior_sigma_rad,
            config.run_gauge_sigma_rad,
            config.run_prior_sigma_m,
            config.run_prior_sigma_m,
            config.run_gauge_sigma_m,
        ]
    )
    return gtsam.PriorFactorPose3(run_key, world_T_line, gtsam.noiseModel.Diagonal.Sigmas(sigmas))


def line_pose(point_world: np.ndarray, direction_world: np.ndarray) -> gtsam.Pose3:
    """The run pose whose origin is ``point_world`` and whose z axis is ``direction_world``."""
    z = np.asarray(direction_world, dtype=float) / np.linalg.norm(direction_world)
    helper = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = np.cross(helper, z)
    x /= np.linalg.norm(x)
    rotation = np.column_stack([x, np.cross(z, x), z])
    return gtsam.Pose3(gtsam.Rot3(rotation), np.asarray(point_world, dtype=float))


def node_on_line_error(
    p_world: np.ndarray, world_T_line: gtsam.Pose3, sigma_m: float, want_jacobians: bool = False
) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None]:
    """Whitened offset (2,) of a point from a run's axis, with Jacobians wrt point and line."""
    R_l, t_l = world_T_line.rotation().matrix(), np.asarray(world_T_line.translation())
    q = R_l.T @ (np.asarray(p_world) - t_l)
    residual = q[:2] / sigma_m
    if not want_jacobians:
        return residual, None, None
    J_p = R_l.T[:2] / sigma_m
    J_l = np.hstack([skew(q), -np.eye(3)])[:2] / sigma_m
    return residual, J_p, J_l


def node_on_line_factor(point_key: int, run_key: int, sigma_m: float) -> gtsam.CustomFactor:
    """A pipe node (elbow, tee, valve, end) lies on the axis of the run it terminates."""

    def error(factor: gtsam.CustomFactor, values: gtsam.Values, H: list | None) -> np.ndarray:
        residual, J_p, J_l = node_on_line_error(
            values.atPoint3(factor.keys()[0]),
            values.atPose3(factor.keys()[1]),
            sigma_m,
            H is not None,
        )
        if H is not None:
            H[0], H[1] = J_p, J_l
        return residual

    return gtsam.CustomFactor(gtsam.noiseModel.Unit.Create(2), [point_key, run_key], error)


# ----------------------------------------------------------------- net panels


def plane_factor(
    pose_key: int, plane_key: int, plane_body: gtsam.OrientedPlane3, covariance: np.ndarray
) -> gtsam.OrientedPlane3Factor:
    """A net panel seen from a keyframe (native; GTSAM takes a Gaussian model only)."""
    return gtsam.OrientedPlane3Factor(
        plane_body.planeCoefficients(), gaussian(covariance), pose_key, plane_key
    )


def plane(normal: np.ndarray, distance_m: float) -> gtsam.OrientedPlane3:
    """The plane ``normal . p = distance_m`` (our convention) as GTSAM's ``n . p + d = 0``."""
    return gtsam.OrientedPlane3(gtsam.Unit3(np.asarray(normal, dtype=float)), -float(distance_m))


def plane_parts(value: gtsam.OrientedPlane3) -> tuple[np.ndarray, float]:
    """``(normal, distance_m)`` with ``normal . p = distance_m`` of a GTSAM plane."""
    return value.normal().point3(), -float(value.distance())


def point_on_plane_error(
    p_world: np.ndarray,
    world_plane: gtsam.OrientedPlane3,
    sigma_m: float,
    want_jacobians: bool = False,
) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None]:
    """Whitened signed distance (1,) of a point from a plane, with Jacobians wrt point and plane
    (GTSAM's plane convention ``n . p + d = 0``)."""
    normal = world_plane.normal()
    n = normal.point3()
    residual = np.array([(n @ p_world + world_plane.distance()) / sigma_m])
    if not want_jacobians:
        return residual, None, None
    J_p = n[None, :] / sigma_m
    # OrientedPlane3 retracts its normal through the Unit3 basis and its distance additively.
    J_plane = np.hstack([np.asarray(p_world) @ normal.basis(), [1.0]])[None, :] / sigma_m
    return residual, J_p, J_plane


def point_on_plane_factor(point_key: int, plane_key: int, sigma_m: float) -> gtsam.CustomFactor:
    """A net hole lies on the plane of its panel."""

    def error(factor: gtsam.CustomFactor, values: gtsam.Values, H: list | None) -> np.ndarray:
        residual, J_p, J_plane = point_on_plane_error(
            values.atPoint3(factor.keys()[0]),
            values.atOrientedPlane3(factor.keys()[1]),
            sigma_m,
            H is not None,
        )
        if H is not None:
            H[0], H[1] = J_p, J_plane
        return residual

    return gtsam.CustomFactor(gtsam.noiseModel.Unit.Create(1), [point_key, plane_key], error)
