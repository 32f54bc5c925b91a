"""Missions through the backend: decode a recording into typed inputs, feed
:class:`slam.backend.Backend`, and write the run folder (DESIGN.md, "Outputs of a run").

``mission_inputs`` turns a recording into time-ordered :class:`MissionInput` items (DR
increments, depth and attitude, landmark observations, ground truth); the observations come
from the simulator's oracle topics or from the sensor frontends (``frontends.runner``, run in
worker processes ahead of the backend). ``MissionState`` feeds the items to a backend and
keeps what was built when a run fails midway; ``run_mission`` does both and writes
trajectories, map, metrics, exports, report and recording.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

import numpy as np
from scipy.spatial.transform import Rotation
from tqdm import tqdm

from eval.config import EvaluationConfig
from eval.map_metrics import evaluate_map, transform_map
from eval.metrics import evaluate as evaluate_trajectory
from eval.trajectory import Trajectory, format_tum
from frontends.base import NavigationContext
from frontends.observations import (
    AttitudeMeasurement,
    DepthMeasurement,
    LandmarkObservation,
    Odometry,
)
from frontends.oracle import ORACLE_MSGTYPE
from frontends.oracle import decode as decode_oracle
from landmarks.types import LandmarkMap
from slam.backend import Backend, BackendResult
from slam.backend_config import BackendConfig
from slam.config import InfraslamConfig, dump_config
from slam.mission import Mission, MissionError, TopicInfo, pose_to_matrix, stamp_to_ns
from slam.runfolder import atomic_write_json, atomic_write_text, create_run_folder, mission_name

if TYPE_CHECKING:  # the runner pulls in the frontends (scipy.signal, ...): only sensors runs
    from frontends.runner import FrontendStats, Selection, SensorFrame

logger = logging.getLogger(__name__)
# A DVL altitude older than this (bottom lock lost since) is not given to a frontend, which
# then falls back to its configured altitude.
ALTITUDE_MAX_AGE_NS = 1_000_000_000


@dataclass
class _DeadReckoningStream:
    """nav_msgs/Odometry poses -> Odometry increments.

    The relative covariance between consecutive messages is ``twist.covariance * dt**2`` in
    the body frame of the first (the simulator's convention, see sim/navigation.py), reordered
    from ROS (translation first) to GTSAM (rotation first); the config's random-walk densities
    stand in when the message carries no usable covariance.
    """

    config: BackendConfig
    last: tuple[int, np.ndarray] | None = None

    def increment(
        self, stamp_ns: int, world_T_body: np.ndarray, twist_cov: np.ndarray
    ) -> Odometry | None:
        """The increment from the previous message to this one (None for the first)."""
        previous, self.last = self.last, (stamp_ns, world_T_body)
        if previous is None or stamp_ns <= previous[0]:
            return None
        dt = (stamp_ns - previous[0]) * 1e-9
        order = [3, 4, 5, 0, 1, 2]
        covariance = twist_cov[np.ix_(order, order)] * dt**2
        if not np.all(np.isfinite(covariance)) or np.linalg.eigvalsh(covariance).min() <= 0.0:
            dr = self.config.dead_reckoning
            covariance = np.diag(
                [dr.rotation_sigma_per_sqrt_s**2 * dt] * 3
                + [dr.translation_sigma_per_sqrt_s**2 * dt] * 3
            )
        delta = np.linalg.inv(previous[1]) @ world_T_body
        return Odometry(previous[0], stamp_ns, delta, covariance)


def _attitude(message: Any, stamp_ns: int) -> AttitudeMeasurement | None:
    """Roll and pitch of a sensor_msgs/Imu (None when it has no orientation, REP 145)."""
    cov = np.asarray(message.orientation_covariance, dtype=float)
    if cov[0] < 0.0:
        return None
    q = message.orientation
    roll, pitch, _ = Rotation.from_quat([q.x, q.y, q.z, q.w]).as_euler("xyz")
    sigma = float(np.sqrt(max(cov[0], cov[4], 1e-12)))
    return AttitudeMeasurement(stamp_ns, float(roll), float(pitch), sigma)


def _depth(message: Any, stamp_ns: int) -> DepthMeasurement:
    """World z of base_link from geometry_msgs/PoseWithCovarianceStamped (variance in [14])."""
    sigma = float(np.sqrt(max(float(message.pose.covariance[14]), 1e-12)))
    return DepthMeasurement(stamp_ns, float(message.pose.pose.position.z), sigma)


@dataclass
class MissionRun:
    """What :func:`run_mission` produced."""

    run_dir: Path
    result: BackendResult | None
    metrics: dict[str, Any]


def _oracle_topics(path: Path, infos: Sequence[TopicInfo], config: InfraslamConfig) -> list[str]:
    prefix = config.mission.topics.oracle_prefix.rstrip("/") + "/"
    topics = [t.name for t in infos if t.name.startswith(prefix) and t.msgtype == ORACLE_MSGTYPE]
    if not topics:
        raise MissionError(
            f"{path}: no oracle topics under {prefix!r} (std_msgs/msg/String); "
            "record the mission with the simulator or use --frontends sensors"
        )
    return topics


def _sensor_selection(path: Path, infos: Sequence[TopicInfo], config: InfraslamConfig) -> Selection:
    from frontends.runner import select_frontends

    selection = select_frontends(config, infos)
    for line in selection.skipped:
        logger.warning("%s", line)
    if not selection.streams:
        skipped = "; ".join(selection.skipped) or "none of mission.topics' sensor topics is there"
        raise MissionError(
            f"{path}: --frontends sensors: no topic of the recording has a frontend ({skipped}); "
            "set mission.topics.stereo_cloud / sonar_image, or use --frontends oracle"
        )
    return selection


def run_mission(
    mission_path: str | Path,
    config: InfraslamConfig,
    run_dir: str | Path | None = None,
    frontends: str = "oracle",
    progress: bool = True,
) -> MissionRun:
    """Run the backend over a recording and write the run folder (see DESIGN.md).

    Writes ``config.yaml``, ``trajectory_slam.tum``, ``trajectory_dr.tum``,
    ``trajectory_gt.tum`` (when the ground-truth topic exists), ``map.json`` and
    ``metrics.json``. When the run fails midway, what was computed so far is written (with
    ``metrics.json`` saying ``"complete": false``) and the error is raised again.
    """
    started = time.perf_counter()
    mission_path = Path(mission_path)
    name = config.mission.name or mission_name(mission_path)
    out = Path(run_dir) if run_dir is not None else create_run_folder(config.output.root, name)
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out / "config.yaml", dump_config(config))
    stats = None
    if frontends == "sensors":
        from frontends.runner import FrontendStats

        stats = FrontendStats()
    state = MissionState(config, frontends=stats)
    try:
        for item in mission_inputs(mission_path, config, frontends, progress, state.frontends):
            state.apply(item)
        if state.backend is None:
            raise MissionError(
                f"{mission_path}: no messages on the odometry topic "
                f"{config.mission.topics.odometry!r}"
            )
        state.result = state.backend.finish()
        state.wall_s = time.perf_counter() - started
    except BaseException as error:
        failure = {"complete": False, "error": f"{type(error).__name__}: {error}"}
        try:
            metrics = _write_outputs(out, mission_path, config, state)
        except Exception as secondary:  # keep the first error; say why the rest is missing
            metrics = {"outputs_error": f"{type(secondary).__name__}: {secondary}"}
        atomic_write_json(out / "metrics.json", {**metrics, **failure})
        raise
    return MissionRun(out, state.result, _write_outputs(out, mission_path, config, state))


@dataclass(frozen=True)
class MissionInput:
    """One typed input decoded from a recording, in time order.

    ``kind`` is ``start`` (value: the first DR pose, 4x4, which anchors the map frame),
    ``odometry`` (an :class:`Odometry` increment), ``absolute`` (depth or attitude),
    ``observation`` (a landmark observation) or ``ground_truth`` (a true pose, 4x4).
    """

    kind: Literal["start", "odometry", "absolute", "observation", "ground_truth"]
    stamp_ns: int
    value: Any


def mission_inputs(
    mission_path: str | Path,
    config: InfraslamConfig,
    frontends: Literal["oracle", "sensors"] = "oracle",
    progress: bool = True,
    stats: FrontendStats | None = None,
) -> Iterator[MissionInput]:
    """Decode a recording into backend inputs, in time order (tqdm progress).

    ``frontends`` ``oracle`` reads the simulator's oracle topics; ``sensors`` runs the frontend
    of every sensor topic that has one (``frontends.runner``; ``stats``, when given, collects
    what each did) and logs one line for each sensor topic it skips.
    """
    if frontends not in ("oracle", "sensors"):
        raise ValueError(f"frontends: expected 'oracle' or 'sensors', got {frontends!r}")
    mission_path = Path(mission_path)
    topics = config.mission.topics
    with Mission(mission_path) as mission:
        if not mission.has_topic(topics.odometry):
            raise MissionError(f"{mission_path}: odometry topic {topics.odometry!r} not found")
        infos = mission.topics()
        selection = None
        if frontends == "oracle":
            sources = _oracle_topics(mission_path, infos, config)
        else:
            selection = _sensor_selection(mission_path, infos, config)
            sources = list(selection.streams)
        navigation = [topics.imu, topics.depth, topics.ground_truth]
        if selection is not None:  # the DVL altitude is for the frontends (the sonar's seabed)
            navigation.append(topics.altitude)
        optional = [t for t in navigation if mission.has_topic(t)]
        wanted = [topics.odometry, *optional, *sources]
        counts = {t.name: t.count for t in infos}
        first_ns = min(t.first_ns for t in infos if t.first_ns is not None)
        start = first_ns + int(config.mission.start_offset_s * 1e9)
        stop = start + int(config.mission.duration_s * 1e9) if config.mission.duration_s else None
        messages = tqdm(
            mission.messages(wanted, start_ns=start, stop_ns=stop),
            total=sum(counts[t] for t in wanted),
            unit="msg",
            desc="backend" if selection is None else "frontends + backend",
            disable=not progress,
        )
        decoded = _decoded(messages, config, set(sources), sensors=selection is not None)
        if selection is None:
            yield from _in_time_order(decoded)
            return
        from frontends.runner import FrontendRunner, FrontendStats

        with FrontendRunner(
            config, mission, selection, stats if stats is not None else FrontendStats()
        ) as runner:
            results = runner.ordered(decoded)
            yield from _in_time_order(
                item[1].observations if isinstance(item, tuple) else item for item in results
            )


def _decoded(
    messages: Iterable[Any], config: InfraslamConfig, sources: set[str], sensors: bool
) -> Iterator[MissionInput | SensorFrame | list[LandmarkObservation]]:
    """Navigation messages as inputs; messages of the observation ``sources`` as frames for
    their frontend carrying the latest AHRS roll and pitch and DVL altitude (``sensors``) or as
    the oracle's observations."""
    if sensors:
        from frontends.runner import SensorFrame
    topics = config.mission.topics
    dead_reckoning = _DeadReckoningStream(config.backend)
    attitude: AttitudeMeasurement | None = None
    altitude: tuple[int, float] | None = None  # (stamp_ns, m) of the last bottom-locked reading
    started = False
    for item in messages:
        message = item.message
        if item.topic in sources and not sensors:
            yield decode_oracle(message)
            continue
        stamp_ns = stamp_to_ns(message.header.stamp)
        if item.topic in sources:
            roll, pitch = (attitude.roll_rad, attitude.pitch_rad) if attitude else (0.0, 0.0)
            fresh = altitude is not None and stamp_ns - altitude[0] <= ALTITUDE_MAX_AGE_NS
            navigation = NavigationContext(stamp_ns, roll, pitch, altitude[1] if fresh else None)
            yield SensorFrame(item.topic, item.msgtype, stamp_ns, message, navigation)
            continue
        if item.topic == topics.altitude:
            if math.isfinite(message.range) and message.min_range <= message.range:
                altitude = (stamp_ns, float(message.range))
            continue
        if item.topic == topics.odometry and not started:
            started = True
            yield MissionInput("start", stamp_ns, pose_to_matrix(message.pose.pose))
        for entry in _navigation_inputs(item.topic, message, stamp_ns, topics, dead_reckoning):
            if isinstance(entry.value, AttitudeMeasurement):
                attitude = entry.value
            yield entry


def _in_time_order(
    items: Iterable[MissionInput | list[LandmarkObservation]],
) -> Iterator[MissionInput]:
    """Inputs as they come, observations as inputs once the start pose has been given (the
    backend needs its anchor before any observation)."""
    started = False
    waiting: list[LandmarkObservation] = []
    for item in items:
        if isinstance(item, MissionInput):
            started = started or item.kind == "start"
            yield item
        else:
            waiting.extend(item)
        if started and waiting:
            for observation in waiting:
                yield MissionInput("observation", observation.stamp_ns, observation)
            waiting = []


def _navigation_inputs(
    topic: str, message: Any, stamp_ns: int, topics: Any, dead_reckoning: _DeadReckoningStream
) -> Iterator[MissionInput]:
    if topic == topics.ground_truth:
        yield MissionInput("ground_truth", stamp_ns, pose_to_matrix(message.pose.pose))
    elif topic == topics.odometry:
        pose = pose_to_matrix(message.pose.pose)
        twist_cov = np.asarray(message.twist.covariance, dtype=float).reshape(6, 6)
        increment = dead_reckoning.increment(stamp_ns, pose, twist_cov)
        if increment is not None:
            yield MissionInput("odometry", stamp_ns, increment)
    elif topic == topics.imu:
        attitude = _attitude(message, stamp_ns)
        if attitude is not None:
            yield MissionInput("absolute", stamp_ns, attitude)
    elif topic == topics.depth:
        yield MissionInput("absolute", stamp_ns, _depth(message, stamp_ns))


@dataclass
class MissionState:
    """What a mission run has built so far (kept when it fails midway)."""

    config: InfraslamConfig
    backend: Backend | None = None
    result: BackendResult | None = None
    ground_truth: list[tuple[int, np.ndarray]] = field(default_factory=list)
    frontends: FrontendStats | None = None  # with --frontends sensors
    wall_s: float | None = None  # reading, frontends and backend, once complete

    def apply(self, item: MissionInput) -> None:
        """Feed one input to the backend (made at the ``start`` input)."""
        if item.kind == "start":
            self.backend = Backend(self.config.backend, self.config.rig.base_T, item.value)
        elif item.kind == "ground_truth":
            self.ground_truth.append((item.stamp_ns, item.value))
        elif self.backend is None:
            raise MissionError("mission inputs: the stream must begin with its start pose")
        elif item.kind == "odometry":
            self.backend.add_odometry(item.value)
        elif item.kind == "absolute":
            self.backend.add_absolute(item.value)
        else:
            self.backend.add_observation(item.value)


def _write_outputs(
    out: Path, mission_path: Path, config: InfraslamConfig, state: MissionState
) -> dict[str, Any]:
    """Write trajectories, map and metrics for what exists; returns the metrics."""
    backend, result = state.backend, state.result
    metrics: dict[str, Any] = {"complete": result is not None, "mission": str(mission_path)}
    if backend is None:
        atomic_write_json(out / "metrics.json", metrics)
        return metrics
    slam = result.trajectory if result is not None else backend.trajectory()
    dr = backend.dr_trajectory()
    estimated_map = result.map if result is not None else backend.map()
    atomic_write_text(out / "trajectory_slam.tum", format_tum(slam))
    atomic_write_text(out / "trajectory_dr.tum", format_tum(dr))
    atomic_write_json(out / "map.json", estimated_map.to_json())
    gt = None
    if state.ground_truth:
        pairs = sorted(state.ground_truth, key=lambda pair: pair[0])
        gt = Trajectory(np.array([s for s, _ in pairs]), np.array([p for _, p in pairs]))
        atomic_write_text(out / "trajectory_gt.tum", format_tum(gt))
    gt_map_path = mission_path.parent / "ground_truth" / "map.json"
    gt_map = LandmarkMap.load(gt_map_path) if gt_map_path.is_file() else None
    metrics.update(evaluate_run(slam, dr, gt, estimated_map, gt_map, config.evaluation))
    update_ms = np.asarray(backend.graph.update_ms)
    metrics["runtime"] = {
        "isam2_update_ms_median": float(np.median(update_ms)) if update_ms.size else None,
        "isam2_update_ms_p99": float(np.percentile(update_ms, 99)) if update_ms.size else None,
        "backend_s": backend.busy_s,
        "wall_s": state.wall_s,
    }
    if state.frontends is not None:
        metrics["frontends"] = state.frontends.to_json()
    if result is not None:
        gap = (result.isam2_cost - result.batch_cost) / max(result.batch_cost, 1e-12)
        metrics["backend"] = {
            **result.stats,
            "isam2_cost": result.isam2_cost,
            "batch_cost": result.batch_cost,
            "isam2_batch_cost_gap": gap,
        }
    atomic_write_json(out / "metrics.json", metrics)
    _write_products(out, config, {"gt": gt, "dr": dr, "slam": slam}, estimated_map, gt_map)
    return metrics


def _write_products(
    out: Path,
    config: InfraslamConfig,
    trajectories: dict[str, Trajectory | None],
    estimated_map: LandmarkMap,
    gt_map: LandmarkMap | None,
) -> None:
    """The map exports, report.html and recording.rrd that ``config.output`` asks for."""
    from eval.recording import write_recording
    from eval.report import write_report
    from landmarks.export import export_map

    if config.output.write_exports:
        export_map(estimated_map, out)
    if config.output.write_report:
        write_report(out, gt_map, config.evaluation)
    if config.output.write_recording:
        present = {name: t for name, t in trajectories.items() if t is not None}
        write_recording(out / "recording.rrd", present, estimated_map, gt_map)


def evaluate_run(
    slam: Trajectory,
    dr: Trajectory,
    gt: Trajectory | None,
    estimated_map: LandmarkMap,
    gt_map: LandmarkMap | None,
    config: EvaluationConfig,
) -> dict[str, Any]:
    """Trajectory metrics (SLAM and DR against GT) and map metrics (against the GT map).

    The map is compared after the SLAM trajectory's alignment to the ground truth (the same
    gauge: a constant heading bias of the compass is unobservable without an absolute
    reference), and the metrics say so in ``map_alignment``.
    """
    metrics: dict[str, Any] = {}
    ref_T_est, scale = np.eye(4), 1.0
    if gt is not None and len(slam) >= 3:
        metrics["trajectory"] = {}
        for name, estimate in (("slam", slam), ("dr", dr)):
            result = evaluate_trajectory(gt, estimate, config)
            metrics["trajectory"][name] = {"ate_rmse_m": result.ate.rmse, **result.to_json()}
            if name == "slam":
                ref_T_est, scale = result.alignment.rigid, result.alignment.scale
    if gt_map is not None:
        aligned = transform_map(estimated_map, ref_T_est, scale)
        metrics.update(evaluate_map(aligned, gt_map, config))
        aligned_by = "trajectory.slam" if "trajectory" in metrics else "none"
        metrics["map_alignment"] = {
            "from": aligned_by,
            "ref_T_est": ref_T_est.tolist(),
            "scale": scale,
        }
    return metrics
