"""What every simulated sensor provides to the :class:`sim.sensors.SensorSuite`."""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from sim.sensors.vectors import rotate
from sim.sensors.world import SimWorld
from slam.mission import array_to_pointcloud2, typestore

Message = tuple[str, str, Any]  # (topic, msgtype, message object)

POINTCLOUD2 = "sensor_msgs/msg/PointCloud2"
IMAGE = "sensor_msgs/msg/Image"


@dataclass
class Rendered:
    """One frame of a sensor: its messages, and what its preview PNG would show."""

    messages: list[Message]
    preview: Any
    interest: float  # how much labelled structure the frame shows; the preview keeps the best


class SimSensor(ABC):
    """A ray-cast sensor with its own frame, rate and topics."""

    frame_id: str

    def __init__(self, world: SimWorld, rate_hz: float, rng: np.random.Generator) -> None:
        self.world = world
        self.period_ns = round(1e9 / rate_hz)
        self.rng = rng
        self.seed_sequence = rng.bit_generator.seed_seq

    def begin_frame(self, index: int) -> None:
        """Draw frame ``index``'s noise from its own stream (this sensor's seed and the index),
        so a frame is the same whichever process renders it and in whatever order."""
        self.rng = np.random.default_rng(frame_seed(self.seed_sequence, index))

    @abstractmethod
    def connections(self) -> list[tuple[str, str]]:
        """The ``(topic, msgtype)`` pairs this sensor writes."""

    @abstractmethod
    def sees_its_world(self, world_T_sensor: np.ndarray) -> np.ndarray:
        """Mask of the poses ``world_T_sensor`` (N, 4, 4) from which this sensor sees the part
        of the world it works in (``render`` returns None from the others); from the ground
        truth only, so the mission plan skips those frames without a scene."""

    @abstractmethod
    def render(self, world_T_sensor: np.ndarray, stamp_ns: int) -> Rendered | None:
        """The frame seen from ``world_T_sensor`` (4x4), or None where the sensor sees nothing
        of its world."""

    @abstractmethod
    def write_preview(self, preview: Any, path: Path) -> None:
        """Write a PNG of a frame's ``preview`` payload to ``path``."""

    def serialize(self, msgtype: str, message: Any) -> bytes:
        """The CDR bytes (``slam.mission.typestore(2)``) of one of this sensor's messages."""
        return bytes(typestore(2).serialize_cdr(message, msgtype))


def frame_seed(seed: np.random.SeedSequence, *keys: int) -> np.random.SeedSequence:
    """The seed of item ``keys`` under ``seed`` (as ``seed.spawn`` would make, without
    spawning the ones before it)."""
    return np.random.SeedSequence(seed.entropy, spawn_key=(*seed.spawn_key, *map(int, keys)))


def label_cloud(
    points: np.ndarray, label: np.ndarray, instance: np.ndarray, stamp_ns: int, frame_id: str
) -> Any:
    """The label cloud of ``sim.sensors.labels``: x y z float32, class uint8, instance uint32."""
    record = np.zeros(
        len(points),
        dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("class", "u1"), ("instance", "<u4")],
    )
    record["x"], record["y"], record["z"] = points.T
    record["class"] = label
    record["instance"] = instance
    return array_to_pointcloud2(record, stamp_ns, frame_id)


def transform_points(transform: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Apply a 4x4 transform to points (N, 3)."""
    return rotate(points, transform[:3, :3]) + transform[:3, 3]
