"""The simulated inspection mission: world, trajectory, navigation, oracle, sensors, faults.

``simulate(config, out_dir, seed)`` writes::

    DIR/mission.mcap                 ROS2 MCAP: navigation, ground truth, oracle, sensors, labels
    DIR/ground_truth/map.json        the world as an infraslam.map/1 document (sim/layout.py)
    DIR/ground_truth/trajectory.tum  true base_link poses at the navigation stamps
    DIR/dead_reckoning.tum           the DR solution at the same stamps
    DIR/config.yaml                  the resolved config (with the seed used)
    DIR/simulation.json              summary: duration, distance, DR drift, message and
                                     observation counts, wall and CPU time, rendering rates
    DIR/preview/world.png            top view; the sensors add preview_<sensor>.png

Every random draw comes from a per-subsystem stream of the seed (``sim.layout.stream``), so
the same seed gives byte-identical ground truth, and switching a fault or the sensors on or
off does not change the world, the trajectory or the navigation errors. Sensor frames are
planned from the ground truth first and rendered by ``sim.sensors.workers`` processes while this
one simulates the oracle and writes the recording in time order; every frame draws from its
own stream, so the recording is the same whatever the number of workers. The workers start
as soon as the world is laid out (they build their ray-cast scenes while this process flies
the trajectory and draws the world preview) and draw the sensor previews at the end; this
process then only plans the frames (its sensor suite has no meshes) and, with the MCAP
writer's thread, compresses the recording.
"""

from __future__ import annotations

import heapq
import time
from collections import Counter
from collections.abc import Iterator
from contextlib import ExitStack
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from eval.trajectory import format_tum
from frontends.oracle import ORACLE_MSGTYPE, encode
from sim import navigation
from sim.faults import FrameFaults, clutter_count, spurious_objects
from sim.layout import World, build_world, stream
from sim.oracle import ORACLE_SENSORS, LabelledObservation, Oracle, frame_stamps
from sim.vehicle import GroundTruth, fly
from slam.config import InfraslamConfig, dump_config
from slam.mission import MissionWriter
from slam.runfolder import atomic_write_json, atomic_write_text

Event = tuple[int, int, str, Any]  # (log time ns, tie-break order, topic, message)


@dataclass
class SimResult:
    """What a simulation wrote and measured."""

    out_dir: Path
    mission_path: Path
    map_path: Path
    trajectory_path: Path
    dead_reckoning_path: Path
    previews: list[Path]
    duration_s: float
    distance_m: float
    dr_final_error_percent: float
    wall_time_s: float
    cpu_time_s: float  # of the simulating process and its sensor workers
    message_counts: dict[str, int] = field(default_factory=dict)
    observation_counts: dict[str, int] = field(default_factory=dict)
    sensor_stats: dict[str, dict[str, float]] = field(default_factory=dict)
    oracle_stats: dict[str, dict[str, float]] = field(default_factory=dict)
    navigation_s: float = 0.0  # world, trajectory and navigation simulation
    worker_cpu_s: float = 0.0  # the part of ``cpu_time_s`` spent in the sensor workers

    def summary(self) -> dict[str, Any]:
        """The JSON-plain summary written to ``simulation.json``."""
        return {
            "mission": str(self.mission_path),
            "duration_s": round(self.duration_s, 3),
            "distance_m": round(self.distance_m, 3),
            "dr_final_error_percent_of_distance": round(self.dr_final_error_percent, 4),
            "wall_time_s": round(self.wall_time_s, 2),
            "cpu_time_s": round(self.cpu_time_s, 2),
            "worker_cpu_time_s": round(self.worker_cpu_s, 2),
            "message_counts": self.message_counts,
            "observation_counts": self.observation_counts,
            "sensor_stats": self.sensor_stats,
            "oracle_stats": self.oracle_stats,
            "navigation_s": round(self.navigation_s, 3),
        }


def _rate(frames: int, seconds: float, cpu_seconds: float) -> dict[str, float]:
    return {
        "frames": int(frames),
        "seconds": round(seconds, 3),
        "cpu_seconds": round(cpu_seconds, 3),
        "frames_per_second": round(frames / seconds, 2) if seconds > 0 else 0.0,
    }


def _observation_class(item: LabelledObservation) -> str:
    observation = item.observation
    name = str(
        getattr(observation, "kind", type(observation).__name__.removesuffix("Observation").lower())
    )
    return f"{name}_false" if item.label is None else name


class _OracleStream:
    """Oracle frames of every enabled sensor, as time-ordered events."""

    def __init__(
        self,
        config: InfraslamConfig,
        world: World,
        truth: GroundTruth,
        seed: int,
        frames: FrameFaults,
        counts: Counter,
    ) -> None:
        sim = config.sim
        anchors = np.array(
            [p.p_world for p in world.map.points if p.id.startswith(("valve", "tee", "elbow"))]
        )
        clutter_rng = stream(seed, "clutter")
        debris = spurious_objects(sim.faults.clutter, anchors, world.seabed.height, clutter_rng)
        self.oracle = Oracle(world, sim.oracle, debris, stream(seed, "oracle"))
        self.config = config
        self.truth = truth
        self.frames = frames
        self.counts = counts
        self.timing: dict[str, list[float]] = {}  # sensor: [frames, seconds, CPU seconds]
        self.clutter_rng = clutter_rng

    def sensors(self) -> list[str]:
        """The oracle sensors that emit."""
        if not self.config.sim.oracle.enabled:
            return []
        return [s for s in ORACLE_SENSORS if self.oracle.sensor_config(s).enabled]

    def topic(self, sensor: str) -> str:
        """The oracle topic of a sensor."""
        return f"{self.config.mission.topics.oracle_prefix.rstrip('/')}/{sensor}"

    def events(self, sensor: str) -> Iterator[Event]:
        """The frames of one sensor."""
        stamps = frame_stamps(
            self.oracle.sensor_config(sensor), self.truth.start_ns, self.truth.end_ns
        )
        world_T_sensor = self.truth.poses_at(stamps) @ self.config.rig.base_T(sensor)
        topic = self.topic(sensor)
        for stamp, pose in zip(stamps.tolist(), world_T_sensor, strict=True):
            clutter = clutter_count(self.config.sim.faults.clutter, self.clutter_rng)
            header_stamp = self.frames.stamp(stamp)
            # The oracle runs in this thread: its CPU time is the thread's (process_time sums
            # every thread of the process, which costs ~0.2 ms a call with the worker pool's).
            started, cpu_started = time.perf_counter(), time.thread_time()
            items = self.oracle.observe(sensor, pose, header_stamp, clutter)
            timing = self.timing.setdefault(sensor, [0, 0.0, 0.0])
            timing[0] += 1
            timing[1] += time.perf_counter() - started
            timing[2] += time.thread_time() - cpu_started
            for item in items:
                self.counts[_observation_class(item)] += 1
            message = encode(
                header_stamp, sensor, [i.observation for i in items], [i.label for i in items]
            )
            for _ in range(self.frames.copies()):
                yield stamp, 1, topic, message


def _sensor_events(frames: Iterator[Any]) -> Iterator[Event]:
    """The rendered sensor frames (``sim.sensors.suite.SensorFrame``, faults applied) as
    events carrying CDR bytes."""
    for frame in frames:
        for topic, data in frame.records:
            for _ in range(frame.copies):
                yield frame.task.stamp_ns, 2, topic, data


def _record(
    mission_path: Path,
    config: InfraslamConfig,
    nav: navigation.Navigation,
    truth: GroundTruth,
    oracle: _OracleStream,
    suite: Any,
    sensor_frames: Iterator[Any],
) -> Counter:
    """Write the recording in time order: navigation, oracle and sensor frames; returns the
    message count of every topic."""
    topics = config.mission.topics
    message_counts: Counter = Counter()
    with MissionWriter(mission_path) as writer:
        connections = navigation.connections(topics)
        connections += [(oracle.topic(s), ORACLE_MSGTYPE) for s in oracle.sensors()]
        connections += suite.connections() if suite is not None else []
        for topic, msgtype in connections:
            writer.add_topic(topic, msgtype)
        nav_events = (
            (stamp, 0, topic, message) for stamp, topic, message in navigation.messages(nav, topics)
        )
        streams = [nav_events, _sensor_events(sensor_frames)]
        streams += [oracle.events(s) for s in oracle.sensors()]
        progress = tqdm(
            total=(truth.end_ns - truth.start_ns) * 1e-9,
            desc="simulate",
            unit="s",
            mininterval=0.5,
            bar_format="{l_bar}{bar}| {n:.0f}/{total:.0f} s [{elapsed}]",
        )
        shown_ns = truth.start_ns
        for stamp, _, topic, message in heapq.merge(*streams, key=lambda event: event[:2]):
            if isinstance(message, bytes):  # rendered and serialised by a sensor worker
                writer.write_cdr(topic, stamp, message)
            else:
                writer.write(topic, stamp, message)
            message_counts[topic] += 1
            if stamp - shown_ns >= 1_000_000_000:  # advance the bar in vehicle seconds
                progress.update((stamp - shown_ns) * 1e-9)
                shown_ns = stamp
        progress.n = progress.total  # exactly, whatever the float sum of the updates
        progress.close()
    return message_counts


def simulate(config: InfraslamConfig, out_dir: Path, seed: int) -> SimResult:
    """Simulate the mission of ``config.sim`` with ``seed`` into ``out_dir`` (see module doc)."""
    started, cpu_started = time.perf_counter(), time.process_time()
    out_dir = Path(out_dir)
    sim = config.sim
    world = build_world(sim.world, seed)
    mission_path = out_dir / "mission.mcap"
    previews: list[Path] = []
    suite = None
    with ExitStack() as stack:
        renderer = None
        if sim.sensors.enabled:
            # open3d is loaded only when sensors run. The workers start now and build their
            # ray-cast worlds while this process simulates the trajectory and navigation.
            from sim.sensors.frames import FrameRenderer

            renderer = stack.enter_context(
                FrameRenderer(sim.sensors.workers, (world.map, world.seabed, config, seed))
            )
        truth = fly(sim, world)
        nav = navigation.simulate_navigation(
            sim.navigation, sim.faults, truth, stream(seed, "navigation")
        )
        nav = navigation.with_altitudes(nav, sim.navigation, world.seabed, stream(seed, "altitude"))
        navigation_s = time.perf_counter() - started
        if sim.previews:  # while the workers start (matplotlib loads here, meanwhile too)
            from sim.preview import world_preview

            previews.append(
                world_preview(
                    world, nav.truth, nav.dead_reckoning, out_dir / "preview" / "world.png"
                )
            )
        frames = FrameFaults(sim.faults, stream(seed, "frame-faults"))
        observation_counts: Counter = Counter()
        oracle = _OracleStream(config, world, truth, seed, frames, observation_counts)
        sensor_frames: Iterator[Any] = iter(())
        if renderer is not None:
            from sim.sensors import SensorSuite

            suite = SensorSuite(
                world.map,
                world.seabed,
                config,
                stream(seed, "sensors"),
                meshes=renderer.in_process,
            )
            tasks = suite.schedule(truth.trajectory.stamps_ns, truth.trajectory.poses)
            sensor_frames = renderer.frames(suite, tasks)
        message_counts = _record(mission_path, config, nav, truth, oracle, suite, sensor_frames)
        if sim.previews and suite is not None:
            previews += renderer.previews(suite, out_dir / "preview")

    map_path = out_dir / "ground_truth" / "map.json"
    atomic_write_json(map_path, world.map.to_json())
    trajectory_path = atomic_write_text(
        out_dir / "ground_truth" / "trajectory.tum", format_tum(nav.truth)
    )
    dead_reckoning_path = atomic_write_text(
        out_dir / "dead_reckoning.tum", format_tum(nav.dead_reckoning)
    )
    resolved = config.model_copy(update={"seed": seed})
    atomic_write_text(out_dir / "config.yaml", dump_config(resolved))
    stats = (
        {}
        if suite is None
        else {n: _rate(s.frames, s.seconds, s.cpu_seconds) for n, s in suite.stats().items()}
    )
    worker_cpu_s = 0.0 if suite is None else sum(suite.worker_cpu.values())
    result = SimResult(
        out_dir=out_dir,
        mission_path=mission_path,
        map_path=map_path,
        trajectory_path=trajectory_path,
        dead_reckoning_path=dead_reckoning_path,
        previews=previews,
        duration_s=(truth.end_ns - truth.start_ns) * 1e-9,
        distance_m=nav.truth.path_length_m(),
        dr_final_error_percent=nav.final_error_percent_of_distance(),
        wall_time_s=time.perf_counter() - started,
        cpu_time_s=time.process_time() - cpu_started + worker_cpu_s,
        message_counts=dict(sorted(message_counts.items())),
        observation_counts=dict(sorted(observation_counts.items())),
        sensor_stats=stats,
        oracle_stats={name: _rate(*timing) for name, timing in oracle.timing.items()},
        navigation_s=navigation_s,
        worker_cpu_s=worker_cpu_s,
    )
    atomic_write_json(out_dir / "simulation.json", result.summary())
    return result
