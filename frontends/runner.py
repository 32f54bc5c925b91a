"""Run the sensor frontends over a mission (``--frontends sensors``).

``select_frontends`` is the registry: every sensor stream of ``config.mission.topics`` whose
topic is in the recording gets its :class:`~frontends.base.MessageFrontend`, or one line
saying why it is skipped (no frontend yet, another message type, disabled in the config).

:class:`FrontendRunner` calls them frame by frame, in this process or in worker processes
(``config.frontends.runner.workers``), and gives the results back in the order the frames
were handed in, whatever order the workers finish in, so a run is the same with any number of
workers. A frame whose frontend raises is counted, warned about once per topic, and gives no
observations; the run goes on.
"""

from __future__ import annotations

import logging
import multiprocessing
import sys
import time
from collections import deque
from collections.abc import Callable, Iterable, Iterator, Sequence
from concurrent.futures import Future, ProcessPoolExecutor
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, TypeVar

import numpy as np

from frontends.base import MessageFrontend, NavigationContext
from frontends.config import SonarConfig, StereoConfig
from frontends.observations import LandmarkObservation
from frontends.pointcloud_io import cloud_from_pointcloud2
from frontends.sonar import SONAR_MESSAGE_TYPES, SonarFrontend, fan_from_message
from frontends.stereo import StereoFrontend
from slam.config import InfraslamConfig
from slam.mission import Mission, TopicInfo, stamp_to_ns

logger = logging.getLogger(__name__)

POINTCLOUD2 = "sensor_msgs/msg/PointCloud2"
IMAGE = "sensor_msgs/msg/Image"

T = TypeVar("T")


class StereoMessageFrontend:
    """:class:`~frontends.stereo.StereoFrontend` on ``sensor_msgs/PointCloud2`` messages."""

    frame_id = "stereo"

    def __init__(self, cfg: StereoConfig) -> None:
        self.frontend = StereoFrontend(cfg)

    def process_message(
        self, message: Any, msgtype: str, navigation: NavigationContext
    ) -> list[LandmarkObservation]:
        """Pipe and point observations of one cloud, in the rig's ``stereo`` frame (whatever
        the header's frame name: the extrinsics come from ``config.rig.base_T_stereo``)."""
        cloud = cloud_from_pointcloud2(message)
        return self.frontend.process(replace(cloud, frame_id=self.frame_id))


class SonarMessageFrontend:
    """:class:`~frontends.sonar.SonarFrontend` on ProjectedSonarImage (or polar Image)
    messages, levelled with the AHRS roll and pitch of the frame."""

    frame_id = "sonar"

    def __init__(self, cfg: SonarConfig, base_T_sonar: np.ndarray) -> None:
        self.frontend = SonarFrontend(cfg, base_T_sonar)

    def process_message(
        self, message: Any, msgtype: str, navigation: NavigationContext
    ) -> list[LandmarkObservation]:
        """Pipe observations of one fan, in the rig's ``sonar`` frame; none when the DVL says
        the sonar is at or below the seabed (in a pipe, on the bottom): no flat seabed to
        project onto, which is the vehicle's situation, not a broken frame."""
        fan, full_scale = fan_from_message(message, self.frontend.cfg, msgtype)
        if not self.frontend.above_seabed(
            navigation.altitude_m, navigation.roll_rad, navigation.pitch_rad
        ):
            return []
        detection = self.frontend.detect(
            fan,
            stamp_to_ns(message.header.stamp),
            full_scale,
            navigation.altitude_m,
            navigation.roll_rad,
            navigation.pitch_rad,
            self.frame_id,
        )
        return list(detection.observations)


def _stereo(config: InfraslamConfig) -> MessageFrontend:
    return StereoMessageFrontend(config.frontends.stereo)


def _sonar(config: InfraslamConfig) -> MessageFrontend:
    return SonarMessageFrontend(config.frontends.sonar, config.rig.base_T("sonar"))


@dataclass(frozen=True)
class SensorStream:
    """A sensor stream of ``mission.topics``: the config section (``frontends.<sensor>``,
    ``rig.base_T_<sensor>``), the topic field, the message types its frontend takes, and the
    frontend's builder (``None``: no frontend exists for it yet)."""

    sensor: str
    topic_field: str
    msgtypes: tuple[str, ...]
    build: Callable[[InfraslamConfig], MessageFrontend] | None


REGISTRY: tuple[SensorStream, ...] = (
    SensorStream("stereo", "stereo_cloud", (POINTCLOUD2,), _stereo),
    SensorStream("sonar", "sonar_image", SONAR_MESSAGE_TYPES, _sonar),
    SensorStream("lidar", "lidar_cloud", (POINTCLOUD2,), None),
    SensorStream("camera", "camera_image", (IMAGE,), None),
)


@dataclass(frozen=True)
class Selection:
    """The frontends a mission gets: ``streams`` maps a topic to its stream; ``skipped`` has one
    line for each sensor topic of the recording that gets none, saying why."""

    streams: dict[str, SensorStream]
    skipped: list[str]

    def build(self, config: InfraslamConfig) -> dict[str, MessageFrontend]:
        """The frontend of every selected topic."""
        return {topic: stream.build(config) for topic, stream in self.streams.items()}


def select_frontends(config: InfraslamConfig, topics: Sequence[TopicInfo]) -> Selection:
    """The registry applied to a recording's topics (see the module docstring)."""
    types = {info.name: info.msgtype for info in topics}
    streams: dict[str, SensorStream] = {}
    skipped: list[str] = []
    for stream in REGISTRY:
        topic = getattr(config.mission.topics, stream.topic_field)
        if topic not in types:
            continue
        what = f"{topic} ({types[topic]})"
        if stream.build is None:
            skipped.append(f"skipping {what}: there is no {stream.sensor} frontend yet")
        elif types[topic] not in stream.msgtypes:
            expected = " or ".join(stream.msgtypes)
            skipped.append(
                f"skipping {what}: the {stream.sensor} frontend takes {expected} "
                f"(mission.topics.{stream.topic_field})"
            )
        elif not getattr(config.frontends, stream.sensor).enabled:
            skipped.append(f"skipping {what}: frontends.{stream.sensor}.enabled is false")
        else:
            streams[topic] = stream
    return Selection(streams, skipped)


@dataclass(frozen=True)
class SensorFrame:
    """One decoded sensor message to run its topic's frontend on."""

    topic: str
    msgtype: str
    stamp_ns: int
    message: Any
    navigation: NavigationContext


@dataclass(frozen=True)
class FrameResult:
    """A frame's observations, the frontend's error (``None`` when it worked) and its CPU
    seconds."""

    observations: list[LandmarkObservation]
    error: str | None
    cpu_s: float


def run_frame(
    frontend: MessageFrontend, message: Any, msgtype: str, navigation: NavigationContext
) -> FrameResult:
    """One frontend call; an exception becomes the result's ``error``."""
    start = time.process_time()
    try:
        observations = frontend.process_message(message, msgtype, navigation)
    except Exception as error:  # any frontend failure costs one frame, never the mission
        first_line = (str(error).strip().splitlines() or [""])[0]
        return FrameResult([], f"{type(error).__name__}: {first_line}", time.process_time() - start)
    return FrameResult(observations, None, time.process_time() - start)


@dataclass
class TopicStats:
    """What the frontend of one topic did over a run."""

    frames: int = 0
    failed: int = 0
    observations: int = 0
    cpu_s: float = 0.0
    first_error: str | None = None

    def to_json(self) -> dict[str, Any]:
        """A JSON-ready dict (CPU seconds total and per frame)."""
        return {
            "frames": self.frames,
            "failed": self.failed,
            "observations": self.observations,
            "cpu_s": self.cpu_s,
            "cpu_ms_per_frame": 1e3 * self.cpu_s / self.frames if self.frames else None,
            "first_error": self.first_error,
        }


@dataclass
class FrontendStats:
    """Per-topic :class:`TopicStats` of a run and the skipped topics."""

    topics: dict[str, TopicStats] = field(default_factory=dict)
    skipped: list[str] = field(default_factory=list)

    def to_json(self) -> dict[str, Any]:
        """A JSON-ready dict for ``metrics.json``."""
        return {
            "topics": {topic: stats.to_json() for topic, stats in self.topics.items()},
            "skipped": list(self.skipped),
        }


# --------------------------------------------------------------------- worker processes

_worker_state: tuple[Any, dict[str, MessageFrontend]] | None = None  # typestore, frontends


def _start_worker(config: InfraslamConfig, mission_path: Path, selection: Selection) -> None:
    global _worker_state
    _worker_state = (Mission(mission_path).typestore, selection.build(config))
    # One thread a worker: the workers are the parallelism, and with its threads open3d gave
    # the same stereo frame slightly different observations from one run to the next.
    import open3d as o3d

    o3d.utility.set_max_threads(1)
    if "torch" in sys.modules:  # the learned sonar detector
        sys.modules["torch"].set_num_threads(1)


def _frame_in_worker(
    topic: str, msgtype: str, data: bytes, navigation: NavigationContext
) -> FrameResult:
    # Messages travel as CDR: rosbags' generated message classes do not survive pickling into
    # another process.
    store, frontends = _worker_state
    return run_frame(frontends[topic], store.deserialize_cdr(data, msgtype), msgtype, navigation)


def _context() -> multiprocessing.context.BaseContext:
    # Workers fork from a fresh server process that has imported the frontends once: cheaper
    # than importing open3d and scipy in each, and safe whatever threads this process runs.
    if "forkserver" not in multiprocessing.get_all_start_methods():
        return multiprocessing.get_context("spawn")
    context = multiprocessing.get_context("forkserver")
    context.set_forkserver_preload(["frontends.runner"])
    return context


class FrontendRunner:
    """The selected frontends over a mission's sensor frames (use as a context manager).

    ``workers`` 0 runs them in this process; otherwise that many worker processes do, at most
    ``frames_ahead_per_worker`` frames each ahead of the one being handed back.
    """

    def __init__(
        self, config: InfraslamConfig, mission: Mission, selection: Selection, stats: FrontendStats
    ) -> None:
        self.config = config
        self.mission = mission
        self.selection = selection
        self.stats = stats
        stats.skipped.extend(selection.skipped)
        for topic in selection.streams:
            stats.topics.setdefault(topic, TopicStats())
        runner = config.frontends.runner
        self.workers = runner.workers
        self.limit = max(1, runner.workers * runner.frames_ahead_per_worker)
        self._frontends: dict[str, MessageFrontend] = {}
        self._pool: ProcessPoolExecutor | None = None

    def __enter__(self) -> FrontendRunner:
        if self.workers == 0:
            self._frontends = self.selection.build(self.config)
        else:
            self._pool = ProcessPoolExecutor(
                self.workers,
                mp_context=_context(),
                initializer=_start_worker,
                initargs=(self.config, self.mission.path, self.selection),
            )
        return self

    def __exit__(self, *exc: object) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None

    def submit(self, frame: SensorFrame) -> Future[FrameResult]:
        """Start one frame (in this process: run it now)."""
        if self._pool is None:
            future: Future[FrameResult] = Future()
            frontend = self._frontends[frame.topic]
            future.set_result(run_frame(frontend, frame.message, frame.msgtype, frame.navigation))
            return future
        data = bytes(self.mission.typestore.serialize_cdr(frame.message, frame.msgtype))
        return self._pool.submit(
            _frame_in_worker, frame.topic, frame.msgtype, data, frame.navigation
        )

    def ordered(
        self, items: Iterable[SensorFrame | T]
    ) -> Iterator[tuple[SensorFrame, FrameResult] | T]:
        """``items`` in their order, each :class:`SensorFrame` replaced by ``(frame, result)``
        and everything else passed through; frames run ahead, up to the limit."""
        queue: deque[tuple[SensorFrame | None, Any]] = deque()
        in_flight = 0
        for item in items:
            if isinstance(item, SensorFrame):
                queue.append((item, self.submit(item)))
                in_flight += 1
            else:
                queue.append((None, item))
            while queue and (queue[0][0] is None or queue[0][1].done() or in_flight > self.limit):
                frame, value = queue.popleft()
                if frame is None:
                    yield value
                else:
                    in_flight -= 1
                    yield frame, self._account(frame, value.result())
        for frame, value in queue:
            yield value if frame is None else (frame, self._account(frame, value.result()))

    def _account(self, frame: SensorFrame, result: FrameResult) -> FrameResult:
        stats = self.stats.topics[frame.topic]
        stats.frames += 1
        stats.cpu_s += result.cpu_s
        stats.observations += len(result.observations)
        if result.error is not None:
            stats.failed += 1
            if stats.first_error is None:
                stats.first_error = f"{frame.stamp_ns} ns: {result.error}"
                logger.warning(
                    "%s: the frontend failed on the frame at %d ns (%s); such frames are "
                    "counted in metrics.json (frontends) and skipped",
                    frame.topic,
                    frame.stamp_ns,
                    result.error,
                )
        return result
