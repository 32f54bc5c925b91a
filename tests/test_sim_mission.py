"""The simulated mission end to end (sim/mission.py, `infraslam simulate`), and its faults."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from mcap.reader import make_reader

from eval.trajectory import read_tum
from frontends.oracle import decode, decode_labels
from landmarks.types import LandmarkMap
from sim.config import ClutterFault, FaultsConfig
from sim.faults import (
    FrameFaults,
    clutter_count,
    dvl_lock_mask,
    heading_bias_offsets,
    spurious_objects,
)
from sim.layout import build_world, stream
from sim.mission import simulate
from slam.config import InfraslamConfig
from slam.mission import Mission, MissionError, MissionWriter, stamp_to_ns, typestore

SHORT_S = 20.0


def _config(**faults: bool) -> InfraslamConfig:
    cfg = InfraslamConfig()
    cfg.sim.duration_s = SHORT_S
    cfg.sim.sensors.enabled = False  # the sensor suite has its own tests; keep this one fast
    cfg.sim.previews = False
    for name, enabled in faults.items():
        getattr(cfg.sim.faults, name).enabled = enabled
    return cfg


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    out = tmp_path_factory.mktemp("sim") / "a"
    cfg = _config()
    cfg.sim.previews = True
    return simulate(cfg, out, seed=7)


GROUND_TRUTH_FILES = ("ground_truth/map.json", "ground_truth/trajectory.tum", "dead_reckoning.tum")


def test_same_seed_gives_byte_identical_ground_truth(run, tmp_path):
    again = simulate(_config(), tmp_path / "b", seed=7)
    other = simulate(_config(), tmp_path / "c", seed=8)
    for name in GROUND_TRUTH_FILES:
        assert (run.out_dir / name).read_bytes() == (again.out_dir / name).read_bytes(), name
    # The world and the navigation errors follow the seed; the survey plan does not.
    for name in ("ground_truth/map.json", "dead_reckoning.tum"):
        assert (run.out_dir / name).read_bytes() != (other.out_dir / name).read_bytes(), name


def test_outputs_are_written_and_consistent(run):
    assert LandmarkMap.load(run.map_path).pipe_runs
    truth, dr = read_tum(run.trajectory_path), read_tum(run.dead_reckoning_path)
    assert np.array_equal(truth.stamps_ns, dr.stamps_ns)
    assert truth.stamps_s[-1] == pytest.approx(SHORT_S)
    summary = json.loads((run.out_dir / "simulation.json").read_text())
    assert summary["duration_s"] == pytest.approx(SHORT_S)
    assert (run.out_dir / "preview" / "world.png").stat().st_size > 10_000
    assert (
        InfraslamConfig(
            **__import__("yaml").safe_load((run.out_dir / "config.yaml").read_text())
        ).seed
        == 7
    )


def test_mcap_opens_with_the_mcap_library(run):
    with run.mission_path.open("rb") as handle:
        reader = make_reader(handle)
        channels = {
            c.topic: reader.get_summary().schemas[c.schema_id].name
            for c in reader.get_summary().channels.values()
        }
        counts: dict[str, int] = {}
        for _, channel, _ in reader.iter_messages():
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
    topics = InfraslamConfig().mission.topics
    assert channels[topics.odometry] == "nav_msgs/msg/Odometry"
    assert channels[topics.ground_truth] == "nav_msgs/msg/Odometry"
    assert channels[topics.imu] == "sensor_msgs/msg/Imu"
    assert channels[topics.depth] == "geometry_msgs/msg/PoseWithCovarianceStamped"
    assert counts[topics.odometry] == SHORT_S * 10 + 1
    assert counts == run.message_counts


def test_mcap_decodes_with_rosbags(run):
    topics = InfraslamConfig().mission.topics
    oracle_topic = f"{topics.oracle_prefix}/stereo"
    with Mission(run.mission_path) as mission:
        odometry = [m.message for m in mission.messages([topics.odometry])]
        frames = [m.message for m in mission.messages([oracle_topic])]
    first, last = odometry[0], odometry[-1]
    assert first.header.frame_id == "odom" and first.child_frame_id == "base_link"
    pose_cov = np.asarray(last.pose.covariance).reshape(6, 6)
    twist_cov = np.asarray(last.twist.covariance).reshape(6, 6)
    assert pose_cov[0, 0] > np.asarray(odometry[5].pose.covariance)[0] > 0.0
    assert np.all(np.diag(twist_cov) > 0.0)
    assert stamp_to_ns(last.header.stamp) == round(SHORT_S * 1e9)
    observations = [obs for frame in frames for obs in decode(frame)]
    assert observations and all(obs.frame_id == "stereo" for obs in observations)
    assert any(label is not None for frame in frames for label in decode_labels(frame))


def _sensor_messages(path) -> list[tuple[str, int, bytes]]:
    with path.open("rb") as handle:
        return [
            (channel.topic, message.log_time, message.data)
            for _, channel, message in make_reader(handle).iter_messages()
            if not channel.topic.startswith(("/nav", "/sim/ground_truth", "/sim/oracle"))
        ]


def test_sensor_suite_messages_are_written_when_enabled(tmp_path):
    cfg = _config()
    cfg.sim.duration_s = 0.5
    cfg.sim.sensors.enabled = True
    assert cfg.sim.sensors.workers == 2
    result = simulate(cfg, tmp_path / "s", seed=1)
    topics = InfraslamConfig().mission.topics
    with Mission(result.mission_path) as mission:
        types = {t.name: t.msgtype for t in mission.topics() if t.count}
    assert types[topics.stereo_cloud] == "sensor_msgs/msg/PointCloud2"
    assert types[topics.sonar_image] == "marine_acoustic_msgs/msg/ProjectedSonarImage"
    # Rendering in worker processes or in this one writes the same recording.
    cfg.sim.sensors.workers = 0
    single = simulate(cfg, tmp_path / "one", seed=1)
    parallel_messages = _sensor_messages(result.mission_path)
    assert len(parallel_messages) == 2 + 2 * 3  # stereo at 0 s, sonar at 0, 0.2 and 0.4 s
    assert parallel_messages == _sensor_messages(single.mission_path)


def test_mission_writer_keeps_order_across_its_thread_and_reports_its_failures(tmp_path):
    """MissionWriter builds and compresses records in a thread: messages stay in the order
    written (a topic declared midway included), and a failure in that thread is raised."""
    string = typestore().types["std_msgs/msg/String"]
    path = tmp_path / "m.mcap"
    with MissionWriter(path) as writer:
        writer.add_topic("/a", "std_msgs/msg/String")
        for k in range(300):
            writer.write("/a", k, string(data=f"a{k}" * 2000))  # several chunks
        writer.add_topic("/b", "std_msgs/msg/String")
        writer.write("/b", 300, string(data="b"))
    with path.open("rb") as handle:
        read = [(c.topic, m.log_time) for _, c, m in make_reader(handle).iter_messages()]
    assert read == [("/a", k) for k in range(300)] + [("/b", 300)]
    broken = tmp_path / "broken.mcap"
    with pytest.raises(MissionError, match="writing failed"), MissionWriter(broken) as writer:
        writer.add_topic("/a", "std_msgs/msg/String")
        writer.write_cdr("/a", 0, 12345)  # not bytes: rosbags fails in the writer thread
    assert not broken.exists()


# ------------------------------------------------------------------------------ faults


def test_faults_are_off_by_default_and_switch_on():
    faults = FaultsConfig()
    seconds = np.arange(0.0, 200.0, 0.1)
    assert dvl_lock_mask(faults.dvl_dropout, seconds).all()
    assert not heading_bias_offsets(faults.heading_jump, seconds).any()
    frames = FrameFaults(faults, stream(0, "f"))
    assert {frames.copies() for _ in range(200)} == {1} and frames.stamp(123) == 123
    assert clutter_count(faults.clutter, stream(0, "c")) == 0
    assert (
        spurious_objects(faults.clutter, np.zeros((1, 3)), lambda x, y: 0.0, stream(0, "s")) == []
    )

    for fault in (
        faults.dvl_dropout,
        faults.heading_jump,
        faults.frames,
        faults.jitter,
        faults.clutter,
    ):
        fault.enabled = True
    locked = dvl_lock_mask(faults.dvl_dropout, seconds)
    expected = sum(duration for _, duration in faults.dvl_dropout.windows_s)
    assert (~locked).sum() * 0.1 == pytest.approx(expected, abs=0.2)
    offsets = heading_bias_offsets(faults.heading_jump, seconds)
    assert offsets[seconds >= faults.heading_jump.time_s] == pytest.approx(
        faults.heading_jump.jump_rad
    )
    copies = np.array([frames.copies() for _ in range(4000)])
    assert np.mean(copies == 0) == pytest.approx(faults.frames.drop_probability, abs=0.015)
    assert np.mean(copies == 2) == pytest.approx(faults.frames.duplicate_probability, abs=0.015)
    jitter = np.array([frames.stamp(10**12) - 10**12 for _ in range(2000)]) * 1e-9
    assert np.std(jitter) == pytest.approx(faults.jitter.sigma_s, rel=0.1)
    clutter = [clutter_count(faults.clutter, stream(0, "c")) for _ in range(1)]
    assert clutter[0] >= 0
    debris = spurious_objects(
        ClutterFault(enabled=True, objects=4), np.zeros((2, 3)), lambda x, y: -20.0, stream(0, "s")
    )
    assert len(debris) == 4 and all(d.id.startswith("spurious") for d in debris)


def test_frame_faults_drop_duplicate_and_jitter_oracle_frames(run, tmp_path):
    faulty = simulate(_config(frames=True, jitter=True, clutter=True), tmp_path / "f", seed=7)
    topic = f"{InfraslamConfig().mission.topics.oracle_prefix}/sonar"
    expected_frames = run.message_counts[topic]
    assert faulty.message_counts[topic] != expected_frames  # some dropped, some doubled
    with Mission(faulty.mission_path) as mission:
        items = list(mission.messages([topic]))
    log_times = np.array([item.log_time_ns for item in items])
    assert np.any(np.diff(log_times) == 0)  # a duplicated frame
    offsets = [json.loads(item.message.data)["stamp_ns"] - item.log_time_ns for item in items]
    assert 0.003 < np.std(offsets) * 1e-9 < 0.03  # stamps lie by ~10 ms about the capture time
    clean_false = sum(v for k, v in run.observation_counts.items() if k.endswith("_false"))
    faulty_false = sum(v for k, v in faulty.observation_counts.items() if k.endswith("_false"))
    assert faulty_false > clean_false + 0.2 * expected_frames  # clutter: ~0.3 a frame
    # Ground truth and navigation are untouched by frame faults.
    for name in GROUND_TRUTH_FILES:
        assert (run.out_dir / name).read_bytes() == (faulty.out_dir / name).read_bytes()


def test_dvl_dropout_and_heading_jump_change_only_the_dead_reckoning(run, tmp_path):
    cfg = _config(dvl_dropout=True, heading_jump=True)
    cfg.sim.faults.dvl_dropout.windows_s = [(8.0, 8.0)]
    cfg.sim.faults.heading_jump.time_s = 5.0
    cfg.sim.faults.heading_jump.jump_rad = math.radians(8.0)
    faulty = simulate(cfg, tmp_path / "d", seed=7)
    for name in ("ground_truth/map.json", "ground_truth/trajectory.tum"):
        assert (run.out_dir / name).read_bytes() == (faulty.out_dir / name).read_bytes()
    assert faulty.dr_final_error_percent > run.dr_final_error_percent


def _altitudes(mission_path) -> np.ndarray:
    topics = InfraslamConfig().mission.topics
    with Mission(mission_path) as mission:
        return np.array([m.message.range for m in mission.messages([topics.altitude])])


def test_dvl_altitude_is_the_height_over_the_seabed_relief(run):
    cfg = _config().sim
    truth = read_tum(run.out_dir / "ground_truth" / "trajectory.tum")
    seabed = build_world(cfg.world, seed=7).seabed
    p = truth.positions
    expected = p[:, 2] - seabed.height(p[:, 0], p[:, 1])
    measured = _altitudes(run.mission_path)
    assert measured.shape == expected.shape
    error = measured - expected
    assert abs(error.mean()) < 0.01
    assert error.std() == pytest.approx(cfg.navigation.altitude_noise_m, rel=0.3)
    # The relief makes the altitude vary along a survey flown at a constant depth.
    assert np.ptp(expected) > 0.05


def test_dvl_altitude_is_infinite_without_bottom_lock(tmp_path):
    cfg = _config(dvl_dropout=True)
    cfg.sim.faults.dvl_dropout.windows_s = [(8.0, 4.0)]
    faulty = simulate(cfg, tmp_path / "d", seed=7)
    measured = _altitudes(faulty.mission_path)
    lost = np.isinf(measured)
    assert 30 <= lost.sum() <= 50  # 4 s at 10 Hz
    assert np.all(np.isfinite(measured[:70]))
