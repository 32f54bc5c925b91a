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

The mission simulator instead plans every frame first (``schedule``: the ground-truth poses
are known before anything is rendered) and renders the plan with ``sim.sensors.frames``, in
worker processes, each frame ready for the recording (``frame``: faults applied, CDR bytes).
Frame ``k`` of a sensor draws its noise and faults from its own stream (``begin_frame``), so
the recording does not depend on which process rendered what.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from landmarks.types import LandmarkMap
from sim.faults import FrameFaults, restamped
from sim.layout import Seabed
from sim.sensors.base import Message, Rendered, SimSensor, frame_seed
from sim.sensors.camera import CameraSensor
from sim.sensors.labels import LABEL_TOPIC_PREFIX
from sim.sensors.lidar import LidarSensor
from sim.sensors.sonar import SonarSensor
from sim.sensors.stereo import StereoSensor
from sim.sensors.world import build_world, unmeshed_world
from slam.config import InfraslamConfig

FAULTS_KEY = 1  # frame k's faults are drawn from its sensor's stream at key (k, FAULTS_KEY)


@dataclass
class SensorStats:
    """Rendering statistics of one sensor."""

    calls: int = 0  # frames attempted (due by the schedule)
    frames: int = 0  # frames published
    seconds: float = 0.0  # wall time spent rendering
    cpu_seconds: float = 0.0  # CPU time of the rendering process spent on it

    @property
    def frames_per_second(self) -> float:
        """Published frames per second of rendering time."""
        return self.frames / self.seconds if self.seconds > 0 else 0.0


class FrameTask(NamedTuple):
    """One planned frame: sensor ``slot`` renders its frame ``index`` at ``stamp_ns``."""

    stamp_ns: int
    slot: int
    index: int
    world_T_body: np.ndarray


class PreviewJob(NamedTuple):
    """The preview PNG of sensor ``slot``: its best frame's ``payload``, drawn to ``path``."""

    slot: int
    payload: Any
    path: Path


@dataclass
class SensorFrame:
    """A rendered frame ready for the recording: its messages as CDR bytes, to be written
    ``copies`` times (0 dropped, 2 duplicated; ``sim.faults``)."""

    task: FrameTask
    copies: int
    records: list[tuple[str, bytes]]  # (topic, CDR-serialised message)
    interest: float
    preview: Any  # None unless the frame beat the best its renderer had produced
    seconds: float  # rendering time
    cpu_seconds: float  # CPU time of the rendering
    rendered: bool  # False where the sensor saw nothing of its world
    process: tuple[int, float]  # the rendering process: pid, its CPU seconds so far


@dataclass
class _Slot:
    sensor: SimSensor
    base_T_sensor: np.ndarray
    next_due_ns: int | None = None
    due: int = 0  # frames due so far: the index of the next one
    best: Rendered | None = None
    offered: float = -np.inf  # best interest this process has returned a preview for
    stats: SensorStats | None = None


class SensorSuite:
    """Stereo, sonar, LiDAR and camera over one ray-cast world built from the ground truth."""

    def __init__(
        self,
        gt_map: LandmarkMap,
        seabed: Seabed,
        cfg: InfraslamConfig,
        rng: np.random.Generator,
        meshes: bool = True,
    ) -> None:
        """``meshes`` False: a suite that plans frames, names topics, keeps statistics and
        previews but cannot render (its world has no meshes), for a caller whose frames other
        processes render with a full suite of the same inputs."""
        sensors_cfg = cfg.sim.sensors
        self.labels = sensors_cfg.labels
        self.faults = cfg.sim.faults
        self.worker_cpu: dict[int, float] = {}  # CPU seconds of each worker process that rendered
        self._slots: list[_Slot] = []
        if not sensors_cfg.enabled:
            return
        world_rng, stereo_rng, sonar_rng, lidar_rng, camera_rng = rng.spawn(5)
        self.world = (
            build_world(
                gt_map,
                seabed,
                cfg.sim.world,
                sensors_cfg.world,
                world_rng,
                sensors_cfg.raycast_threads,
            )
            if meshes
            else unmeshed_world(gt_map)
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

    def _due(self, slot: _Slot, stamp_ns: int) -> int | None:
        """The index of the frame ``slot`` is due to render at ``stamp_ns``, or None."""
        if slot.next_due_ns is not None and stamp_ns < slot.next_due_ns:
            return None
        period = slot.sensor.period_ns
        slot.next_due_ns = (
            stamp_ns + period if slot.next_due_ns is None else slot.next_due_ns + period
        )
        if slot.next_due_ns <= stamp_ns:  # the caller jumped ahead: resume from now
            slot.next_due_ns = stamp_ns + period
        slot.due += 1
        return slot.due - 1

    def _render(self, task: FrameTask) -> tuple[Rendered | None, float, float]:
        """Render one frame; returns it (label messages only when enabled), the seconds and
        the CPU seconds it took."""
        slot = self._slots[task.slot]
        slot.sensor.begin_frame(task.index)
        started, cpu_started = time.perf_counter(), time.process_time()
        rendered = slot.sensor.render(
            np.asarray(task.world_T_body) @ slot.base_T_sensor, int(task.stamp_ns)
        )
        seconds, cpu = time.perf_counter() - started, time.process_time() - cpu_started
        if rendered is not None and not self.labels:
            rendered.messages = [
                m for m in rendered.messages if not m[0].startswith(LABEL_TOPIC_PREFIX)
            ]
        return rendered, seconds, cpu

    def _account(self, slot: _Slot, rendered: bool, seconds: float, cpu: float) -> None:
        slot.stats.seconds += seconds
        slot.stats.cpu_seconds += cpu
        slot.stats.calls += 1
        slot.stats.frames += int(rendered)

    def _keep_preview(self, slot: _Slot, preview: Any, interest: float) -> None:
        if slot.best is None or interest > slot.best.interest:
            slot.best = Rendered([], preview, interest)

    def render(self, world_T_body: np.ndarray, stamp_ns: int) -> list[Message]:
        """Messages of every sensor due at ``stamp_ns`` that sees its world from this pose."""
        messages: list[Message] = []
        for index, slot in enumerate(self._slots):
            frame = self._due(slot, stamp_ns)
            if frame is None:
                continue
            rendered, seconds, cpu = self._render(FrameTask(stamp_ns, index, frame, world_T_body))
            self._account(slot, rendered is not None, seconds, cpu)
            if rendered is None:
                continue
            self._keep_preview(slot, rendered.preview, rendered.interest)
            messages.extend(rendered.messages)
        return messages

    def schedule(self, stamps_ns: np.ndarray, world_T_body: np.ndarray) -> list[FrameTask]:
        """Every frame due along a trajectory (stamps (N,), poses (N, 4, 4)) from where its
        sensor sees its world, in time order (sensors in suite order at equal stamps). The
        frames skipped (a LiDAR outside the sewer, a camera away from the nets) keep their
        indices, so the others are the same frames as when every due frame is rendered."""
        due = []
        for stamp, pose in zip(np.asarray(stamps_ns).tolist(), world_T_body, strict=True):
            for index, slot in enumerate(self._slots):
                frame = self._due(slot, stamp)
                if frame is not None:
                    due.append(FrameTask(stamp, index, frame, pose))
        seen = np.zeros(len(due), bool)
        for index, slot in enumerate(self._slots):
            rows = [row for row, task in enumerate(due) if task.slot == index]
            if rows:
                world_T_sensor = np.stack([due[row].world_T_body for row in rows])
                seen[rows] = slot.sensor.sees_its_world(world_T_sensor @ slot.base_T_sensor)
        return [task for task, keep in zip(due, seen, strict=True) if keep]

    def frame(self, task: FrameTask) -> SensorFrame:
        """Render a planned frame and make it ready for the recording: frame faults (drop,
        duplicate, header-stamp jitter) drawn from the frame's own stream, messages
        serialised. One frame (a cloud and its labels, an image and its camera info) is
        dropped, duplicated or re-stamped as a whole."""
        slot = self._slots[task.slot]
        rendered, seconds, cpu = self._render(task)
        if rendered is None:
            return SensorFrame(
                task, 0, [], 0.0, None, seconds, cpu, False, (os.getpid(), time.process_time())
            )
        faults_rng = np.random.default_rng(
            frame_seed(slot.sensor.seed_sequence, task.index, FAULTS_KEY)
        )
        faults = FrameFaults(self.faults, faults_rng)
        stamp = faults.stamp(task.stamp_ns)
        copies = faults.copies()
        messages = rendered.messages
        if stamp != task.stamp_ns:
            messages = [(topic, msgtype, restamped(m, stamp)) for topic, msgtype, m in messages]
        serialize = slot.sensor.serialize
        records = [(topic, serialize(msgtype, m)) for topic, msgtype, m in messages]
        preview = None
        if rendered.interest > slot.offered:  # see ``absorb``
            slot.offered = rendered.interest
            preview = rendered.preview
        return SensorFrame(
            task,
            copies,
            records,
            rendered.interest,
            preview,
            seconds,
            cpu,
            True,
            (os.getpid(), time.process_time()),
        )

    def absorb(self, frame: SensorFrame) -> SensorFrame:
        """Account a rendered frame (made by this suite or by a copy of it in another process),
        in plan order; returns it. A renderer returns a preview only when it beats its own best
        so far and each renderer sees its frames in plan order, so the first of the most
        interesting frames always arrives with its preview, whatever the schedule."""
        slot = self._slots[frame.task.slot]
        self._account(slot, frame.rendered, frame.seconds, frame.cpu_seconds)
        self.account_process(frame.process)
        if frame.preview is not None:
            self._keep_preview(slot, frame.preview, frame.interest)
        return frame

    def account_process(self, process: tuple[int, float]) -> None:
        """Note the CPU seconds so far of the process ``(pid, seconds)`` that did work for
        this suite (``worker_cpu``; this process is not counted)."""
        pid, cpu = process
        if pid != os.getpid():
            self.worker_cpu[pid] = max(self.worker_cpu.get(pid, 0.0), cpu)

    def stats(self) -> dict[str, SensorStats]:
        """Per-sensor rendering statistics (keyed by frame id)."""
        return {slot.sensor.frame_id: slot.stats for slot in self._slots}

    def preview_jobs(self, out_dir: Path) -> list[PreviewJob]:
        """The ``preview_<sensor>.png`` in ``out_dir`` of the most telling frame of each
        sensor that rendered."""
        out_dir = Path(out_dir)
        return [
            PreviewJob(index, slot.best.preview, out_dir / f"preview_{slot.sensor.frame_id}.png")
            for index, slot in enumerate(self._slots)
            if slot.best is not None
        ]

    def write_preview(self, job: PreviewJob) -> Path:
        """Write one preview PNG (this suite or a copy of it in another process); returns its
        path."""
        self._slots[job.slot].sensor.write_preview(job.payload, job.path)
        return job.path

    def previews(self, out_dir: Path) -> list[Path]:
        """Write every preview of :meth:`preview_jobs`; returns the paths written."""
        return [self.write_preview(job) for job in self.preview_jobs(out_dir)]
