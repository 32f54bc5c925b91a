"""Forward-looking multibeam imaging sonar (seeds 001 and 004), ray-cast.

Per ping, every ``beam_stride``-th beam casts ``elevation_rays`` rays spread over the vertical
aperture, so a bin sums every return at its range whatever its elevation: the elevation
ambiguity of a real FLS. A ray returns ``reflectivity * cos(incidence)^k`` weighted by the
transmit beam pattern, spread over the range extent its elevation slice covers on the surface
(``r dphi tan(incidence)``: long on the grazing seabed, one bin on a pipe crest). Rays stopped
by a pipe never reach the seabed behind it: the acoustic shadow. The receive array's beam
pattern (a sinc^2 main lobe with side lobes at ``side_lobe_db``) smears strong returns across
neighbouring beams; then Rayleigh / gamma speckle, range-growing noise, a residual TVG slope
and 8-bit log compression, as on a real display.

Message (``cfg.mission.topics.sonar_image``, frame ``sonar``, FLU, tilted down by the rig):
``marine_acoustic_msgs/ProjectedSonarImage`` built with ``slam.mission.fan_to_sonar_image``
(beam directions in the message's own Z-forward, X-up convention; data ``[range_bin][beam]``
uint8). Labels on ``/sim/labels/sonar``: mono8 image of the same ``range bins x beams`` layout
holding the class that dominates each bin where it stands out of the noise.
"""

from __future__ import annotations

import dataclasses
import struct
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from sim.sensors.appearance import FALLOFF, REFLECTIVITY
from sim.sensors.base import IMAGE, Rendered, SimSensor
from sim.sensors.config import SonarConfig
from sim.sensors.labels import LABEL_TOPIC_PREFIX, LabelClass
from sim.sensors.vectors import rotate
from sim.sensors.world import SimWorld
from slam.mission import SonarFan, array_to_image, fan_to_sonar_image, header

SONAR_IMAGE = "marine_acoustic_msgs/msg/ProjectedSonarImage"


@dataclass(frozen=True)
class FanGeometry:
    """A sonar head's fan: beams, apertures (rad), centre frequency (Hz) and the horizontal
    beam width (rad, taken as the receive main lobe's half width to its first null)."""

    beams: int
    horizontal_rad: float
    vertical_rad: float
    frequency_hz: float
    beam_width_rad: float


# Datasheet values: Tritech Gemini 720is (seed 004: 512 beams, 20 deg vertical), Oculus M750d
# in its 750 kHz and 1.2 MHz modes (seed 001).
SONAR_MODELS: dict[str, FanGeometry] = {
    "gemini_720is": FanGeometry(512, np.radians(130.0), np.radians(20.0), 720e3, np.radians(1.0)),
    "oculus_m750d_750khz": FanGeometry(
        512, np.radians(130.0), np.radians(20.0), 750e3, np.radians(1.0)
    ),
    "oculus_m750d_1200khz": FanGeometry(
        512, np.radians(70.0), np.radians(12.0), 1.2e6, np.radians(0.6)
    ),
}

MAX_SPREAD_M = 0.6  # cap on the range extent of one ray's footprint (grazing incidence)
LABEL_SNR = 3.0  # a bin is labelled when its return exceeds this multiple of the noise level
DISPLAY_RANGE_DB = 30.0  # dynamic range of the 8-bit display above the noise floor


class SonarSensor(SimSensor):
    """A forward-looking imaging sonar."""

    frame_id = "sonar"

    def __init__(
        self, world: SimWorld, cfg: SonarConfig, topic: str, rng: np.random.Generator
    ) -> None:
        super().__init__(world, cfg.rate_hz, rng)
        self.cfg = cfg
        self.topic = topic
        self.fan = SONAR_MODELS[cfg.model]
        fan = self.fan
        self.azimuths = np.linspace(fan.horizontal_rad / 2, -fan.horizontal_rad / 2, fan.beams)
        self.cast_azimuths = self.azimuths[:: cfg.beam_stride]
        self.ranges = np.arange(
            cfg.min_range_m + cfg.range_resolution_m / 2, cfg.max_range_m, cfg.range_resolution_m
        )
        self.elevation_step = fan.vertical_rad / cfg.elevation_rays
        self.elevations = (
            np.arange(cfg.elevation_rays) + 0.5
        ) * self.elevation_step - fan.vertical_rad / 2
        # Transmit pattern across the vertical aperture: -3 dB at the aperture's edges.
        self.elevation_weight = np.exp(
            -0.5 * (self.elevations / (fan.vertical_rad / 2 / 1.18)) ** 2
        )
        self.kernel = _beam_kernel(fan, cfg)
        # Gaussian range blur of the pulse (about one bin).
        self.range_kernel = np.array([0.25, 0.5, 0.25], np.float32)
        noise_level = cfg.noise_floor * (1.0 + cfg.noise_growth_per_m * self.ranges)
        self._noise_level = noise_level.astype(np.float32)
        # Log display of the TVG-sloped power relative to the noise floor; the display gain of
        # each range bin is folded into the echo's and the noise's (fewer passes per ping).
        display_gain = 10.0 ** (cfg.tvg_residual_db_per_m * self.ranges / 10.0) / cfg.noise_floor
        self._echo_display_gain = (cfg.gain * display_gain).astype(np.float32)
        self._noise_display_level = (noise_level * display_gain).astype(np.float32)
        self._template: Any = None  # the ProjectedSonarImage of the first ping
        self._template_cdr: bytes | None = None  # its CDR with empty image data

    def connections(self) -> list[tuple[str, str]]:
        """The sonar image and its label mask."""
        return [(self.topic, SONAR_IMAGE), (f"{LABEL_TOPIC_PREFIX}/sonar", IMAGE)]

    def _ray_directions(self) -> np.ndarray:
        # Jitter each ping's elevations inside their slice so the fixed ray pattern does not
        # print on the image.
        jitter = self.rng.uniform(-0.5, 0.5, (len(self.cast_azimuths), len(self.elevations)))
        el = self.elevations[None, :] + jitter * self.elevation_step
        az = self.cast_azimuths[:, None]
        return np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], -1).reshape(
            -1, 3
        )

    def sees_its_world(self, world_T_sensor: np.ndarray) -> np.ndarray:
        """Outside the sewer, where the sonar is not used."""
        return ~self.world.inside_sewer(world_T_sensor[:, :3, 3])

    def render(self, world_T_sensor: np.ndarray, stamp_ns: int) -> Rendered | None:
        """One ping (none inside the sewer, where the sonar is not used)."""
        cfg = self.cfg
        if not self.sees_its_world(world_T_sensor[None])[0]:
            return None
        directions_sensor = self._ray_directions()
        rotation = world_T_sensor[:3, :3]
        directions_world = rotate(directions_sensor, rotation)
        hits = self.world.scene.cast(world_T_sensor[:3, 3], directions_world)
        n_beams, n_bins = len(self.cast_azimuths), len(self.ranges)
        cos_inc = np.clip(-np.einsum("ij,ij->i", hits.normals, directions_world), 1e-3, 1.0)
        cos_inc = np.where(hits.hit, cos_inc, 1e-3)
        strength = REFLECTIVITY[hits.label] * cos_inc ** FALLOFF[hits.label]
        strength *= np.tile(self.elevation_weight, n_beams)
        tan_inc = np.sqrt(1.0 - cos_inc**2) / cos_inc
        spread = np.clip(
            np.where(hits.hit, hits.t, 0.0) * self.elevation_step * tan_inc,
            cfg.range_resolution_m,
            MAX_SPREAD_M,
        )
        valid = hits.hit & (hits.t < cfg.max_range_m) & (hits.t > cfg.min_range_m) & (strength > 0)
        beam = np.repeat(np.arange(n_beams), len(self.elevations))[valid]
        t, spread, strength = hits.t[valid], spread[valid], strength[valid]
        label = hits.label[valid]
        first = np.clip(
            ((t - spread / 2 - cfg.min_range_m) / cfg.range_resolution_m).astype(int), 0, n_bins
        )
        last = np.clip(
            ((t + spread / 2 - cfg.min_range_m) / cfg.range_resolution_m).astype(int) + 1, 0, n_bins
        )
        # Energy per bin: each footprint spreads its strength evenly over its bins.
        density = strength / np.maximum(last - first, 1)
        classes, class_index = np.unique(label, return_inverse=True)
        total, dominant = _energy_by_class(class_index, beam, first, last, density, n_beams, n_bins)
        # Both kernels are symmetric, so OpenCV's correlation is the convolution; zero beyond
        # the fan's edge beams, mirrored at the first and last range bins.
        echo = cv2.filter2D(total, -1, self.kernel[:, None], borderType=cv2.BORDER_CONSTANT)
        echo = cv2.filter2D(echo, -1, self.range_kernel[None, :], borderType=cv2.BORDER_REFLECT)
        intensity = self._acoustics(self._to_full_beams(echo))
        labels = self._labels(total, classes, dominant)
        messages = [
            (self.topic, SONAR_IMAGE, self._message(intensity, stamp_ns)),
            (
                f"{LABEL_TOPIC_PREFIX}/sonar",
                IMAGE,
                array_to_image(labels, "mono8", stamp_ns, self.frame_id),
            ),
        ]
        structure = np.isin(
            labels, [LabelClass.PIPE, LabelClass.VALVE, LabelClass.ELBOW, LabelClass.TEE]
        )
        preview = {
            "intensity": intensity.T,
            "labels": labels,
            "ranges": self.ranges,
            "azimuths": self.azimuths,
        }
        return Rendered(messages, preview, float(structure.mean()))

    def _message(self, intensity: np.ndarray, stamp_ns: int) -> Any:
        """The ProjectedSonarImage of a ping (beams, bins): the beam geometry is the same
        every ping, so the message is built once and only its header and data change."""
        if self._template is None:
            fan = SonarFan(intensity.T, self.ranges, self.azimuths, self.fan.vertical_rad)
            self._template = fan_to_sonar_image(fan, 0, self.frame_id, self.fan.frequency_hz)
        template = self._template
        data = np.ascontiguousarray(intensity.T).reshape(-1)
        return dataclasses.replace(
            template,
            header=header(stamp_ns, self.frame_id),
            image=dataclasses.replace(template.image, data=data),
        )

    def _to_full_beams(self, per_cast_beam: np.ndarray) -> np.ndarray:
        """(cast beams, bins) -> (beams, bins) by linear interpolation across beams (the last
        cast beam held beyond itself)."""
        stride = self.cfg.beam_stride
        if stride == 1:
            return per_cast_beam
        full = np.empty((len(self.azimuths), per_cast_beam.shape[1]), per_cast_beam.dtype)
        # Beam stride * k + phase lies phase / stride of the way from cast beam k to k + 1.
        following = np.concatenate([per_cast_beam[1:], per_cast_beam[-1:]])
        for phase in range(stride):
            rows = full[phase::stride]
            k = len(rows)
            weight = np.float32(phase / stride)
            np.multiply(per_cast_beam[:k], np.float32(1.0) - weight, out=rows)
            rows += weight * following[:k]
        return full

    def serialize(self, msgtype: str, message: Any) -> bytes:
        """As :meth:`SimSensor.serialize`; a ping made by ``_message`` (and restamped or not)
        reuses the template's bytes: the 1.5k beam-direction floats, which rosbags packs one
        by one, cost more than all the rest of a ping. Between such pings only the header
        stamp (bytes 4-12, after the CDR encapsulation header) and the image data (the last
        field: its length and bytes end the message) differ."""
        template = self._template
        if msgtype != SONAR_IMAGE or template is None or not _from_template(message, template):
            return super().serialize(msgtype, message)
        if self._template_cdr is None:
            empty = dataclasses.replace(template.image, data=np.zeros(0, np.uint8))
            self._template_cdr = super().serialize(
                msgtype, dataclasses.replace(template, image=empty)
            )
        cdr = self._template_cdr
        data = np.ascontiguousarray(message.image.data, np.uint8)
        stamp = message.header.stamp
        return b"".join(
            (
                cdr[:4],
                _STAMP.pack(stamp.sec, stamp.nanosec),
                cdr[12:-4],
                _LENGTH.pack(data.size),
                data.tobytes(),
            )
        )

    def _acoustics(self, echo: np.ndarray) -> np.ndarray:
        """Speckle, noise, TVG residual and log compression: (beams, bins) linear float32 ->
        uint8 (in place on ``echo`` and one more buffer: the ping image is the sonar's
        largest array)."""
        looks = self.cfg.speckle_looks
        if looks == 1.0:  # Rayleigh amplitude: exponential intensity (cheaper than gamma(1))
            power = _exponential(self.rng, echo.shape)
            echo *= self._echo_display_gain
        else:
            power = self.rng.standard_gamma(looks, echo.shape, dtype=np.float32)
            echo *= self._echo_display_gain * np.float32(1.0 / looks)
        power *= echo
        noise = _exponential(self.rng, echo.shape, out=echo)
        noise *= self._noise_display_level
        power += noise
        # 0 at zero power, the noise floor at about a tenth, saturating DISPLAY_RANGE_DB above.
        np.log1p(power, out=power)
        power *= np.float32(255.0 / np.log1p(10.0 ** (DISPLAY_RANGE_DB / 10.0)))
        np.clip(power, 0.0, 255.0, out=power)
        return power.astype(np.uint8)

    def _labels(self, total: np.ndarray, classes: np.ndarray, dominant: np.ndarray) -> np.ndarray:
        """mono8 (bins, beams): the dominant class where the return stands out of the noise
        (decided per cast beam, each beam taking its nearest cast beam's label)."""
        if len(classes) == 0:
            return np.zeros((len(self.ranges), len(self.azimuths)), np.uint8)
        labels = classes[dominant].astype(np.uint8)
        labels[total * self.cfg.gain < LABEL_SNR * self._noise_level] = LabelClass.NONE
        nearest = np.minimum(
            np.round(np.arange(len(self.azimuths)) / self.cfg.beam_stride).astype(int),
            len(self.cast_azimuths) - 1,
        )
        return np.ascontiguousarray(labels[nearest].T)

    def write_preview(self, preview: Any, path: Path) -> None:
        """The ping as a fan in Cartesian coordinates beside its label mask."""
        from sim.sensors.previews import save_sonar_preview

        save_sonar_preview(
            preview["intensity"], preview["labels"], preview["ranges"], preview["azimuths"], path
        )


_STAMP = struct.Struct("<iI")  # builtin_interfaces/Time in little-endian CDR
_LENGTH = struct.Struct("<I")  # a sequence's length


def _from_template(message: Any, template: Any) -> bool:
    """Whether ``message`` is ``template`` with another header stamp and image data."""
    image, reference = message.image, template.image
    return (
        message.ping_info is template.ping_info
        and message.beam_directions is template.beam_directions
        and message.ranges is template.ranges
        and message.header.frame_id == template.header.frame_id
        and (image.is_bigendian, image.dtype, image.beam_count)
        == (reference.is_bigendian, reference.dtype, reference.beam_count)
    )


def _energy_by_class(
    klass: np.ndarray,
    beam: np.ndarray,
    first: np.ndarray,
    last: np.ndarray,
    density: np.ndarray,
    n_beams: int,
    n_bins: int,
) -> tuple[np.ndarray, np.ndarray]:
    """Echo energy per (beam, bin) of footprints ``klass``, ``beam``, bins ``[first, last)``,
    ``density`` per bin: the sum over classes (n_beams, n_bins) float32, and the class whose
    energy dominates each bin (the first of equals; the running sums leave float32 residues
    where footprints end, so empty bins may name any class: label by energy). Only the
    (class, beam) rows that occur are spread: a pipe crosses a few dozen beams, most often
    side by side, the seabed nearly all of them."""
    total = np.zeros((n_beams, n_bins), np.float32)
    best = np.zeros((n_beams, n_bins), np.float32)
    dominant = np.zeros((n_beams, n_bins), np.intp)
    if len(klass) == 0:
        return total, dominant
    pairs, row = np.unique(klass * n_beams + beam, return_inverse=True)
    layers = _spread(row, first, last, density, len(pairs), n_bins)
    pair_class, pair_beam = np.divmod(pairs, n_beams)
    bounds = np.searchsorted(pair_class, np.arange(pair_class[-1] + 2))
    for k in range(pair_class[-1] + 1):
        layer = layers[bounds[k] : bounds[k + 1]]
        beams = pair_beam[bounds[k] : bounds[k + 1]]
        if len(beams) == 0:
            continue
        # Adjacent beams as a slice: views instead of copies.
        rows = slice(beams[0], beams[-1] + 1) if beams[-1] - beams[0] + 1 == len(beams) else beams
        total[rows] += layer
        dominant[rows] = np.where(layer > best[rows], k, dominant[rows])
        best[rows] = np.maximum(best[rows], layer)
    return total, dominant


def _spread(
    beam: np.ndarray,
    first: np.ndarray,
    last: np.ndarray,
    density: np.ndarray,
    n_beams: int,
    n_bins: int,
) -> np.ndarray:
    """Sum ``density`` over bins ``[first, last)`` of each ``beam``: (n_beams, n_bins)."""
    width = n_bins + 1
    row = beam * width
    # Steps up at each footprint's first bin and down past its last, in one pass.
    steps = np.bincount(
        np.concatenate([row + first, row + last]),
        np.concatenate([density, -density]),
        n_beams * width,
    )
    summed = np.cumsum(steps.astype(np.float32).reshape(n_beams, width), axis=1)[:, :n_bins]
    return np.maximum(summed, 0.0, out=summed)  # float32 rounding may leave -1e-9


def _exponential(
    rng: np.random.Generator, shape: tuple[int, ...], out: np.ndarray | None = None
) -> np.ndarray:
    """Unit exponential float32 draws (into ``out``, float32 of ``shape``, when given) by
    inversion, ``-log(U)``, U uniform on (0, 1] in steps of 2^-24. The uniforms are numpy's
    own float32 ones, the top 24 bits of 32-bit words, but taken from the bit generator's raw
    64-bit output two words at a time: a third of ``rng.random``'s time on a ping-sized
    image, which makes the draws half as costly as numpy's float32 ziggurat."""
    size = int(np.prod(shape))
    words = rng.bit_generator.random_raw((size + 1) // 2).view(np.uint32)[:size]
    words >>= 8
    draws = np.empty(shape, np.float32) if out is None else out
    np.add(words.reshape(shape), 1, out=draws, casting="unsafe")  # 1 .. 2^24: exact in float32
    np.log(draws, out=draws)
    # -log(k 2^-24) = 24 log 2 - log k
    return np.subtract(np.float32(24.0 * np.log(2.0)), draws, out=draws)


def _beam_kernel(fan: FanGeometry, cfg: SonarConfig) -> np.ndarray:
    """Receive beam pattern across cast beams: sinc^2 main lobe whose first null is at one
    beam width, side lobes rescaled to ``side_lobe_db``."""
    spacing = fan.horizontal_rad / (fan.beams - 1) * cfg.beam_stride
    half = int(np.ceil(4.0 * fan.beam_width_rad / spacing))
    x = np.arange(-half, half + 1) * spacing / fan.beam_width_rad
    pattern = np.sinc(x) ** 2
    uniform_side_lobe_db = -13.26
    side = np.abs(x) > 1.0
    pattern[side] *= 10.0 ** ((cfg.side_lobe_db - uniform_side_lobe_db) / 10.0)
    return (pattern / pattern.sum()).astype(np.float32)
