"""Switchable faults (``config.sim.faults``), each off by default.

- DVL bottom-lock loss: :func:`dvl_lock_mask` (used by navigation: DR coasts and degrades);
- heading-bias jump: :func:`heading_bias_offsets` (added to the compass);
- dropped / duplicated frames and timestamp jitter: :class:`FrameFaults`, applied to every
  sensor and oracle frame (never to navigation or ground truth);
- clutter: random false detections per frame (:func:`clutter_count`) and persistent
  spurious objects in the pipe field (:func:`spurious_objects`), both used by the oracle.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from eval.trajectory import NS_PER_S
from frontends.observations import PointKind
from landmarks.types import MapPoint
from sim.config import ClutterFault, DvlDropoutFault, FaultsConfig, HeadingJumpFault
from slam.mission import ns_to_stamp


def dvl_lock_mask(fault: DvlDropoutFault, seconds: np.ndarray) -> np.ndarray:
    """True where the DVL has bottom lock (``seconds`` from mission start)."""
    locked = np.ones(np.shape(seconds), dtype=bool)
    if fault.enabled:
        for start, duration in fault.windows_s:
            locked &= ~((seconds >= start) & (seconds < start + duration))
    return locked


def heading_bias_offsets(fault: HeadingJumpFault, seconds: np.ndarray) -> np.ndarray:
    """The extra compass bias at each time (rad)."""
    if not fault.enabled:
        return np.zeros(np.shape(seconds))
    return np.where(np.asarray(seconds) >= fault.time_s, fault.jump_rad, 0.0)


class FrameFaults:
    """Drops, duplicates and re-stamps sensor and oracle frames."""

    def __init__(self, cfg: FaultsConfig, rng: np.random.Generator) -> None:
        self.cfg = cfg
        self.rng = rng

    def copies(self) -> int:
        """How many times the next frame is written: 0 (dropped), 1 or 2 (duplicated)."""
        frames = self.cfg.frames
        if not frames.enabled:
            return 1
        draw = self.rng.random()
        if draw < frames.drop_probability:
            return 0
        return 2 if draw < frames.drop_probability + frames.duplicate_probability else 1

    def stamp(self, stamp_ns: int) -> int:
        """The header stamp a frame captured at ``stamp_ns`` carries."""
        jitter = self.cfg.jitter
        if not jitter.enabled or jitter.sigma_s == 0.0:
            return stamp_ns
        return int(stamp_ns + round(self.rng.normal(0.0, jitter.sigma_s) * NS_PER_S))


def restamped(message: Any, stamp_ns: int) -> Any:
    """A copy of a ROS message with ``header.stamp`` set to ``stamp_ns`` (messages without a
    header are returned unchanged)."""
    header = getattr(message, "header", None)
    if header is None:
        return message
    return dataclasses.replace(
        message, header=dataclasses.replace(header, stamp=ns_to_stamp(stamp_ns))
    )


def clutter_count(fault: ClutterFault, rng: np.random.Generator) -> int:
    """Random clutter detections in one frame."""
    return int(rng.poisson(fault.per_frame)) if fault.enabled else 0


_DEBRIS_KINDS = (PointKind.VALVE, PointKind.ELBOW, PointKind.TEE, PointKind.PIPE_END)


def spurious_objects(
    fault: ClutterFault, anchors_world: np.ndarray, seabed_height: Any, rng: np.random.Generator
) -> list[MapPoint]:
    """Persistent debris that looks like pipe-field structures, on the seabed near random
    ``anchors_world`` (N, 3); not part of the ground-truth map."""
    if not fault.enabled or fault.objects == 0 or len(anchors_world) == 0:
        return []
    objects = []
    for index in range(fault.objects):
        anchor = anchors_world[int(rng.integers(len(anchors_world)))]
        xy = anchor[:2] + rng.uniform(-1.5, 1.5, 2)
        kind = _DEBRIS_KINDS[int(rng.integers(len(_DEBRIS_KINDS)))]
        z = float(seabed_height(xy[0], xy[1])) + 0.1
        objects.append(MapPoint(f"spurious-{index}", kind, np.array([xy[0], xy[1], z])))
    return objects
