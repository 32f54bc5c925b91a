"""Underwater image formation shared by the stereo rig and the camera.

A vehicle lamp lights the scene; light reaching the camera is attenuated per channel along
the lamp-to-surface and surface-to-camera paths (``exp(-c d)``, red first), and the water
between adds veiling light (backscatter, ``B (1 - exp(-c d))``): the haze that turns distant
objects blue-green (Jaffe-McGlamery model, single scattering, no forward blur term). In
daylit water (the camera at the net) daylight from above also lights every surface, and the
haze along a ray tends to the open water's own radiance in that direction: far surfaces fade
into the water behind them instead of into a dark veil.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sim.sensors.config import WaterOpticsConfig

LAMP_REFERENCE_M = 1.5  # the lamp gives unit irradiance at this distance on its axis
LAMP_CONE_EXPONENT = 2.0  # cos^k fall-off away from the lamp axis (uneven lighting)


@dataclass
class Daylight:
    """Ambient daylight at ``N`` surface points: the irradiance (N,) it gives each (relative
    to the lamp's at ``LAMP_REFERENCE_M`` on its axis) and the open-water radiance (N, 3) seen
    along the ray to each, which the haze in front of it tends to with range."""

    irradiance: np.ndarray
    water_rgb: np.ndarray


def lit_radiance(
    albedo: np.ndarray,
    p_sensor: np.ndarray,
    normals_sensor: np.ndarray,
    lamp_sensor: np.ndarray,
    water: WaterOpticsConfig,
    daylight: Daylight | None = None,
) -> np.ndarray:
    """Linear RGB radiance (N, 3) at the camera of surface points ``p_sensor`` (N, 3, optical
    frame, camera at the origin looking along +z) with unit ``normals_sensor`` facing the
    camera, lit by a lamp at ``lamp_sensor`` (3,) pointing along +z, and by ``daylight``
    when given (otherwise the lamp is the only light and the haze is the backscatter of
    ``water``)."""
    # Computed as (3, N) columns: numpy runs (N, 3) arrays broadcast against (N, 1) or (3,)
    # three elements at a time, several times slower.
    p = np.asarray(p_sensor).T
    to_lamp = np.asarray(lamp_sensor, float)[:, None] - p
    lamp_dist = np.sqrt(np.einsum("ij,ij->j", to_lamp, to_lamp))
    cam_dist = np.sqrt(np.einsum("ij,ij->j", p, p))
    cos_in = np.clip(
        np.einsum("ij,ij->j", np.asarray(normals_sensor).T, to_lamp) / lamp_dist, 0.0, 1.0
    )
    cone = np.clip(-to_lamp[2] / lamp_dist, 0.0, 1.0) ** LAMP_CONE_EXPONENT
    irradiance = cone * cos_in * (LAMP_REFERENCE_M / lamp_dist) ** 2
    radiance = np.exp(-_attenuation(water) * (lamp_dist + cam_dist))  # transmitted
    radiance *= irradiance
    if daylight is not None:  # daylight reaches the surface from above, then the camera
        radiance += np.exp(-_attenuation(water) * cam_dist) * daylight.irradiance
    radiance *= np.asarray(albedo).T
    if daylight is None:
        radiance += _veil(cam_dist, water)
    else:
        radiance -= np.expm1(-_attenuation(water) * cam_dist) * np.asarray(daylight.water_rgb).T
    return np.ascontiguousarray(radiance.T)


def _attenuation(water: WaterOpticsConfig) -> np.ndarray:
    """Beam attenuation (3, 1) of red, green, blue, 1/m."""
    return np.asarray(water.attenuation_rgb_per_m)[:, None]


def _veil(distance_m: np.ndarray, water: WaterOpticsConfig) -> np.ndarray:
    """:func:`veil` as (3, N)."""
    veiled = -np.expm1(-_attenuation(water) * distance_m)  # 1 - exp(-c d)
    veiled *= np.asarray(water.backscatter_rgb)[:, None]
    return veiled


def veil(distance_m: np.ndarray, water: WaterOpticsConfig) -> np.ndarray:
    """Backscattered light (N, 3) over a water path of ``distance_m`` (inf: open water)."""
    return np.ascontiguousarray(_veil(np.asarray(distance_m, float), water).T)


def white_balanced(linear: np.ndarray, water: WaterOpticsConfig, exposure: float) -> np.ndarray:
    """Radiance (N, 3) after a camera's fixed white balance, set to neutralise the water along
    the lamp-to-seabed-and-back path at the lamp's reference distance, and its ``exposure``
    gain (seed 000's clouds are grey, not green)."""
    c = np.asarray(water.attenuation_rgb_per_m)
    gains = np.exp(c * 2.0 * LAMP_REFERENCE_M)
    return linear * (exposure * gains / gains[1])


def to_srgb8(linear: np.ndarray) -> np.ndarray:
    """Linear RGB in [0, 1] to 8-bit sRGB."""
    x = np.clip(linear, 0.0, 1.0)
    srgb = np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1 / 2.4) - 0.055)
    return np.round(srgb * 255.0).astype(np.uint8)
