"""Observation types: what a frontend (or the simulator's oracle) hands to the backend.

This is the one home of these types; every other module imports them from here.

Conventions (see DESIGN.md):
- every geometric quantity is expressed in the frame named by ``frame_id``
  (a sensor frame such as ``stereo``, ``sonar``, ``lidar``, ``camera`` or ``base_link``);
- ``stamp_ns`` is integer nanoseconds;
- covariances are full matrices in SI units (m^2, rad^2), never a bare sigma when the
  frontend can estimate one.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import StrEnum
from typing import Any

import numpy as np


class PointKind(StrEnum):
    """Classes of point landmarks."""

    VALVE = "valve"
    ELBOW = "elbow"
    TEE = "tee"
    PIPE_END = "pipe_end"
    HOLE = "hole"
    DEFECT = "defect"


class PipeEnd(StrEnum):
    """What terminates an observed pipe axis at one of its two ends."""

    CUT = "cut"  # cut by the field of view: the pipe goes on, position along the axis unknown
    END = "end"
    ELBOW = "elbow"
    TEE = "tee"
    VALVE = "valve"


def _as_matrix(name: str, value: Any, shape: tuple[int, ...]) -> np.ndarray:
    array = np.asarray(value, dtype=float)
    if array.shape != shape:
        raise ValueError(f"{name}: expected shape {shape}, got {array.shape}")
    if not np.all(np.isfinite(array)):
        raise ValueError(f"{name}: contains non-finite values")
    return array


def _check_covariance(name: str, cov: np.ndarray) -> None:
    _check_covariances(name, cov[None])


def _check_covariances(name: str, covs: np.ndarray) -> None:
    # Vectorised over a stack (K, n, n): a pipe observation has one covariance per sample.
    # Same test as np.allclose(cov, cov.T, atol=1e-12 + 1e-9 * max|cov|) for each matrix.
    transposed = np.swapaxes(covs, 1, 2)
    atol = 1e-12 + 1e-9 * np.abs(covs).max(axis=(1, 2))
    limit = atol[:, None, None] + 1e-5 * np.abs(transposed)
    where = "" if covs.shape[0] == 1 else "[{}]"
    bad = np.flatnonzero((np.abs(covs - transposed) > limit).any(axis=(1, 2)))
    if bad.size:
        raise ValueError(f"{name}{where.format(bad[0])}: covariance is not symmetric")
    bad = np.flatnonzero(np.linalg.eigvalsh(covs).min(axis=1) <= 0.0)
    if bad.size:
        raise ValueError(f"{name}{where.format(bad[0])}: covariance is not positive definite")


@dataclass(frozen=True)
class PointObservation:
    """A point-like structure (valve, elbow, tee, pipe end, hole, defect) seen in one frame.

    ``attributes`` carries class-specific data, e.g. for a valve
    ``{"valve_type": "2way" | "3way", "axis": [x, y, z]}`` (unit vector in ``frame_id``),
    for a hole ``{"diameter_m": 0.12}``.
    """

    stamp_ns: int
    frame_id: str
    kind: PointKind
    p_sensor: np.ndarray  # (3,) metres, in frame_id
    covariance: np.ndarray  # (3, 3) m^2
    attributes: dict[str, Any] = field(default_factory=dict)
    score: float = 1.0  # detector confidence in [0, 1]

    def __post_init__(self) -> None:
        object.__setattr__(self, "kind", PointKind(self.kind))
        object.__setattr__(self, "p_sensor", _as_matrix("p_sensor", self.p_sensor, (3,)))
        cov = _as_matrix("covariance", self.covariance, (3, 3))
        _check_covariance("PointObservation.covariance", cov)
        object.__setattr__(self, "covariance", cov)


@dataclass(frozen=True)
class PipeObservation:
    """A straight pipe run seen in one frame: samples of its axis with per-sample covariance.

    ``axis_sensor`` is (N, 3), ordered from end 0 to end 1; ``covariances`` is (N, 3, 3).
    ``ends`` says, for end 0 and end 1, whether the sample is a real end (elbow, tee,
    valve, end) or where the field of view cut the pipe.
    A sonar that cannot measure elevation expresses that as a large variance along the
    elevation direction of the per-sample covariance.
    """

    stamp_ns: int
    frame_id: str
    axis_sensor: np.ndarray  # (N, 3) metres
    covariances: np.ndarray  # (N, 3, 3) m^2
    diameter_m: float
    ends: tuple[PipeEnd, PipeEnd] = (PipeEnd.CUT, PipeEnd.CUT)
    score: float = 1.0

    def __post_init__(self) -> None:
        axis = np.asarray(self.axis_sensor, dtype=float)
        if axis.ndim != 2 or axis.shape[1] != 3 or axis.shape[0] < 2:
            raise ValueError(f"axis_sensor: expected shape (N>=2, 3), got {axis.shape}")
        covs = _as_matrix("covariances", self.covariances, (axis.shape[0], 3, 3))
        _check_covariances("PipeObservation.covariances", covs)
        if not (self.diameter_m > 0.0):
            raise ValueError(f"diameter_m: expected > 0, got {self.diameter_m}")
        object.__setattr__(self, "axis_sensor", axis)
        object.__setattr__(self, "covariances", covs)
        object.__setattr__(self, "ends", (PipeEnd(self.ends[0]), PipeEnd(self.ends[1])))

    @property
    def length_m(self) -> float:
        """Length of the observed axis polyline."""
        return float(np.linalg.norm(np.diff(self.axis_sensor, axis=0), axis=1).sum())


@dataclass(frozen=True)
class PlaneObservation:
    """A net panel plane in the sensor frame: unit ``normal`` . p = ``distance_m``.

    ``covariance`` is 3x3 over the OrientedPlane3 tangent space (two normal angles, distance),
    the convention of ``gtsam.OrientedPlane3Factor``.
    """

    stamp_ns: int
    frame_id: str
    normal: np.ndarray  # (3,) unit
    distance_m: float
    covariance: np.ndarray  # (3, 3)
    panel_hint: str | None = None  # a frontend-side identity, if it has one

    def __post_init__(self) -> None:
        normal = _as_matrix("normal", self.normal, (3,))
        norm = np.linalg.norm(normal)
        if not np.isclose(norm, 1.0, atol=1e-6):
            raise ValueError(f"normal: expected a unit vector, got norm {norm}")
        cov = _as_matrix("covariance", self.covariance, (3, 3))
        _check_covariance("PlaneObservation.covariance", cov)
        object.__setattr__(self, "normal", normal)
        object.__setattr__(self, "covariance", cov)


@dataclass(frozen=True)
class Odometry:
    """Relative motion ``start_T_end`` of ``base_link`` between two stamps.

    ``covariance`` is 6x6 in GTSAM's Pose3 tangent order (rotation rx ry rz, then
    translation x y z), expressed in the ``start`` body frame.
    """

    start_ns: int
    end_ns: int
    start_T_end: np.ndarray  # (4, 4)
    covariance: np.ndarray  # (6, 6)
    source: str = "dr"  # "dr" (DVL/IMU/depth), "lidar" (kiss-icp), ...

    def __post_init__(self) -> None:
        if self.end_ns <= self.start_ns:
            raise ValueError(
                f"Odometry: end_ns {self.end_ns} must be after start_ns {self.start_ns}"
            )
        object.__setattr__(self, "start_T_end", _as_matrix("start_T_end", self.start_T_end, (4, 4)))
        cov = _as_matrix("covariance", self.covariance, (6, 6))
        _check_covariance("Odometry.covariance", cov)
        object.__setattr__(self, "covariance", cov)


@dataclass(frozen=True)
class DepthMeasurement:
    """Absolute depth: ``z_world_m`` of ``base_link`` in ENU ``map`` (< 0 below the surface)."""

    stamp_ns: int
    z_world_m: float
    sigma_m: float


@dataclass(frozen=True)
class AttitudeMeasurement:
    """Absolute roll and pitch of ``base_link`` in ``map`` from the AHRS (gravity direction)."""

    stamp_ns: int
    roll_rad: float
    pitch_rad: float
    sigma_rad: float


@dataclass(frozen=True)
class PositionFix:
    """Absolute position of ``base_link`` in ``map`` (USBL, GNSS at the surface)."""

    stamp_ns: int
    p_world: np.ndarray  # (3,)
    covariance: np.ndarray  # (3, 3)

    def __post_init__(self) -> None:
        object.__setattr__(self, "p_world", _as_matrix("p_world", self.p_world, (3,)))
        cov = _as_matrix("covariance", self.covariance, (3, 3))
        _check_covariance("PositionFix.covariance", cov)
        object.__setattr__(self, "covariance", cov)


LandmarkObservation = PointObservation | PipeObservation | PlaneObservation
AbsoluteMeasurement = DepthMeasurement | AttitudeMeasurement | PositionFix
