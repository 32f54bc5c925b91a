"""Forward-looking multibeam imaging sonar (seeds 001 and 004), ray-cast.

A real FLS bin sums every return at its range over the whole vertical beam: the elevation
ambiguity. Per ping, every ``beam_stride``-th beam casts ``elevation_rays`` fixed rays at the
centres of equal slices of the vertical aperture, each standing for its slice; where two
neighbouring rays return from different classes (a pipe's silhouette on the seabed behind it,
its contact line, a rock's outline, the edge of a shadow), both slices are cast again with
``EDGE_RAYS`` rays each, so an edge falls where the geometry puts it, not on the slice grid;
so are the slices on a pipe, fitting or rock, whose curvature one ray's footprint misses
(over 8 pipe pings, labels from these rays agree with those from 32 rays in every slice to a
pipe Dice of 0.96; the fixed rays alone, 0.78).
The bin energies are then the elevation integral of the echo, a function of the scene and the
pose; the only random draws of a ping are its speckle and noise, as in a real sonar. A ray
returns ``reflectivity * cos(incidence)^k`` weighted by the transmit beam pattern, spread over
the range extent its elevation slice covers on the surface (``r dphi tan(incidence)``: long on
the grazing seabed, one bin on a pipe crest). Rays stopped by a pipe never reach the seabed
behind it: the acoustic shadow. The receive array's beam pattern (a sinc^2 main lobe with side
lobes at ``side_lobe_db``) smears strong returns across neighbouring beams; then Rayleigh /
gamma speckle, range-growing noise, a residual TVG slope and 8-bit log compression, as on a
real display.

Message (``cfg.mission.topics.sonar_image``, frame ``sonar``, FLU, tilted down by the rig):
``marine_acoustic_msgs/ProjectedSonarImage`` built with ``slam.mission.fan_to_sonar_image``
(beam directions in the message's own Z-forward, X-up convention; data ``[range_bin][beam]``
uint8). Labels on ``/sim/labels/sonar``: mono8 image of the same ``range bins x beams`` layout
holding the class that dominates each bin's echo energy where it stands out of the noise: the
same energies as the image, before speckle and noise, so the label is the scene's and not the
ping's draw.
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
# Rays that replace a fixed ray in a slice on an edge or a structure: the edge's elevation to an
# eighth of a slice (0.1 deg with the defaults: under 1 cm at 5 m, half a range bin).
EDGE_RAYS = 8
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
        self.rays = _Rays.make(self.cast_azimuths, cfg.elevation_rays, fan.vertical_rad, 1)
        # Every slice's edge rays, slice by slice in the fixed rays' order: a ping picks those of
        # its edge slices.
        self.edge_rays = _Rays.make(
            self.cast_azimuths, cfg.elevation_rays, fan.vertical_rad, EDGE_RAYS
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

    def sees_its_world(self, world_T_sensor: np.ndarray) -> np.ndarray:
        """Outside the sewer, where the sonar is not used."""
        return ~self.world.inside_sewer(world_T_sensor[:, :3, 3])

    def render(self, world_T_sensor: np.ndarray, stamp_ns: int) -> Rendered | None:
        """One ping (none inside the sewer, where the sonar is not used)."""
        if not self.sees_its_world(world_T_sensor[None])[0]:
            return None
        energy = self._energy(world_T_sensor[:3, 3], world_T_sensor[:3, :3])
        # Both kernels are symmetric, so OpenCV's correlation is the convolution; zero beyond
        # the fan's edge beams, mirrored at the first and last range bins.
        echo = cv2.filter2D(
            energy.total, -1, self.kernel[:, None], borderType=cv2.BORDER_CONSTANT
        )
        echo = cv2.filter2D(echo, -1, self.range_kernel[None, :], borderType=cv2.BORDER_REFLECT)
        intensity = self._acoustics(self._to_full_beams(echo))
        labels = self._labels(energy)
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

    def _energy(self, origin: np.ndarray, rotation: np.ndarray) -> _BinEnergy:
        """Echo energy per (cast beam, bin) from ``origin`` with sonar-to-world ``rotation``.
        One cast of the fixed rays, then one of the edge rays of the slices whose ray
        returns from another class than a neighbour's (either of them in range) or from
        anything but the seabed (each such slice's own ray dropped)."""
        rays, edge_rays = self.rays, self.edge_rays
        directions_world = rotate(rays.directions, rotation)
        hits = self.world.scene.cast(origin, directions_world)
        label = hits.label.reshape(len(self.cast_azimuths), -1)
        near = (hits.t < self.cfg.max_range_m).reshape(label.shape)
        # A class change between rays that both reach beyond the last bin cannot show.
        step = (label[:, 1:] != label[:, :-1]) & (near[:, 1:] | near[:, :-1])
        # Slices on an edge, and those on anything but the seabed: pipes, fittings and rocks
        # curve within a slice, where one ray's linear footprint misplaces the echo.
        edge = (label > LabelClass.SEABED) & near
        edge[:, 1:] |= step
        edge[:, :-1] |= step
        edge = edge.reshape(-1)
        keep = ~edge
        edge_index = (np.flatnonzero(edge)[:, None] * EDGE_RAYS + np.arange(EDGE_RAYS)).reshape(-1)
        edge_world = rotate(edge_rays.directions[edge_index], rotation)
        edge_hits = self.world.scene.cast(origin, edge_world)
        return self._summed(
            [
                self._footprints(
                    directions_world[keep],
                    hits.t[keep],
                    hits.normals[keep],
                    hits.label[keep],
                    rays.beam[keep],
                    rays.weight[keep],
                    rays.elevation_step,
                ),
                self._footprints(
                    edge_world,
                    edge_hits.t,
                    edge_hits.normals,
                    edge_hits.label,
                    edge_rays.beam[edge_index],
                    edge_rays.weight[edge_index],
                    edge_rays.elevation_step,
                ),
            ]
        )

    def _summed(self, footprints: list[tuple[np.ndarray, ...]]) -> _BinEnergy:
        """The bin energies of sets of ``_footprints``."""
        label, beam, first, last, density = (
            np.concatenate(parts) for parts in zip(*footprints, strict=True)
        )
        classes, class_index = np.unique(label, return_inverse=True)
        total, dominant, best = _energy_by_class(
            class_index, beam, first, last, density, len(self.cast_azimuths), len(self.ranges)
        )
        return _BinEnergy(total, classes, dominant, best)

    def _footprints(
        self,
        directions_world: np.ndarray,
        t: np.ndarray,
        normals: np.ndarray,
        label: np.ndarray,
        beam: np.ndarray,
        weight: np.ndarray,
        elevation_step: float,
    ) -> tuple[np.ndarray, ...]:
        """Range footprints of rays ``directions_world`` with first hits at ``t`` (inf: a
        miss) on surfaces ``normals`` of class ``label``, in cast beam ``beam``, of transmit
        weight ``weight``, each standing for an elevation slice ``elevation_step`` (rad) wide:
        ``(class, beam, first bin, end bin, energy per bin)`` of the rays that return."""
        cfg = self.cfg
        n_bins = len(self.ranges)
        hit = np.isfinite(t)
        cos_inc = np.clip(-np.einsum("ij,ij->i", normals, directions_world), 1e-3, 1.0)
        cos_inc = np.where(hit, cos_inc, 1e-3)
        strength = REFLECTIVITY[label] * cos_inc ** FALLOFF[label] * weight
        tan_inc = np.sqrt(1.0 - cos_inc**2) / cos_inc
        spread = np.clip(
            np.where(hit, t, 0.0) * elevation_step * tan_inc, cfg.range_resolution_m, MAX_SPREAD_M
        )
        valid = hit & (t < cfg.max_range_m) & (t > cfg.min_range_m) & (strength > 0)
        t, spread, strength = t[valid], spread[valid], strength[valid]
        first = np.clip(
            ((t - spread / 2 - cfg.min_range_m) / cfg.range_resolution_m).astype(int), 0, n_bins
        )
        last = np.clip(
            ((t + spread / 2 - cfg.min_range_m) / cfg.range_resolution_m).astype(int) + 1, 0, n_bins
        )
        # Energy per bin: each footprint spreads its strength evenly over its bins.
        density = strength / np.maximum(last - first, 1)
        return label[valid], beam[valid], first, last, density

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

    def _labels(self, energy: _BinEnergy) -> np.ndarray:
        """mono8 (bins, beams): the dominant class where the return stands out of the noise.
        A beam between two cast beams takes the energies interpolated as the image's are (see
        ``_to_full_beams``): the interpolated total against the noise, and the class of the
        neighbour whose dominant energy, weighted by its share, is the larger."""
        if len(energy.classes) == 0:
            return np.zeros((len(self.ranges), len(self.azimuths)), np.uint8)
        cast = energy.classes.astype(np.uint8)[energy.dominant]
        best = energy.best
        following, following_best = (np.concatenate([a[1:], a[-1:]]) for a in (cast, best))
        stride = self.cfg.beam_stride
        labels = np.empty((len(self.azimuths), len(self.ranges)), np.uint8)
        for phase in range(stride):
            rows = labels[phase::stride]
            k = len(rows)
            weight = np.float32(phase / stride)
            upper = weight * following_best[:k] > (np.float32(1.0) - weight) * best[:k]
            np.copyto(rows, np.where(upper, following[:k], cast[:k]))
        total = self._to_full_beams(energy.total)
        labels[total * self.cfg.gain < LABEL_SNR * self._noise_level] = LabelClass.NONE
        return np.ascontiguousarray(labels.T)

    def write_preview(self, preview: Any, path: Path) -> None:
        """The ping as a fan in Cartesian coordinates beside its label mask."""
        from sim.sensors.previews import save_sonar_preview

        save_sonar_preview(
            preview["intensity"], preview["labels"], preview["ranges"], preview["azimuths"], path
        )


@dataclass(frozen=True)
class _BinEnergy:
    """Echo energy per (cast beam, bin): the total, the classes that return (codes), each
    bin's dominant class as an index into them, and that class's energy."""

    total: np.ndarray
    classes: np.ndarray
    dominant: np.ndarray
    best: np.ndarray


@dataclass(frozen=True)
class _Rays:
    """Fixed rays at the centres of ``per_slice`` equal sub-slices of each of a fan's
    elevation slices, cast beam by cast beam, slice by slice: directions (N, 3) in the FLU
    sonar frame, cast beam, transmit weight (the sub-slice's share) and sub-slice width
    (rad)."""

    directions: np.ndarray
    beam: np.ndarray
    weight: np.ndarray
    elevation_step: float

    @classmethod
    def make(
        cls, cast_azimuths: np.ndarray, n_slices: int, vertical_rad: float, per_slice: int
    ) -> _Rays:
        """The rays of ``per_slice`` sub-slices in each of ``n_slices`` across
        ``vertical_rad`` in every beam of ``cast_azimuths``."""
        step = vertical_rad / (n_slices * per_slice)
        el = (np.arange(n_slices * per_slice) + 0.5) * step - vertical_rad / 2
        # Transmit pattern across the vertical aperture: -3 dB at the aperture's edges.
        weight = np.exp(-0.5 * (el / (vertical_rad / 2 / 1.18)) ** 2) / per_slice
        az = cast_azimuths[:, None]
        directions = np.stack(
            np.broadcast_arrays(np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)), -1
        ).reshape(-1, 3)
        return cls(
            directions,
            np.repeat(np.arange(len(cast_azimuths)), len(el)),
            np.tile(weight, len(cast_azimuths)),
            step,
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
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Echo energy per (beam, bin) of footprints ``klass``, ``beam``, bins ``[first, last)``,
    ``density`` per bin: the sum over classes (n_beams, n_bins) float32, the class whose
    energy dominates each bin (the first of equals; the running sums leave float32 residues
    where footprints end, so empty bins may name any class: label by energy) and that
    class's energy. Only the (class, beam) rows that occur are spread: a pipe crosses a few
    dozen beams, most often side by side, the seabed nearly all of them."""
    total = np.zeros((n_beams, n_bins), np.float32)
    best = np.zeros((n_beams, n_bins), np.float32)
    dominant = np.zeros((n_beams, n_bins), np.intp)
    if len(klass) == 0:
        return total, dominant, best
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
    return total, dominant, best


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
