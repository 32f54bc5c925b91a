"""Forward-looking sonar geometry: polar returns to 3-D points on a flat seabed, with an honest
covariance.

Model
-----
A return is measured as a slant range ``r`` and a bearing ``theta`` (azimuth, positive to port)
in the FLU ``sonar`` frame; its elevation ``phi`` is lost (anywhere inside the vertical
aperture). The unit direction is ``d = (cos phi cos theta, cos phi sin theta, sin phi)`` and the
point ``p_sonar = r d``.

Flat-seabed assumption (seed 001, Fig. 3): the return lies on a horizontal plane ``H`` metres
below the sonar (``H`` = sonar altitude minus the height of the echoing surface above the
seabed, e.g. half a pipe diameter for a pipe axis). With ``a`` the third row of ``level_R_sonar``
(the gravity-levelled frame at the sonar), the plane condition is ``r (a . d) = -H``, i.e.
``C cos(phi - delta) = -H / r`` with ``A = a0 cos theta + a1 sin theta``, ``C = hypot(A, a2)``,
``delta = atan2(a2, A)``: ``phi = delta +- arccos(-H / (r C))``, the root of smaller ``|phi|``.

Covariance: ``Sigma = J diag(sigma_r^2, sigma_theta^2, sigma_phi^2) J^T`` with
``J = [d, r dd/dtheta, r dd/dphi]``. ``sigma_phi`` is what the altitude (and seabed relief)
uncertainty does to the flat-seabed elevation, ``|dphi/dH| sigma_H``, never more than the std of
a uniform elevation over the aperture (``aperture / sqrt(12)``): the return came from inside the
aperture whatever the seabed does. ``r dd/dphi`` is tangent to the elevation arc, so the largest
axis of the covariance lies along that arc: the backend sees exactly the ambiguity a sonar has.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation


def level_R_base_from(roll_rad: float, pitch_rad: float) -> np.ndarray:
    """Rotation from ``base_link`` to its gravity-levelled frame (same yaw) for AHRS roll/pitch."""
    return Rotation.from_euler("xyz", [roll_rad, pitch_rad, 0.0]).as_matrix()


def sonar_height_m(
    base_T_sonar: np.ndarray, base_altitude_m: float, roll_rad: float, pitch_rad: float
) -> float:
    """Height of the sonar's origin over a flat seabed ``base_altitude_m`` under ``base_link``."""
    level_R_base = level_R_base_from(roll_rad, pitch_rad)
    return base_altitude_m + float((level_R_base @ base_T_sonar[:3, 3])[2])


@dataclass(frozen=True)
class FlatSeabed:
    """The sonar's pose over a flat seabed: ``level_R_sonar`` and the sonar altitude (m)."""

    level_R_sonar: np.ndarray  # (3, 3)
    altitude_m: float  # sonar origin above the seabed
    altitude_sigma_m: float
    elevation_aperture_rad: float

    @classmethod
    def from_rig(
        cls,
        base_T_sonar: np.ndarray,
        base_altitude_m: float,
        altitude_sigma_m: float,
        elevation_aperture_rad: float,
        roll_rad: float = 0.0,
        pitch_rad: float = 0.0,
    ) -> FlatSeabed:
        """From the extrinsics, the DVL altitude of ``base_link`` and the vehicle's roll/pitch."""
        level_R_base = level_R_base_from(roll_rad, pitch_rad)
        sonar_height = sonar_height_m(base_T_sonar, base_altitude_m, roll_rad, pitch_rad)
        if sonar_height <= 0.0:
            raise ValueError(
                f"sonar altitude {sonar_height:.3f} m: the sonar would be below the seabed "
                f"(base altitude {base_altitude_m} m)"
            )
        return cls(
            level_R_base @ base_T_sonar[:3, :3],
            sonar_height,
            altitude_sigma_m,
            elevation_aperture_rad,
        )

    def elevation(
        self, ranges_m: np.ndarray, azimuths_rad: np.ndarray, height_above_seabed_m: float = 0.0
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Elevation of returns on the plane ``height_above_seabed_m`` over the seabed.

        Returns ``(phi, dphi_dH, valid)``; ``valid`` is False where the plane cannot be reached
        at that range or the root lies outside twice the half-aperture (a return there cannot
        come from this plane, even allowing for relief and attitude error).
        """
        r = np.asarray(ranges_m, float)
        theta = np.asarray(azimuths_rad, float)
        a = self.level_R_sonar[2]
        depth = self.altitude_m - height_above_seabed_m
        big_a = a[0] * np.cos(theta) + a[1] * np.sin(theta)
        c = np.hypot(big_a, a[2])
        delta = np.arctan2(a[2], big_a)
        cosine = -depth / np.maximum(r * c, 1e-12)
        reachable = np.abs(cosine) <= 1.0
        spread = np.arccos(np.clip(cosine, -1.0, 1.0))
        roots = np.stack([delta + spread, delta - spread])
        roots = (roots + np.pi) % (2.0 * np.pi) - np.pi
        pick = np.argmin(np.abs(roots), axis=0)
        phi = np.take_along_axis(roots, pick[None], axis=0)[0]
        # d(r C cos(phi - delta)) = -dH  =>  dphi/dH = 1 / (r C sin(phi - delta))
        sine = np.sin(phi - delta)
        dphi_dH = 1.0 / np.where(np.abs(sine) > 1e-9, r * c * sine, 1e-9)
        valid = reachable & (np.abs(phi) <= self.elevation_aperture_rad) & (r > depth)
        return phi, dphi_dH, valid

    def project(
        self, ranges_m: np.ndarray, azimuths_rad: np.ndarray, height_above_seabed_m: float = 0.0
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Returns on the plane ``height_above_seabed_m``: ``(p_sonar (N, 3), p_level (N, 3),
        valid (N,))``; ``p_level`` is in the gravity-levelled frame at the sonar."""
        r = np.asarray(ranges_m, float).reshape(-1)
        theta = np.asarray(azimuths_rad, float).reshape(-1)
        phi, _, valid = self.elevation(r, theta, height_above_seabed_m)
        p_sonar = r[:, None] * unit_direction(theta, phi)
        return p_sonar, p_sonar @ self.level_R_sonar.T, valid

    def project_axis(
        self, ranges_m: np.ndarray, azimuths_rad: np.ndarray, diameter_m: float
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Pipe echoes to points of the pipe's axis, as :meth:`project`. A pipe echoes from its
        near surface, where the ray meets it square (the surface's normal points back at the
        sonar): the axis lies half a diameter farther along the same ray, on the plane half a
        diameter over the seabed."""
        r = np.asarray(ranges_m, float) + 0.5 * diameter_m
        return self.project(r, azimuths_rad, 0.5 * diameter_m)

    def to_sonar(self, p_level: np.ndarray) -> np.ndarray:
        """Points of the levelled frame (N, 3) in the sonar frame."""
        return np.asarray(p_level, float) @ self.level_R_sonar

    def covariance(
        self,
        p_sonar: np.ndarray,
        range_sigma_m: float,
        azimuth_sigma_rad: float,
        height_above_seabed_m: float = 0.0,
    ) -> np.ndarray:
        """(N, 3, 3) covariance of flat-seabed points ``p_sonar`` (N, 3) (see the module doc)."""
        p = np.asarray(p_sonar, float).reshape(-1, 3)
        r = np.linalg.norm(p, axis=1)
        theta = np.arctan2(p[:, 1], p[:, 0])
        phi = np.arcsin(np.clip(p[:, 2] / np.maximum(r, 1e-12), -1.0, 1.0))
        _, dphi_dH, _ = self.elevation(r, theta, height_above_seabed_m)
        uniform_sigma = self.elevation_aperture_rad / np.sqrt(12.0)
        sigma_phi = np.minimum(np.abs(dphi_dH) * self.altitude_sigma_m, uniform_sigma)
        d_theta = np.column_stack(
            [-np.cos(phi) * np.sin(theta), np.cos(phi) * np.cos(theta), np.zeros_like(r)]
        )
        d_phi = np.column_stack(
            [-np.sin(phi) * np.cos(theta), -np.sin(phi) * np.sin(theta), np.cos(phi)]
        )
        jac = np.stack([unit_direction(theta, phi), r[:, None] * d_theta, r[:, None] * d_phi], 2)
        sigmas = np.column_stack(
            [np.full_like(r, range_sigma_m), np.full_like(r, azimuth_sigma_rad), sigma_phi]
        )
        return np.einsum("nij,nj,nkj->nik", jac, sigmas**2, jac)


def regression_sigma(residual_m: float, t_fit: np.ndarray, t_eval: np.ndarray) -> np.ndarray:
    """Standard error across the pipe of a least-squares trace at positions ``t_eval`` along it,
    from the RMS residual of the ``t_fit`` points (the regression prediction error
    ``s sqrt(1/n + (t - mean)^2 / sum (t_i - mean)^2)``)."""
    t_fit = np.asarray(t_fit, float)
    spread = max(float(np.sum((t_fit - t_fit.mean()) ** 2)), 1e-12)
    offset = np.asarray(t_eval, float) - t_fit.mean()
    return residual_m * np.sqrt(1.0 / t_fit.size + offset**2 / spread)


def unit_direction(azimuths_rad: np.ndarray, elevations_rad: np.ndarray) -> np.ndarray:
    """(N, 3) unit vectors of the FLU sonar frame for azimuth (to port) and elevation (up)."""
    theta, phi = np.broadcast_arrays(np.asarray(azimuths_rad, float), elevations_rad)
    return np.stack(
        [np.cos(phi) * np.cos(theta), np.cos(phi) * np.sin(theta), np.sin(phi)], axis=-1
    )
