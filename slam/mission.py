"""Mission recordings: read ROS1 ``.bag``, ROS2 ``.db3`` folders and ``.mcap``; write ROS2 MCAP.

One home for recording I/O. Reading goes through rosbags' ``AnyReader`` with an explicit
typestore (ROS1 Noetic for ``.bag``, ROS2 Humble otherwise) extended with the
``marine_acoustic_msgs`` definitions shipped in ``slam/msgs/``, so bags that do not embed
their message definitions (ROS2 sqlite3, MCAP without schemas) still decode.

Every failure is a :class:`MissionError` whose message names the file, the topic and what was
expected.
"""

from __future__ import annotations

import os
import queue
import shutil
import tempfile
import threading
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass
from functools import cache, partial
from pathlib import Path
from typing import Any

import numpy as np
from rosbags.highlevel import AnyReader, AnyReaderError
from rosbags.rosbag2 import CompressionFormat, CompressionMode, StoragePlugin, Writer
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from rosbags.typesys.store import Typestore
from scipy.spatial.transform import Rotation

from eval.trajectory import Trajectory

try:  # the zstd rosbags compresses with: the standard library's from Python 3.14
    from compression import zstd
except ImportError:
    from backports import zstd

MSG_DIR = Path(__file__).with_name("msgs")
WRITE_QUEUE_MESSAGES = 64  # messages MissionWriter holds for its writer thread at most
# zstd level of MissionWriter's chunks. rosbags uses zstd's default, 3; on a simulated mission
# level 1 takes half the CPU (3.2 s instead of 7 s for the default mission's 1.1 GB) for a
# file 6 % larger: noisy clouds and sonar images gain little from the slower levels.
WRITE_ZSTD_LEVEL = 1
ROS1_SUFFIXES = (".bag",)


class MissionError(ValueError):
    """A recording that cannot be read as asked; the message names file, topic and expectation."""


def _shipped_message_definitions() -> dict[str, Any]:
    types: dict[str, Any] = {}
    for msg_file in sorted(MSG_DIR.glob("*/msg/*.msg")):
        name = f"{msg_file.parents[1].name}/msg/{msg_file.stem}"
        types.update(get_types_from_msg(msg_file.read_text(), name))
    return types


@cache
def typestore(ros_version: int = 2) -> Typestore:
    """The typestore for ROS 1 (Noetic) or ROS 2 (Humble), with the shipped definitions added."""
    store = get_typestore(Stores.ROS1_NOETIC if ros_version == 1 else Stores.ROS2_HUMBLE)
    store.register(_shipped_message_definitions())
    return store


def _ros_version_of(path: Path) -> int:
    return 1 if path.suffix in ROS1_SUFFIXES else 2


@dataclass(frozen=True)
class TopicInfo:
    """One topic of a recording."""

    name: str
    msgtype: str
    count: int
    first_ns: int | None
    last_ns: int | None

    @property
    def rate_hz(self) -> float:
        """Mean message rate over the topic's own time span (0 for fewer than two messages)."""
        if (
            self.count < 2
            or self.first_ns is None
            or self.last_ns is None
            or self.last_ns <= self.first_ns
        ):
            return 0.0
        return (self.count - 1) / ((self.last_ns - self.first_ns) * 1e-9)


@dataclass(frozen=True)
class StampedMessage:
    """A decoded message: topic, type, log time (ns) and the message object."""

    topic: str
    msgtype: str
    log_time_ns: int
    message: Any


class Mission:
    """An open recording. Use as a context manager: ``with Mission(path) as mission: ...``."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        if not self.path.exists():
            raise MissionError(
                f"{self.path}: no such file or folder (expected a .bag, .mcap or ROS2 bag folder)"
            )
        self.typestore = typestore(_ros_version_of(self.path))
        self._reader: AnyReader | None = None

    def __enter__(self) -> Mission:
        try:
            self._reader = AnyReader([self.path], default_typestore=self.typestore)
            self._reader.open()
        except (AnyReaderError, OSError, ValueError, KeyError, EOFError) as error:
            raise MissionError(f"{self.path}: cannot open recording ({_short(error)})") from None
        if not self._reader.connections:
            self._reader.close()
            raise MissionError(f"{self.path}: recording has no topics (empty bag?)")
        return self

    def __exit__(self, *exc: object) -> None:
        if self._reader is not None:
            self._reader.close()
            self._reader = None

    @property
    def reader(self) -> AnyReader:
        """The underlying rosbags reader (only while open)."""
        if self._reader is None:
            raise RuntimeError("Mission is not open: use it as a context manager")
        return self._reader

    def topics(self) -> list[TopicInfo]:
        """Every topic with its type, count and first/last log time (one pass over the index)."""
        first: dict[str, int] = {}
        last: dict[str, int] = {}
        counts: dict[str, int] = {}
        try:
            for connection, timestamp, _ in self.reader.messages():
                topic = connection.topic
                counts[topic] = counts.get(topic, 0) + 1
                first.setdefault(topic, timestamp)
                last[topic] = timestamp
        except Exception as error:  # rosbags raises several types for a damaged file
            raise MissionError(
                f"{self.path}: recording is damaged or truncated ({_short(error)})"
            ) from None
        types: dict[str, str] = {}
        for connection in self.reader.connections:
            types.setdefault(connection.topic, connection.msgtype)
        return [
            TopicInfo(name, types[name], counts.get(name, 0), first.get(name), last.get(name))
            for name in sorted(types)
        ]

    def topic_type(self, topic: str) -> str:
        """The message type of ``topic``; MissionError naming the available topics if absent."""
        for connection in self.reader.connections:
            if connection.topic == topic:
                return connection.msgtype
        available = sorted({c.topic for c in self.reader.connections})
        raise MissionError(f"{self.path}: topic {topic!r} not found; topics are {available}")

    def has_topic(self, topic: str) -> bool:
        """Whether the recording has ``topic``."""
        return bool(topic) and any(c.topic == topic for c in self.reader.connections)

    def messages(
        self,
        topics: Iterable[str],
        expected_types: dict[str, Sequence[str]] | None = None,
        start_ns: int | None = None,
        stop_ns: int | None = None,
    ) -> Iterator[StampedMessage]:
        """Decoded messages of ``topics`` in log-time order.

        ``expected_types`` maps a topic to the message types accepted for it; a topic of
        another type is refused before any message is read.
        """
        for connection, timestamp, raw in self._raw(topics, expected_types, start_ns, stop_ns):
            yield self._decode(connection, timestamp, raw)

    def nth_message(
        self, topic: str, expected_types: Sequence[str], index: int, config_field: str
    ) -> StampedMessage:
        """The ``index``-th message (0-based) of ``topic``, decoding only that one;
        MissionError naming the topic, the config field that chose it and the available topics
        when it is absent, or the count when it has fewer messages."""
        if not self.has_topic(topic):
            available = sorted({c.topic for c in self.reader.connections})
            raise MissionError(
                f"{self.path}: no topic {topic!r} ({config_field}); topics are {available}"
            )
        count = 0
        for connection, timestamp, raw in self._raw([topic], {topic: expected_types}):
            if count == index:
                return self._decode(connection, timestamp, raw)
            count += 1
        raise MissionError(
            f"{self.path}: topic {topic!r} has {count} messages, asked for index {index}"
        )

    def _raw(
        self,
        topics: Iterable[str],
        expected_types: dict[str, Sequence[str]] | None = None,
        start_ns: int | None = None,
        stop_ns: int | None = None,
    ) -> Iterator[tuple[Any, int, bytes]]:
        """``(connection, log time ns, serialised message)`` of ``topics`` in log-time order,
        after refusing a topic whose type ``expected_types`` does not accept."""
        topics = list(topics)
        for topic in topics:
            msgtype = self.topic_type(topic)
            allowed = (expected_types or {}).get(topic)
            if allowed and msgtype not in allowed:
                raise MissionError(
                    f"{self.path}: topic {topic!r} has type {msgtype}, "
                    f"expected {' or '.join(allowed)}"
                )
        connections = [c for c in self.reader.connections if c.topic in topics]
        iterator = self.reader.messages(connections=connections, start=start_ns, stop=stop_ns)
        while True:
            try:
                item = next(iterator)
            except StopIteration:
                return
            except Exception as error:
                raise MissionError(
                    f"{self.path}: recording is damaged or truncated ({_short(error)})"
                ) from None
            yield item

    def _decode(self, connection: Any, timestamp: int, raw: bytes) -> StampedMessage:
        """One serialised message decoded; MissionError naming its type, topic and time."""
        try:
            message = self.reader.deserialize(raw, connection.msgtype)
        except Exception as error:
            raise MissionError(
                f"{self.path}: cannot decode a {connection.msgtype} message "
                f"on {connection.topic!r} "
                f"at {timestamp} ns ({_short(error)})"
            ) from None
        return StampedMessage(connection.topic, connection.msgtype, timestamp, message)


def _short(error: BaseException) -> str:
    text = str(error).strip().splitlines()
    return f"{type(error).__name__}: {text[0]}" if text else type(error).__name__


def mission_info(path: str | Path) -> dict[str, Any]:
    """Summary of a recording: ``{"path", "start_ns", "end_ns", "topics": [{"name", "type",
    "count", "rate_hz"}]}`` plus ``suggested_topics`` (a topic mapping for the config).

    ``start_ns`` / ``end_ns`` are the first and last message log times.
    """
    with Mission(path) as mission:
        topics = mission.topics()
    stamps = [t.first_ns for t in topics if t.first_ns is not None]
    ends = [t.last_ns for t in topics if t.last_ns is not None]
    if not stamps:
        raise MissionError(f"{path}: recording has topics but no messages (empty bag?)")
    return {
        "path": str(path),
        "start_ns": int(min(stamps)),
        "end_ns": int(max(ends)),
        "topics": [
            {"name": t.name, "type": t.msgtype, "count": t.count, "rate_hz": round(t.rate_hz, 3)}
            for t in topics
        ],
        "suggested_topics": suggest_topics(topics),
    }


# Which config topic (mission.topics.<key>) a message type can fill, best first.
_TOPIC_ROLES: dict[str, tuple[str, ...]] = {
    "odometry": ("nav_msgs/msg/Odometry",),
    "imu": ("sensor_msgs/msg/Imu",),
    "depth": ("geometry_msgs/msg/PoseWithCovarianceStamped", "sensor_msgs/msg/FluidPressure"),
    "sonar_image": ("marine_acoustic_msgs/msg/ProjectedSonarImage",),
    "stereo_cloud": ("sensor_msgs/msg/PointCloud2",),
    "lidar_cloud": ("sensor_msgs/msg/PointCloud2",),
    "camera_image": ("sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage"),
    "camera_info": ("sensor_msgs/msg/CameraInfo",),
}
_ROLE_HINTS: dict[str, tuple[str, ...]] = {
    "odometry": ("odom", "nav", "dr", "dead"),
    "stereo_cloud": ("stereo", "points2", "disparity"),
    "lidar_cloud": ("lidar", "velodyne", "ouster", "scan"),
    "camera_image": ("image", "camera"),
    "depth": ("depth", "pressure"),
}


# Roles whose message type alone says too little (a PointCloud2 or a PoseWithCovarianceStamped
# can be many things): suggested only when the topic name agrees.
_HINT_REQUIRED = ("stereo_cloud", "lidar_cloud", "depth")


def suggest_topics(topics: Sequence[TopicInfo]) -> dict[str, str]:
    """A topic mapping (``mission.topics`` keys) guessed from types and names; ground-truth
    and label topics are never suggested as sensor inputs."""
    suggestion: dict[str, str] = {}
    usable = [t for t in topics if "/sim/" not in t.name and "ground_truth" not in t.name]
    for role, types in _TOPIC_ROLES.items():
        candidates = [t for t in usable if t.msgtype in types and t.name not in suggestion.values()]
        hints = _ROLE_HINTS.get(role, ())
        hinted = [t for t in candidates if any(h in t.name.lower() for h in hints)]
        pick = hinted or ([] if role in _HINT_REQUIRED else candidates)
        if pick:
            suggestion[role] = max(pick, key=lambda t: t.count).name
    return suggestion


class MissionWriter:
    """Write a ROS2 MCAP file through rosbags, its chunks zstd-compressed.

    rosbags writes a bag folder (metadata.yaml + .mcap); the single ``.mcap`` inside is moved
    to ``path`` when the writer closes without error, so a crash never leaves a half-written
    file under the final name. Chunk compression is MCAP's own (``CompressionMode.STORAGE``:
    each chunk zstd-compressed, messages stored plain), which rosbags and the ``mcap`` library
    read directly; simulated missions shrink to about half (label images and masks to a few
    percent, noisy sonar images and clouds much less). The records are built and compressed
    by a writer thread, in the order written (zstd releases the GIL: the caller goes on
    making messages meanwhile); ``write`` serialises in the caller's thread, so a bad message
    fails there, and an error of the writer thread is raised by the next call. Usage::

        with MissionWriter(out / "mission.mcap") as writer:
            writer.add_topic("/nav/odometry", "nav_msgs/msg/Odometry")
            writer.write("/nav/odometry", stamp_ns, message)
    """

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        if self.path.suffix != ".mcap":
            raise MissionError(f"{self.path}: MissionWriter writes .mcap files")
        self.typestore = typestore(2)
        self._tmp_root = Path(tempfile.mkdtemp(prefix=".mission-", dir=self._parent()))
        try:
            self._writer = Writer(
                self._tmp_root / "bag", version=9, storage_plugin=StoragePlugin.MCAP
            )
            self._writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
        except BaseException:
            self._remove_tmp()
            raise
        self._connections: dict[str, Any] = {}
        # Messages on their way to the writer thread: a bounded queue (simulated messages are
        # at most about 1 MB each).
        self._queue: queue.Queue = queue.Queue(maxsize=WRITE_QUEUE_MESSAGES)
        self._thread: threading.Thread | None = None
        self._error: BaseException | None = None

    def _parent(self) -> Path:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        return self.path.parent

    def _remove_tmp(self) -> None:
        shutil.rmtree(self._tmp_root, ignore_errors=True)

    def __enter__(self) -> MissionWriter:
        try:
            self._writer.open()
        except BaseException:  # ``__exit__`` is not called: the bag folder goes here
            self._remove_tmp()
            raise
        # rosbags' MCAP storage compresses each chunk with its ``compressor``, at zstd's
        # default level (rosbags has no setting for it).
        self._writer.storage.compressor = partial(zstd.compress, level=WRITE_ZSTD_LEVEL)
        self._thread = threading.Thread(target=self._drain, name="mission-writer", daemon=True)
        self._thread.start()
        return self

    def _drain(self) -> None:
        """The writer thread: write queued messages until the ``None`` that ends them; after
        an error only take them off the queue (the caller raises it)."""
        while (item := self._queue.get()) is not None:
            if self._error is None:
                try:
                    self._writer.write(*item)
                except BaseException as error:  # re-raised in the caller's thread
                    self._error = error
            self._queue.task_done()
        self._queue.task_done()

    def _raise_writer_error(self) -> None:
        if self._error is not None:
            raise MissionError(f"{self.path}: writing failed: {self._error}") from self._error

    def add_topic(self, topic: str, msgtype: str) -> None:
        """Declare a topic (once) before writing to it."""
        if topic in self._connections:
            return
        # rosbags writes the channel record into the open chunk: after the messages queued.
        self._queue.join()
        self._raise_writer_error()
        self._connections[topic] = self._writer.add_connection(
            topic, msgtype, typestore=self.typestore
        )

    def _connection(self, topic: str) -> Any:
        connection = self._connections.get(topic)
        if connection is None:
            raise MissionError(f"{self.path}: topic {topic!r} was not declared with add_topic")
        return connection

    def write(self, topic: str, stamp_ns: int, message: Any) -> None:
        """Serialize and write one message at log time ``stamp_ns``."""
        connection = self._connection(topic)
        data = self.typestore.serialize_cdr(message, connection.msgtype)
        self._put(connection, stamp_ns, data)

    def write_cdr(self, topic: str, stamp_ns: int, data: bytes) -> None:
        """Write one message already serialised as CDR with ``typestore(2)`` (e.g. in a
        worker process) at log time ``stamp_ns``."""
        self._put(self._connection(topic), stamp_ns, data)

    def _put(self, connection: Any, stamp_ns: int, data: bytes | memoryview) -> None:
        self._raise_writer_error()
        if self._thread is None:
            raise MissionError(f"{self.path}: write inside ``with MissionWriter(...)`` only")
        self._queue.put((connection, int(stamp_ns), data))

    def __exit__(self, exc_type: object, exc: BaseException | None, *_: object) -> None:
        try:
            if self._thread is not None:
                if exc is not None and self._error is None:
                    self._error = exc  # the file is dropped: the thread skips what is queued
                self._queue.put(None)
                self._thread.join()
                self._thread = None
            if exc is not None:
                self._abort(exc)
                return
            try:
                self._writer.close()
            except Exception:
                self._raise_writer_error()  # the failure the close's own follows from
                raise
            self._raise_writer_error()
            written = sorted((self._tmp_root / "bag").glob("*.mcap"))
            if len(written) != 1:
                raise MissionError(
                    f"{self.path}: rosbags wrote {len(written)} mcap files, expected 1"
                )
            os.replace(written[0], self.path)
        finally:
            self._remove_tmp()

    def _abort(self, exc: BaseException) -> None:
        """Drop the file after the ``with`` block raised ``exc``: rosbags' ``abort`` closes it
        without writing the index and metadata a discarded file does not need. A failure here
        becomes a note on ``exc``, which goes on."""
        try:
            self._writer.abort()
        except Exception as error:
            exc.add_note(f"{self.path}: aborting the writer failed too: {error!r}")


# ---------------------------------------------------------------- message helpers


def stamp_to_ns(stamp: Any) -> int:
    """A builtin_interfaces/Time (rosbags gives ROS1 times the same ``sec``/``nanosec``) to ns."""
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def ns_to_stamp(stamp_ns: int) -> Any:
    """ns to a builtin_interfaces/msg/Time message."""
    time_type = typestore(2).types["builtin_interfaces/msg/Time"]
    sec, nanosec = divmod(int(stamp_ns), 1_000_000_000)
    return time_type(sec=sec, nanosec=nanosec)


def header(stamp_ns: int, frame_id: str) -> Any:
    """A std_msgs/msg/Header."""
    header_type = typestore(2).types["std_msgs/msg/Header"]
    return header_type(stamp=ns_to_stamp(stamp_ns), frame_id=frame_id)


def pose_to_matrix(pose: Any) -> np.ndarray:
    """geometry_msgs/Pose to a 4x4 matrix."""
    q = pose.orientation
    transform = np.eye(4)
    transform[:3, :3] = Rotation.from_quat([q.x, q.y, q.z, q.w]).as_matrix()
    transform[:3, 3] = [pose.position.x, pose.position.y, pose.position.z]
    return transform


def matrix_to_pose(transform: np.ndarray) -> Any:
    """A 4x4 matrix to geometry_msgs/msg/Pose."""
    types = typestore(2).types
    x, y, z, w = Rotation.from_matrix(np.asarray(transform)[:3, :3]).as_quat()
    return types["geometry_msgs/msg/Pose"](
        position=types["geometry_msgs/msg/Point"](*map(float, np.asarray(transform)[:3, 3])),
        orientation=types["geometry_msgs/msg/Quaternion"](float(x), float(y), float(z), float(w)),
    )


def odometry_trajectory(path: str | Path, topic: str, use_header_stamp: bool = True) -> Trajectory:
    """The poses of a ``nav_msgs/Odometry`` topic as a Trajectory (header stamps by default)."""
    stamps: list[int] = []
    poses: list[np.ndarray] = []
    with Mission(path) as mission:
        for item in mission.messages([topic], {topic: ("nav_msgs/msg/Odometry",)}):
            msg = item.message
            stamps.append(stamp_to_ns(msg.header.stamp) if use_header_stamp else item.log_time_ns)
            poses.append(pose_to_matrix(msg.pose.pose))
    if not stamps:
        raise MissionError(f"{path}: topic {topic!r} has no messages")
    order = np.argsort(np.asarray(stamps), kind="stable")
    return Trajectory(np.asarray(stamps)[order], np.asarray(poses)[order])


_POINTFIELD_DTYPES = {1: "i1", 2: "u1", 3: "i2", 4: "u2", 5: "i4", 6: "u4", 7: "f4", 8: "f8"}


def pointcloud2_to_array(msg: Any) -> np.ndarray:
    """sensor_msgs/PointCloud2 to a structured numpy array (one record per point)."""
    endian = ">" if msg.is_bigendian else "<"
    names, formats, offsets = [], [], []
    for field in msg.fields:
        if field.datatype not in _POINTFIELD_DTYPES:
            raise MissionError(
                f"PointCloud2 field {field.name!r}: unknown datatype {field.datatype}"
            )
        names.append(field.name)
        formats.append(
            (endian + _POINTFIELD_DTYPES[field.datatype], (field.count,))
            if field.count > 1
            else endian + _POINTFIELD_DTYPES[field.datatype]
        )
        offsets.append(field.offset)
    dtype = np.dtype(
        {"names": names, "formats": formats, "offsets": offsets, "itemsize": msg.point_step}
    )
    count = int(msg.width) * int(msg.height)
    data = np.asarray(msg.data, dtype=np.uint8)
    if data.size < count * msg.point_step:
        raise MissionError(
            f"PointCloud2: {data.size} bytes of data, expected {count * msg.point_step} "
            f"for {count} points of {msg.point_step} bytes"
        )
    if msg.row_step != msg.width * msg.point_step:  # padded rows: drop the padding
        rows = data[: msg.row_step * msg.height].reshape(msg.height, msg.row_step)
        data = rows[:, : msg.width * msg.point_step].reshape(-1)
    return np.frombuffer(data[: count * msg.point_step].tobytes(), dtype=dtype, count=count)


def array_to_pointcloud2(points: np.ndarray, stamp_ns: int, frame_id: str) -> Any:
    """A structured numpy array (float/int fields) to an unorganised sensor_msgs/msg/PointCloud2."""
    types = typestore(2).types
    reverse = {np.dtype(v).str.lstrip("<>|="): k for k, v in _POINTFIELD_DTYPES.items()}
    fields = []
    for name in points.dtype.names:
        base, offset = points.dtype.fields[name][:2]
        kind = reverse.get(base.str.lstrip("<>|="))
        if kind is None:
            raise ValueError(f"array_to_pointcloud2: field {name!r} has unsupported dtype {base}")
        fields.append(
            types["sensor_msgs/msg/PointField"](name=name, offset=offset, datatype=kind, count=1)
        )
    contiguous = np.ascontiguousarray(points)
    return types["sensor_msgs/msg/PointCloud2"](
        header=header(stamp_ns, frame_id),
        height=1,
        width=int(points.shape[0]),
        fields=fields,
        is_bigendian=False,
        point_step=int(points.dtype.itemsize),
        row_step=int(points.dtype.itemsize * points.shape[0]),
        data=np.frombuffer(contiguous.tobytes(), dtype=np.uint8),
        is_dense=True,
    )


_IMAGE_ENCODINGS = {
    "mono8": (np.uint8, 1),
    "8UC1": (np.uint8, 1),
    "mono16": (np.uint16, 1),
    "16UC1": (np.uint16, 1),
    "rgb8": (np.uint8, 3),
    "bgr8": (np.uint8, 3),
    "rgba8": (np.uint8, 4),
    "bgra8": (np.uint8, 4),
    "32FC1": (np.float32, 1),
}


def image_to_array(msg: Any) -> np.ndarray:
    """sensor_msgs/Image to an (H, W) or (H, W, C) array in its own encoding."""
    if msg.encoding not in _IMAGE_ENCODINGS:
        raise MissionError(
            f"Image: unsupported encoding {msg.encoding!r}, "
            f"expected one of {sorted(_IMAGE_ENCODINGS)}"
        )
    dtype, channels = _IMAGE_ENCODINGS[msg.encoding]
    itemsize = np.dtype(dtype).itemsize
    rows = np.asarray(msg.data, dtype=np.uint8).reshape(msg.height, msg.step)
    pixels = rows[:, : msg.width * channels * itemsize].copy().view(dtype)
    pixels = (
        pixels.reshape(msg.height, msg.width, channels)
        if channels > 1
        else pixels.reshape(msg.height, msg.width)
    )
    return pixels.byteswap() if msg.is_bigendian and itemsize > 1 else pixels


def array_to_image(pixels: np.ndarray, encoding: str, stamp_ns: int, frame_id: str) -> Any:
    """An array to sensor_msgs/msg/Image with ``encoding`` (must match dtype and channels)."""
    if encoding not in _IMAGE_ENCODINGS:
        raise ValueError(f"array_to_image: unsupported encoding {encoding!r}")
    dtype, channels = _IMAGE_ENCODINGS[encoding]
    pixels = np.ascontiguousarray(pixels, dtype=dtype)
    if (pixels.ndim == 2 and channels != 1) or (pixels.ndim == 3 and pixels.shape[2] != channels):
        raise ValueError(f"array_to_image: shape {pixels.shape} does not match encoding {encoding}")
    height, width = pixels.shape[:2]
    return typestore(2).types["sensor_msgs/msg/Image"](
        header=header(stamp_ns, frame_id),
        height=height,
        width=width,
        encoding=encoding,
        is_bigendian=0,
        step=width * channels * pixels.dtype.itemsize,
        data=np.frombuffer(pixels.tobytes(), dtype=np.uint8),
    )


# marine_acoustic_msgs convention: Z forward (boresight), X up, hence Y to starboard.
# Our ``sonar`` frame is FLU (x forward, y port, z up): sonar_R_fan maps fan-frame vectors into it.
SONAR_R_FAN = np.array([[0.0, 0.0, 1.0], [0.0, -1.0, 0.0], [1.0, 0.0, 0.0]])

_SONAR_DTYPES = {
    0: np.uint8,
    1: np.int8,
    2: np.uint16,
    3: np.int16,
    4: np.uint32,
    5: np.int32,
    6: np.uint64,
    7: np.int64,
    8: np.float32,
    9: np.float64,
}


@dataclass(frozen=True)
class SonarFan:
    """A decoded fan image: ``intensity[range_bin, beam]``, bin centre ranges (m), beam azimuths
    (rad, positive to port, about the FLU ``sonar`` z axis) and the elevation aperture (rad)."""

    intensity: np.ndarray
    ranges_m: np.ndarray
    azimuths_rad: np.ndarray
    elevation_aperture_rad: float


def sonar_image_to_fan(msg: Any) -> SonarFan:
    """marine_acoustic_msgs/ProjectedSonarImage to a :class:`SonarFan` in the FLU sonar frame."""
    beams = int(msg.image.beam_count)
    ranges = np.asarray(msg.ranges, dtype=float)
    dtype = _SONAR_DTYPES.get(int(msg.image.dtype))
    if dtype is None:
        raise MissionError(f"ProjectedSonarImage: unknown image dtype {msg.image.dtype}")
    values = np.frombuffer(
        np.asarray(msg.image.data, dtype=np.uint8).tobytes(),
        dtype=np.dtype(dtype).newbyteorder(">" if msg.image.is_bigendian else "<"),
    )
    if beams == 0 or values.size != beams * ranges.size:
        raise MissionError(
            f"ProjectedSonarImage: {values.size} samples, "
            f"expected beam_count {beams} x {ranges.size} ranges"
        )
    directions_fan = np.array([[d.x, d.y, d.z] for d in msg.beam_directions], dtype=float).reshape(
        -1, 3
    )
    if directions_fan.shape[0] != beams:
        raise MissionError(
            f"ProjectedSonarImage: {directions_fan.shape[0]} beam_directions for {beams} beams"
        )
    directions = directions_fan @ SONAR_R_FAN.T
    azimuths = np.arctan2(directions[:, 1], directions[:, 0])
    widths = np.asarray(msg.ping_info.tx_beamwidths, dtype=float)
    aperture = float(widths.max()) if widths.size else 0.0
    return SonarFan(
        values.reshape(ranges.size, beams).astype(np.float32), ranges, azimuths, aperture
    )


def fan_to_sonar_image(
    fan: SonarFan,
    stamp_ns: int,
    frame_id: str = "sonar",
    frequency_hz: float = 0.0,
    sound_speed_m_s: float = 1500.0,
) -> Any:
    """A :class:`SonarFan` (uint8 intensities) to marine_acoustic_msgs/msg/ProjectedSonarImage."""
    types = typestore(2).types
    azimuths = np.asarray(fan.azimuths_rad, dtype=float)
    directions = np.column_stack([np.cos(azimuths), np.sin(azimuths), np.zeros_like(azimuths)])
    directions_fan = (
        directions @ SONAR_R_FAN
    )  # inverse of a permutation-reflection is its transpose
    vector3 = types["geometry_msgs/msg/Vector3"]
    beam_width = float(np.median(np.abs(np.diff(azimuths)))) if azimuths.size > 1 else 0.0
    ping = types["marine_acoustic_msgs/msg/PingInfo"](
        frequency=float(frequency_hz),
        sound_speed=float(sound_speed_m_s),
        tx_beamwidths=np.full(azimuths.size, fan.elevation_aperture_rad, dtype=np.float32),
        rx_beamwidths=np.full(azimuths.size, beam_width, dtype=np.float32),
    )
    intensity = np.clip(np.asarray(fan.intensity), 0, 255).astype(np.uint8)
    image = types["marine_acoustic_msgs/msg/SonarImageData"](
        is_bigendian=False,
        dtype=0,
        beam_count=azimuths.size,
        data=np.ascontiguousarray(intensity).reshape(-1),
    )
    return types["marine_acoustic_msgs/msg/ProjectedSonarImage"](
        header=header(stamp_ns, frame_id),
        ping_info=ping,
        beam_directions=[vector3(*map(float, d)) for d in directions_fan],
        ranges=np.asarray(fan.ranges_m, dtype=np.float32),
        image=image,
    )
