"""The sensor suite the mission simulator drives: one world scene, four sensors, their rates.

Usage (the mission loop calls ``render`` at every trajectory sample; each sensor keeps its own
schedule and renders only where its world is)::

    suite = SensorSuite(world.map, world.seabed, cfg, stream(cfg.seed, "sensors"))
    for topic, msgtype in suite.connections():
        writer.add_topic(topic, msgtype)
    for stamp_ns, world_T_body in trajectory:
        for topic, msgtype, message in suite.render(world_T_body, stamp_ns):
            writer.write(topic, stamp_ns, message)
    suite.previews(out_dir)
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from landmarks.types import LandmarkMap
from sim.layout import Seabed
from sim.sensors.base import Message, Rendered, SimSensor
from sim.sensors.camera import CameraSensor
from sim.sensors.labels import LABEL_TOPIC_PREFIX
from sim.sensors.lidar import LidarSensor
from sim.sensors.sonar import SonarSensor
from sim.sensors.stereo import StereoSensor
from sim.sensors.world import build_world
from slam.config import InfraslamConfig


@dataclass
class SensorStats:
    """Rendering statistics of one sensor."""

    calls: int = 0  # frames attempted (due by the schedule)
    frames: int = 0  # frames published
    seconds: float = 0.0  # wall time spent rendering

    @property
    def frames_per_second(self) -> float:
        """Published frames per second of rendering time."""
        return self.frames / self.seconds if self.seconds > 0 else 0.0


@dataclass
class _Slot:
    sensor: SimSensor
    base_T_sensor: np.ndarray
    next_due_ns: int | None = None
    best: Rendered | None = None
    stats: SensorStats | None = None


class SensorSuite:
    """Stereo, sonar, LiDAR and camera over one ray-cast world built from the ground truth."""

    def __init__(
        self, gt_map: LandmarkMap, seabed: Seabed, cfg: InfraslamConfig, rng: np.random.Generator
    ) -> None:
        sensors_cfg = cfg.sim.sensors
        self.labels = sensors_cfg.labels
        self._slots: list[_Slot] = []
        if not sensors_cfg.enabled:
            return
        world_rng, stereo_rng, sonar_rng, lidar_rng, camera_rng = rng.spawn(5)
        self.world = build_world(
            gt_map, seabed, cfg.sim.world, sensors_cfg.world, world_rng, sensors_cfg.raycast_threads
        )
        topics = cfg.mission.topics
        candidates: list[tuple[str, SimSensor]] = []
        if sensors_cfg.stereo.enabled and topics.stereo_cloud:
            candidates.append(
                (
                    "stereo",
                    StereoSensor(
                        self.world,
                        sensors_cfg.stereo,
                        sensors_cfg.water,
                        topics.stereo_cloud,
                        stereo_rng,
                    ),
                )
            )
        if sensors_cfg.sonar.enabled and topics.sonar_image:
            candidates.append(
                ("sonar", SonarSensor(self.world, sensors_cfg.sonar, topics.sonar_image, sonar_rng))
            )
        if sensors_cfg.lidar.enabled and topics.lidar_cloud:
            candidates.append(
                ("lidar", LidarSensor(self.world, sensors_cfg.lidar, topics.lidar_cloud, lidar_rng))
            )
        if sensors_cfg.camera.enabled and topics.camera_image and topics.camera_info:
            candidates.append(
                (
                    "camera",
                    CameraSensor(
                        self.world,
                        sensors_cfg.camera,
                        sensors_cfg.water,
                        cfg.sim.world,
                        (topics.camera_image, topics.camera_info),
                        camera_rng,
                    ),
                )
            )
        for frame, sensor in candidates:
            self._slots.append(_Slot(sensor, cfg.rig.base_T(frame), stats=SensorStats()))

    def connections(self) -> list[tuple[str, str]]:
        """Every ``(topic, msgtype)`` the suite may write (labels included when enabled)."""
        pairs = [pair for slot in self._slots for pair in slot.sensor.connections()]
        return [pair for pair in pairs if self.labels or not pair[0].startswith(LABEL_TOPIC_PREFIX)]

    def render(self, world_T_body: np.ndarray, stamp_ns: int) -> list[Message]:
        """Messages of every sensor due at ``stamp_ns`` that sees its world from this pose."""
        messages: list[Message] = []
        for slot in self._slots:
            if slot.next_due_ns is not None and stamp_ns < slot.next_due_ns:
                continue
            period = slot.sensor.period_ns
            slot.next_due_ns = (
                stamp_ns + period if slot.next_due_ns is None else slot.next_due_ns + period
            )
            if slot.next_due_ns <= stamp_ns:  # the caller jumped ahead: resume from now
                slot.next_due_ns = stamp_ns + period
            started = time.perf_counter()
            rendered = slot.sensor.render(
                np.asarray(world_T_body) @ slot.base_T_sensor, int(stamp_ns)
            )
            slot.stats.seconds += time.perf_counter() - started
            slot.stats.calls += 1
            if rendered is None:
                continue
            slot.stats.frames += 1
            if slot.best is None or rendered.interest > slot.best.interest:
                slot.best = Rendered([], rendered.preview, rendered.interest)
            messages.extend(
                m
                for m in rendered.messages
                if self.labels or not m[0].startswith(LABEL_TOPIC_PREFIX)
            )
        return messages

    def stats(self) -> dict[str, SensorStats]:
        """Per-sensor rendering statistics (keyed by frame id)."""
        return {slot.sensor.frame_id: slot.stats for slot in self._slots}

    def previews(self, out_dir: Path) -> list[Path]:
        """Write ``preview_<sensor>.png`` of the most telling frame of each sensor that
        rendered; returns the paths written."""
        out_dir = Path(out_dir)
        written = []
        for slot in self._slots:
            if slot.best is None:
                continue
            path = out_dir / f"preview_{slot.sensor.frame_id}.png"
            slot.sensor.write_preview(slot.best.preview, path)
            written.append(path)
        return written
