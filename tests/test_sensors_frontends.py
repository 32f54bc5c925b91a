"""``--frontends sensors``: the frontend registry, the worker pool and the mission run on a short
simulated mission (stereo and sonar only) with one broken cloud and one broken sonar image."""

from __future__ import annotations

import dataclasses
import json
import logging
from pathlib import Path

import pytest

from frontends.oracle import encode_text
from frontends.runner import FrontendStats, select_frontends
from slam.config import InfraslamConfig, load_config
from slam.mission import Mission, MissionError, MissionWriter, TopicInfo, stamp_to_ns
from slam.pipeline import mission_inputs, run_mission

BROKEN_CLOUD = 5  # index of the stereo cloud written without fields
BROKEN_FAN = 10  # index of the sonar image written with half its range bins


def _topics(**types: str) -> list[TopicInfo]:
    return [TopicInfo(name, msgtype, 1, 0, 0) for name, msgtype in types.items()]


def test_registry_picks_the_frontends_and_says_what_it_skips() -> None:
    config = load_config(None)
    infos = _topics(
        **{
            "/stereo/points": "sensor_msgs/msg/PointCloud2",
            "/sonar/image": "marine_acoustic_msgs/msg/ProjectedSonarImage",
            "/lidar/points": "sensor_msgs/msg/PointCloud2",
            "/camera/image_raw": "sensor_msgs/msg/Image",
            "/nav/odometry": "nav_msgs/msg/Odometry",
        }
    )
    selection = select_frontends(config, infos)
    assert {t: s.sensor for t, s in selection.streams.items()} == {
        "/stereo/points": "stereo",
        "/sonar/image": "sonar",
    }
    assert selection.skipped == [
        "skipping /lidar/points (sensor_msgs/msg/PointCloud2): there is no lidar frontend yet",
        "skipping /camera/image_raw (sensor_msgs/msg/Image): there is no camera frontend yet",
    ]
    frontends = selection.build(config)
    assert {t: f.frame_id for t, f in frontends.items()} == {
        "/stereo/points": "stereo",
        "/sonar/image": "sonar",
    }

    config.frontends.stereo.enabled = False
    config.mission.topics.sonar_image = "/sonar/polar"
    infos = _topics(
        **{"/stereo/points": "sensor_msgs/msg/PointCloud2", "/sonar/polar": "std_msgs/msg/String"}
    )
    selection = select_frontends(config, infos)
    assert selection.streams == {}
    assert selection.skipped[0] == (
        "skipping /stereo/points (sensor_msgs/msg/PointCloud2): frontends.stereo.enabled is false"
    )
    assert selection.skipped[1].startswith("skipping /sonar/polar (std_msgs/msg/String): the sonar")
    assert "mission.topics.sonar_image" in selection.skipped[1]


def _config(workers: int) -> InfraslamConfig:
    config = load_config(None)
    config.frontends.runner.workers = workers
    config.output.write_report = False
    config.output.write_recording = False
    config.output.write_exports = False
    config.evaluation.alignment = "none"  # 10 s of a straight survey line: no SE(3) fit
    return config


@pytest.fixture(scope="module")
def mission(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """10 s of the seed-11 survey (stereo and sonar), with a broken cloud and sonar image."""
    from sim.mission import simulate

    config = load_config(None)
    config.sim.duration_s = 10.0
    sensors = config.sim.sensors
    sensors.lidar.enabled = sensors.camera.enabled = sensors.labels = False
    sensors.workers = 0
    simulated = simulate(config, tmp_path_factory.mktemp("sim"), seed=11).mission_path
    broken = simulated.parent / "broken" / "mission.mcap"
    seen = {"/stereo/points": 0, "/sonar/image": 0}
    with Mission(simulated) as source, MissionWriter(broken) as writer:
        for info in source.topics():
            writer.add_topic(info.name, info.msgtype)
        for item in source.messages([info.name for info in source.topics()]):
            message = item.message
            index = seen.get(item.topic)
            if index is not None:
                seen[item.topic] += 1
            if item.topic == "/stereo/points" and index == BROKEN_CLOUD:
                message = dataclasses.replace(message, fields=[])
            if item.topic == "/sonar/image" and index == BROKEN_FAN:
                half = message.ranges[: len(message.ranges) // 2]
                message = dataclasses.replace(message, ranges=half)
            writer.write(item.topic, item.log_time_ns, message)
    (broken.parent / "ground_truth").symlink_to(simulated.parent / "ground_truth")
    return broken


def test_a_run_from_the_frontends_survives_broken_frames(
    mission: Path, tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    with caplog.at_level(logging.WARNING):
        result = run_mission(mission, _config(0), tmp_path / "run", "sensors", progress=False)
    metrics = json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert metrics["complete"] is True
    topics = metrics["frontends"]["topics"]
    assert topics["/stereo/points"]["frames"] == 11 and topics["/sonar/image"]["frames"] == 51
    for topic in ("/stereo/points", "/sonar/image"):
        assert topics[topic]["failed"] == 1, topic
        assert topics[topic]["observations"] > 0, topic
    assert topics["/stereo/points"]["first_error"].startswith(f"{BROKEN_CLOUD * 10**9} ns: ")
    failures = [r.getMessage() for r in caplog.records if "the frontend failed" in r.getMessage()]
    assert len(failures) == 2 and any("/sonar/image" in line for line in failures)
    assert result.result is not None and result.result.stats["factors_landmark"] > 0
    assert len(result.result.trajectory) >= 3 and metrics["trajectory"]["slam"]["ate_rmse_m"] > 0
    assert (tmp_path / "run" / "trajectory_slam.tum").is_file()


def _inputs(mission: Path, workers: int) -> tuple[list[tuple[str, int, str]], FrontendStats]:
    config = _config(workers)
    config.mission.duration_s = 6.0
    stats = FrontendStats()
    out = []
    for item in mission_inputs(mission, config, "sensors", progress=False, stats=stats):
        text = encode_text(item.stamp_ns, "-", [item.value]) if item.kind == "observation" else ""
        out.append((item.kind, item.stamp_ns, text))
    return out, stats


def test_inputs_are_in_time_order_and_the_same_with_one_and_two_workers(mission: Path) -> None:
    one, stats_one = _inputs(mission, 1)
    two, stats_two = _inputs(mission, 2)
    assert one == two
    assert stats_one.topics["/sonar/image"].failed == 1
    assert stats_one.topics["/stereo/points"].frames == stats_two.topics["/stereo/points"].frames
    assert one[0][0] == "start"
    frames = {json.loads(text)["observations"][0]["frame_id"] for _, _, text in one if text}
    assert frames == {"stereo", "sonar"}  # the rig's frame names, for base_T_<frame>
    stamps = [stamp for _, stamp, _ in one]
    assert stamps == sorted(stamps)  # observations interleaved with navigation by time


def test_a_mission_without_frontend_topics_is_refused_plainly(mission: Path) -> None:
    config = _config(0)
    config.frontends.stereo.enabled = config.frontends.sonar.enabled = False
    with pytest.raises(MissionError, match=r"frontends\.stereo\.enabled is false"):
        next(mission_inputs(mission, config, "sensors", progress=False))


def test_sonar_frames_carry_the_latest_dvl_altitude(mission: Path) -> None:
    from frontends.runner import SensorFrame
    from slam.pipeline import _decoded

    config = _config(0)
    topics = config.mission.topics
    with Mission(mission) as recording:
        altitudes = {
            stamp_to_ns(m.message.header.stamp): m.message.range
            for m in recording.messages([topics.altitude])
        }
        messages = recording.messages([topics.odometry, topics.altitude, topics.sonar_image])
        frames = [
            item
            for item in _decoded(messages, config, {topics.sonar_image}, sensors=True)
            if isinstance(item, SensorFrame)
        ]
    assert len(frames) == 51
    for frame in frames[1:]:  # the first ping may precede the first DVL reading
        latest = max(stamp for stamp in altitudes if stamp <= frame.stamp_ns)
        assert frame.navigation.altitude_m == pytest.approx(altitudes[latest])


def test_a_sonar_frame_at_the_seabed_gives_no_observations_not_an_error(mission: Path) -> None:
    from frontends.base import NavigationContext
    from frontends.runner import SonarMessageFrontend
    from frontends.sonar import fan_from_message

    config = _config(0)
    frontend = SonarMessageFrontend(config.frontends.sonar, config.rig.base_T("sonar"))
    with Mission(mission) as recording:
        item = next(iter(recording.messages([config.mission.topics.sonar_image])))
    stamp = stamp_to_ns(item.message.header.stamp)
    in_pipe = NavigationContext(stamp, altitude_m=0.05)  # the sonar would sit under the seabed
    assert frontend.process_message(item.message, item.msgtype, in_pipe) == []
    assert not frontend.frontend.above_seabed(0.05, 0.0, 0.0)
    assert frontend.frontend.above_seabed(2.0, 0.0, 0.0)
    fan, full_scale = fan_from_message(item.message, config.frontends.sonar, item.msgtype)
    with pytest.raises(ValueError, match="below the seabed"):  # asked directly: bad input
        frontend.frontend.detect(fan, stamp, full_scale, altitude_m=0.05)
