"""How surfaces look to the optical and acoustic sensors: colour, texture and acoustic
reflectivity per label class, plus a procedural texture fixed in the world frame (so a patch
looks the same from every pass, as real texture does)."""

from __future__ import annotations

import numpy as np

from sim.sensors.labels import LabelClass
from sim.sensors.vectors import rotate

# Linear RGB albedo, 0-1: yellow PE/PVC pipes and fittings as in seed 000's pool and sea
# trials, grey valve bodies, sand and rock seabed, dark net twine (seed 003), concrete sewer.
ALBEDO = np.zeros((len(LabelClass), 3))
ALBEDO[LabelClass.SEABED] = (0.62, 0.60, 0.54)
ALBEDO[LabelClass.ROCK] = (0.42, 0.40, 0.36)
ALBEDO[LabelClass.PIPE] = (0.95, 0.72, 0.08)
ALBEDO[LabelClass.VALVE] = (0.55, 0.56, 0.58)
ALBEDO[LabelClass.ELBOW] = (0.95, 0.55, 0.06)
ALBEDO[LabelClass.TEE] = (0.95, 0.55, 0.06)
ALBEDO[LabelClass.PIPE_END] = (0.90, 0.60, 0.08)
ALBEDO[LabelClass.NET] = (0.05, 0.055, 0.06)
ALBEDO[LabelClass.SEWER_WALL] = (0.55, 0.53, 0.50)
ALBEDO[LabelClass.SEWER_JOINT] = (0.30, 0.29, 0.27)
ALBEDO[LabelClass.DEFECT] = (0.25, 0.22, 0.18)

# Relative texture contrast (0 uniform, 1 strong): drives the stereo matching success.
TEXTURE = np.zeros(len(LabelClass))
TEXTURE[LabelClass.SEABED] = 0.35
TEXTURE[LabelClass.ROCK] = 0.45
TEXTURE[[LabelClass.PIPE, LabelClass.ELBOW, LabelClass.TEE, LabelClass.PIPE_END]] = 0.06
TEXTURE[LabelClass.VALVE] = 0.12
TEXTURE[LabelClass.NET] = 0.05
TEXTURE[[LabelClass.SEWER_WALL, LabelClass.SEWER_JOINT, LabelClass.DEFECT]] = 0.25

# Acoustic backscatter strength at normal incidence (0-1) and the exponent of its fall-off
# with the incidence angle: rough surfaces scatter diffusely (Lambert); smooth pipes and valve
# bodies are near-specular (high exponent) but strong: the bright pipe crest of FLS images.
# Sand is given cos^1: the footprint spread in the sonar model already carries one cosine.
REFLECTIVITY = np.zeros(len(LabelClass))
REFLECTIVITY[LabelClass.SEABED] = 0.35
REFLECTIVITY[LabelClass.ROCK] = 0.6
REFLECTIVITY[[LabelClass.PIPE, LabelClass.ELBOW, LabelClass.TEE, LabelClass.PIPE_END]] = 1.0
REFLECTIVITY[LabelClass.VALVE] = 1.0
REFLECTIVITY[LabelClass.NET] = 0.3
FALLOFF = np.full(len(LabelClass), 1.0)
FALLOFF[[LabelClass.PIPE, LabelClass.ELBOW, LabelClass.TEE, LabelClass.VALVE]] = 4.0

_rng = np.random.default_rng(20_240_611)  # fixed: the texture is part of the world, not noise
_N_WAVES = 10
_WAVES = _rng.normal(size=(_N_WAVES, 3))
_WAVES /= np.linalg.norm(_WAVES, axis=1, keepdims=True)
_PHASES = _rng.uniform(0.0, 2.0 * np.pi, _N_WAVES).astype(np.float32)
# Wavelengths spread over two octaves with random directions: no visible lattice.
_OCTAVES = (2.0 ** _rng.uniform(-1.0, 1.0, _N_WAVES)).astype(np.float32)
_NORM = np.float32(2.2 / np.sqrt(np.sum(1.0 / _OCTAVES**2)))


def pattern(points: np.ndarray, wavelength_m: float) -> np.ndarray:
    """A smooth zero-mean pattern (standard deviation about 0.55) at the world points (N, 3),
    with features of about ``wavelength_m`` and a finer octave.

    A sum of plane waves in float32: the phase loses precision far from the origin, which only
    changes the pattern, not its statistics.
    """
    k = np.float32(2.0 * np.pi / wavelength_m)
    directions = (_WAVES * (k * _OCTAVES)[:, None]).astype(np.float32)
    phase = rotate(np.asarray(points, np.float32), directions) + _PHASES
    weights = (1.0 / _OCTAVES)[None] * (_NORM / np.float32(np.sqrt(_N_WAVES)))
    return rotate(np.sin(phase), weights)[:, 0]


def surface_colour(points: np.ndarray, label: np.ndarray) -> np.ndarray:
    """Albedo (N, 3) of surface points with their class's texture (blotches of about 8 cm)."""
    blotches = pattern(points, 0.08)
    return np.clip(ALBEDO[label] * (1.0 + 2.0 * TEXTURE[label] * blotches)[:, None], 0.0, 1.0)
