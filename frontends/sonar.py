"""Forward-looking sonar frontend: a sonar fan in, :class:`PipeObservation`s in the ``sonar``
frame out.

Inputs are ``marine_acoustic_msgs/ProjectedSonarImage`` (decoded by
:func:`slam.mission.sonar_image_to_fan`, which converts the message's z-forward/x-up convention
into the FLU sonar frame) or a polar ``sensor_msgs/Image`` whose rows are range bins and whose
columns are beams from port to starboard, with the aperture and ranges from
:class:`~frontends.config.SonarConfig`.

Two detectors find pipe traces on the flat seabed (see :mod:`frontends.sonar_geometry`):
``classical`` (seed 004, :mod:`frontends.sonar_classical`) and ``learned`` (seed 001,
:mod:`frontends.sonar_learned`). A trace becomes a pipe observation: axis samples on the plane
of the pipe axis (half a diameter over the seabed), each with the flat-seabed covariance of a
sonar return plus the standard error of the trace fit across the pipe.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from frontends.config import SonarConfig
from frontends.observations import PipeEnd, PipeObservation
from frontends.sonar_classical import detect_lines, min_support, seabed_band
from frontends.sonar_geometry import FlatSeabed, regression_sigma, sonar_height_m
from slam.mission import Mission, SonarFan, image_to_array, sonar_image_to_fan, stamp_to_ns

# Full scale of the ProjectedSonarImage integer dtypes (SonarImageData.DTYPE_*); floats are 0..1.
_FULL_SCALE = {0: 255.0, 1: 127.0, 2: 65535.0, 3: 32767.0, 4: 4294967295.0, 5: 2147483647.0}
_IMAGE_FULL_SCALE = {np.dtype(np.uint8): 255.0, np.dtype(np.uint16): 65535.0}


SONAR_MESSAGE_TYPES = ("marine_acoustic_msgs/msg/ProjectedSonarImage", "sensor_msgs/msg/Image")


def fan_from_message(
    msg: Any, cfg: SonarConfig, msgtype: str | None = None
) -> tuple[SonarFan, float]:
    """A sonar message to ``(fan, full_scale)``: ProjectedSonarImage, or a polar Image with the
    geometry of ``cfg``. ``fan.intensity / full_scale`` is in 0..1. ``msgtype`` defaults to
    the message's own ``__msgtype__`` (rosbags types carry it)."""
    msgtype = msgtype or getattr(msg, "__msgtype__", "")
    if msgtype.endswith("ProjectedSonarImage"):
        return sonar_image_to_fan(msg), _FULL_SCALE.get(int(msg.image.dtype), 1.0)
    if msgtype.endswith("sensor_msgs/msg/Image"):
        pixels = image_to_array(msg)
        if pixels.ndim != 2:
            raise ValueError(f"sonar Image: expected one channel, got encoding {msg.encoding!r}")
        return polar_fan(pixels, cfg), _IMAGE_FULL_SCALE.get(pixels.dtype, 1.0)
    raise ValueError(
        f"sonar message of type {msgtype or type(msg).__name__!r}: expected "
        "marine_acoustic_msgs/msg/ProjectedSonarImage or sensor_msgs/msg/Image"
    )


def polar_fan(pixels: np.ndarray, cfg: SonarConfig) -> SonarFan:
    """A polar image (rows range bins, columns beams port to starboard) as a :class:`SonarFan`."""
    n_bins, n_beams = pixels.shape
    half = 0.5 * cfg.image_fov_rad
    return SonarFan(
        intensity=np.asarray(pixels, np.float32),
        ranges_m=np.linspace(*cfg.image_range_m, n_bins),
        azimuths_rad=np.linspace(half, -half, n_beams),
        elevation_aperture_rad=cfg.image_elevation_aperture_rad,
    )


@dataclass(frozen=True)
class PipeTrace:
    """A detected pipe on the levelled pipe-axis plane: axis samples ``xy`` (M, 2) metres from
    the sonar, the standard error of the fit across the pipe at each sample (M,), the support
    (returns or skeleton points) and the fan pixels (N, 2: bin, beam) it came from."""

    xy: np.ndarray
    lateral_sigma_m: np.ndarray
    support: int
    pixels: np.ndarray


@dataclass(frozen=True)
class SonarDetection:
    """What the frontend found in one fan: observations (sonar frame), the traces behind them,
    the pipe pixel mask ``[bin, beam]`` (classical: the traces' returns; learned: every pipe
    component of the U-Net, traced or not) and the seabed model used."""

    observations: list[PipeObservation]
    traces: list[PipeTrace]
    mask: np.ndarray
    seabed: FlatSeabed


class SonarFrontend:
    """Pipe detection in sonar fans with the classical or the learned detector of ``cfg``."""

    def __init__(self, cfg: SonarConfig, base_T_sonar: np.ndarray) -> None:
        self.cfg = cfg
        self.base_T_sonar = np.asarray(base_T_sonar, float)
        self._learned = None
        if cfg.detector == "learned":
            from frontends.sonar_learned import LearnedSonarDetector

            self._learned = LearnedSonarDetector(cfg)

    def above_seabed(self, altitude_m: float | None, roll_rad: float, pitch_rad: float) -> bool:
        """Whether the flat-seabed geometry applies: the sonar is above the seabed for a DVL
        altitude of ``base_link`` (None: config). Not so inside a pipe or on the bottom."""
        altitude = self.cfg.altitude_m if altitude_m is None else altitude_m
        return sonar_height_m(self.base_T_sonar, altitude, roll_rad, pitch_rad) > 0.0

    def seabed(
        self, fan: SonarFan, altitude_m: float | None, roll_rad: float, pitch_rad: float
    ) -> FlatSeabed:
        """The flat seabed under the sonar for a DVL altitude of ``base_link`` (None: config)."""
        return FlatSeabed.from_rig(
            self.base_T_sonar,
            self.cfg.altitude_m if altitude_m is None else altitude_m,
            self.cfg.altitude_sigma_m,
            fan.elevation_aperture_rad,
            roll_rad,
            pitch_rad,
        )

    def detect(
        self,
        fan: SonarFan,
        stamp_ns: int,
        full_scale: float = 255.0,
        altitude_m: float | None = None,
        roll_rad: float = 0.0,
        pitch_rad: float = 0.0,
        frame_id: str = "sonar",
    ) -> SonarDetection:
        """Pipe observations of one fan; ``altitude_m`` is the DVL altitude of ``base_link``."""
        seabed = self.seabed(fan, altitude_m, roll_rad, pitch_rad)
        intensity = np.clip(np.asarray(fan.intensity, np.float32) / full_scale, 0.0, 1.0)
        first, last = seabed_band(intensity, self.cfg)
        if self._learned is not None:
            traces, mask = self._learned.detect(intensity, fan.ranges_m, fan.azimuths_rad, seabed)
        else:
            traces = self._classical_traces(intensity, fan, seabed, (first, last))
            mask = np.zeros(intensity.shape, bool)
            for trace in traces:
                mask[trace.pixels[:, 0], trace.pixels[:, 1]] = True
        imaged = _ImagedSeabed(
            float(fan.ranges_m[first]) if last >= first else np.inf,
            float(fan.ranges_m[last]) if last >= first else -np.inf,
            float(np.min(fan.azimuths_rad)),
            float(np.max(fan.azimuths_rad)),
        )
        score_scale = 2.0 * min_support(fan.ranges_m, fan.azimuths_rad, self.cfg)
        observations = [
            self._observation(trace, fan, seabed, imaged, score_scale, stamp_ns, frame_id)
            for trace in traces
        ]
        return SonarDetection(observations, traces, mask, seabed)

    def _classical_traces(
        self, intensity: np.ndarray, fan: SonarFan, seabed: FlatSeabed, band: tuple[int, int]
    ) -> list[PipeTrace]:
        traces = []
        segments = detect_lines(
            intensity, fan.ranges_m, fan.azimuths_rad, seabed, band, self.cfg
        )
        for segment in segments:
            count = max(2, int(np.ceil(segment.length_m / self.cfg.sample_spacing_m)) + 1)
            s = np.linspace(0.0, segment.length_m, count)
            xy = segment.start + s[:, None] * segment.direction
            sigma = regression_sigma(segment.residual_m, segment.t_inliers, s)
            traces.append(PipeTrace(xy, sigma, segment.support, segment.pixels))
        return traces

    def _observation(
        self,
        trace: PipeTrace,
        fan: SonarFan,
        seabed: FlatSeabed,
        imaged: _ImagedSeabed,
        score_scale: float,
        stamp_ns: int,
        frame_id: str,
    ) -> PipeObservation:
        height = 0.5 * self.cfg.pipe_diameter_m
        p_sonar = self._axis_to_sonar(trace.xy, seabed)
        range_sigma = float(np.median(np.abs(np.diff(fan.ranges_m)))) / np.sqrt(12.0)
        covariances = seabed.covariance(p_sonar, range_sigma, self.cfg.azimuth_sigma_rad, height)
        # The fit's own uncertainty acts across the pipe, in the levelled plane.
        tangent = np.gradient(trace.xy, axis=0)
        tangent /= np.maximum(np.linalg.norm(tangent, axis=1, keepdims=True), 1e-12)
        across_sonar = seabed.to_sonar(
            np.column_stack([-tangent[:, 1], tangent[:, 0], np.zeros(len(tangent))])
        )
        covariances = covariances + np.einsum(
            "n,ni,nj->nij", trace.lateral_sigma_m**2, across_sonar, across_sonar
        )
        ends = (
            self._end_kind(trace.xy[0], trace.xy[0] - trace.xy[1], seabed, imaged),
            self._end_kind(trace.xy[-1], trace.xy[-1] - trace.xy[-2], seabed, imaged),
        )
        return PipeObservation(
            stamp_ns=int(stamp_ns),
            frame_id=frame_id,
            axis_sensor=p_sonar,
            covariances=covariances,
            diameter_m=self.cfg.pipe_diameter_m,
            ends=ends,
            score=float(min(1.0, trace.support / score_scale)),
        )

    def _axis_to_sonar(self, xy: np.ndarray, seabed: FlatSeabed) -> np.ndarray:
        """Levelled-plane points (M, 2) on the pipe-axis plane to the sonar frame (M, 3)."""
        depth = seabed.altitude_m - 0.5 * self.cfg.pipe_diameter_m
        return seabed.to_sonar(np.column_stack([xy, np.full(len(xy), -depth)]))

    def _end_kind(
        self, end_xy: np.ndarray, outward: np.ndarray, seabed: FlatSeabed, imaged: _ImagedSeabed
    ) -> PipeEnd:
        """END when the axis, continued past this end by ``end_margin_m``, would still be
        imaged: in the seabed band, inside the beams and inside the vertical aperture (the pipe
        would be seen if it went on); CUT otherwise."""
        unit = outward / max(float(np.linalg.norm(outward)), 1e-12)
        probe = end_xy + self.cfg.end_margin_m * unit
        p_sonar = self._axis_to_sonar(probe[None], seabed)[0]
        r = float(np.linalg.norm(p_sonar))
        theta = float(np.arctan2(p_sonar[1], p_sonar[0]))
        phi = float(np.arcsin(p_sonar[2] / max(r, 1e-9)))
        inside = (
            imaged.first_range_m < r < imaged.last_range_m
            and imaged.min_azimuth_rad < theta < imaged.max_azimuth_rad
            and abs(phi) < 0.5 * seabed.elevation_aperture_rad
        )
        return PipeEnd.END if inside else PipeEnd.CUT


@dataclass(frozen=True)
class _ImagedSeabed:
    """Where the fan images the seabed: the band's ranges and the azimuth span."""

    first_range_m: float
    last_range_m: float
    min_azimuth_rad: float
    max_azimuth_rad: float


def read_sonar_frame(
    path: str | Path, cfg: SonarConfig, topic: str, index: int = 0
) -> tuple[SonarFan, float, int]:
    """The ``index``-th sonar frame of a file: ``(fan, full_scale, stamp_ns)``.

    A recording (.bag, .mcap, ROS2 bag folder) is read on ``topic`` (ProjectedSonarImage or a
    polar Image); a polar image file (.png, .npy: rows range bins, columns beams port to
    starboard) uses the geometry of ``cfg`` and stamp 0.
    """
    path = Path(path)
    if path.suffix.lower() in (".png", ".npy"):
        if not path.is_file():
            raise FileNotFoundError(f"{path}: no such sonar image")
        pixels = np.load(path) if path.suffix.lower() == ".npy" else _read_png(path)
        if pixels.ndim != 2:
            raise ValueError(f"{path}: expected a one-channel polar image, got {pixels.shape}")
        return polar_fan(pixels, cfg), _IMAGE_FULL_SCALE.get(pixels.dtype, 1.0), 0
    with Mission(path) as mission:
        item = mission.nth_message(topic, SONAR_MESSAGE_TYPES, index, "mission.topics.sonar_image")
    fan, full_scale = fan_from_message(item.message, cfg, item.msgtype)
    return fan, full_scale, stamp_to_ns(item.message.header.stamp)


def _read_png(path: Path) -> np.ndarray:
    import cv2

    pixels = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if pixels is None:
        raise ValueError(f"{path}: not a readable PNG image")
    return pixels


def detection_summary(detection: SonarDetection, detector: str) -> dict[str, Any]:
    """A JSON-ready summary: every pipe's axis (sonar frame), direction, length, ends, score,
    and the square roots of its first sample's covariance eigenvalues (largest: elevation)."""
    pipes = []
    for observation, trace in zip(detection.observations, detection.traces, strict=True):
        axis = observation.axis_sensor
        direction = axis[-1] - axis[0]
        pipes.append(
            {
                "axis_sensor": np.round(axis, 4).tolist(),
                "direction_sensor": np.round(direction / np.linalg.norm(direction), 5).tolist(),
                "length_m": round(observation.length_m, 4),
                "diameter_m": observation.diameter_m,
                "ends": [str(end) for end in observation.ends],
                "score": round(observation.score, 4),
                "support": trace.support,
                "sigma_m": np.round(np.sqrt(np.linalg.eigvalsh(observation.covariances[0])), 4)
                .tolist(),
            }
        )
    return {
        "detector": detector,
        "frame_id": detection.observations[0].frame_id if detection.observations else "sonar",
        "sonar_altitude_m": round(detection.seabed.altitude_m, 4),
        "pipe_pixels": int(detection.mask.sum()),
        "pipes": pipes,
    }
