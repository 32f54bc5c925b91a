"""Mission I/O on real recordings (ROS1, ROS2 sqlite3, MCAP) and on damaged input."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from slam.mission import (
    Mission,
    MissionError,
    MissionWriter,
    SonarFan,
    array_to_image,
    array_to_pointcloud2,
    fan_to_sonar_image,
    image_to_array,
    mission_info,
    odometry_trajectory,
    pointcloud2_to_array,
    sonar_image_to_fan,
)
from tests.conftest import real_data

# name -> {topic: count}, first and last message stamps (ns), read once with rosbags and
# cross-checked against the data README.
EXPECTED = {
    "robot_localization_test2.bag": (
        {"/imu/data": 3061, "/jackal_velocity_controller/odom": 3060},
        47_580_000_000,
        108_781_000_000,
    ),
    "tf_example.bag": (
        {"/tf": 517, "/tf_static": 1},
        1_714_741_164_111_822_142,
        1_714_741_215_796_545_476,
    ),
    "tf_example_ros2": (
        {"/tf": 517, "/tf_static": 1},
        1_714_741_164_111_822_142,
        1_714_741_215_796_545_476,
    ),
    "nav2_turtlebot.mcap": (
        {"/odom": 2639, "/tf": 5422, "/tf_static": 1, "/amcl_pose": 135},
        1_778_234_353_382_747_000,
        1_778_234_450_738_043_000,
    ),
}


def _cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-c", "from slam.cli import main; main()", *args],
        capture_output=True,
        text=True,
        timeout=120,
    )


@pytest.mark.parametrize("name", sorted(EXPECTED))
def test_info_on_real_bags(name):
    path = real_data(f"bags/{name}")
    counts, start_ns, end_ns = EXPECTED[name]
    info = mission_info(path)
    assert {t["name"]: t["count"] for t in info["topics"]} == counts
    assert info["start_ns"] == start_ns and info["end_ns"] == end_ns


def test_info_cli_json_on_the_jackal_bag():
    path = real_data("bags/robot_localization_test2.bag")
    result = _cli("info", str(path), "--json")
    assert result.returncode == 0, result.stderr
    info = json.loads(result.stdout)
    assert set(info) >= {"path", "start_ns", "end_ns", "topics"}
    topics = {t["name"]: t for t in info["topics"]}
    assert topics["/imu/data"]["count"] == 3061
    assert topics["/jackal_velocity_controller/odom"]["count"] == 3060
    assert topics["/imu/data"]["type"] == "sensor_msgs/msg/Imu"
    assert topics["/imu/data"]["rate_hz"] == pytest.approx(50.0, abs=0.1)
    assert info["suggested_topics"]["odometry"] == "/jackal_velocity_controller/odom"


def test_dead_reckoning_from_wheel_odometry():
    path = real_data("bags/robot_localization_test2.bag")
    trajectory = odometry_trajectory(path, "/jackal_velocity_controller/odom")
    assert len(trajectory) == 3060
    assert np.all(np.diff(trajectory.stamps_ns) >= 0)
    assert 10.0 < trajectory.path_length_m() < 500.0
    assert np.allclose(np.linalg.det(trajectory.poses[:, :3, :3]), 1.0)


def _damaged(tmp_path, name: str, fraction: float):
    source = real_data(f"bags/{name}")
    data = source.read_bytes()
    target = tmp_path / f"cut_{name}"
    target.write_bytes(data[: int(len(data) * fraction)])
    return target


@pytest.mark.parametrize("name", ["robot_localization_test2.bag", "nav2_turtlebot.mcap"])
def test_bag_cut_in_half_is_refused_in_at_most_three_lines(tmp_path, name):
    cut = _damaged(tmp_path, name, 0.5)
    result = _cli("info", str(cut))
    assert result.returncode != 0
    lines = result.stderr.strip().splitlines()
    assert 1 <= len(lines) <= 3
    assert "Traceback" not in result.stderr
    assert str(cut) in result.stderr


def test_bad_inputs_name_the_file(tmp_path):
    empty = tmp_path / "empty.bag"
    empty.write_bytes(b"")
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(np.random.default_rng(1).integers(0, 255, 4096, dtype=np.uint8).tobytes())
    for path in (empty, junk, tmp_path / "missing.bag"):
        with pytest.raises(MissionError, match=str(path.name)):
            mission_info(path)


def test_missing_topic_and_wrong_type_are_named():
    path = real_data("bags/robot_localization_test2.bag")
    with Mission(path) as mission:
        with pytest.raises(MissionError, match="'/nav/odometry' not found"):
            list(mission.messages(["/nav/odometry"]))
        with pytest.raises(MissionError, match="expected nav_msgs/msg/Odometry"):
            list(mission.messages(["/imu/data"], {"/imu/data": ("nav_msgs/msg/Odometry",)}))


def test_written_mcap_reads_back_with_rosbags_and_mcap(tmp_path):
    from mcap.reader import make_reader

    path = tmp_path / "m.mcap"
    rng = np.random.default_rng(0)
    cloud = np.zeros(100, dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("rgb", "<u4")])
    cloud["x"] = rng.normal(size=100)
    fan = SonarFan(
        rng.integers(0, 255, (64, 16)).astype(np.float32),
        np.linspace(0.1, 10, 64),
        np.linspace(-1.1, 1.1, 16),
        np.radians(20.0),
    )
    image = rng.integers(0, 255, (12, 16, 3), dtype=np.uint8)
    with MissionWriter(path) as writer:
        writer.add_topic("/stereo/points", "sensor_msgs/msg/PointCloud2")
        writer.add_topic("/sonar/image", "marine_acoustic_msgs/msg/ProjectedSonarImage")
        writer.add_topic("/camera/image_raw", "sensor_msgs/msg/Image")
        writer.write("/stereo/points", 10, array_to_pointcloud2(cloud, 10, "stereo"))
        writer.write("/sonar/image", 20, fan_to_sonar_image(fan, 20))
        writer.write("/camera/image_raw", 30, array_to_image(image, "rgb8", 30, "camera"))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["m.mcap"]
    with path.open("rb") as handle:
        schemas = {schema.name for schema, _, _ in make_reader(handle).iter_messages()}
    assert "marine_acoustic_msgs/msg/ProjectedSonarImage" in schemas
    with Mission(path) as mission:
        items = list(mission.messages(["/stereo/points", "/sonar/image", "/camera/image_raw"]))
    assert [i.log_time_ns for i in items] == [10, 20, 30]
    assert np.array_equal(pointcloud2_to_array(items[0].message)["x"], cloud["x"])
    back = sonar_image_to_fan(items[1].message)
    assert np.allclose(back.azimuths_rad, fan.azimuths_rad, atol=1e-6)
    assert np.array_equal(back.intensity, fan.intensity)
    assert back.elevation_aperture_rad == pytest.approx(np.radians(20.0), rel=1e-6)
    assert np.array_equal(image_to_array(items[2].message), image)


def test_writer_crash_leaves_no_file(tmp_path):
    path = tmp_path / "m.mcap"
    with pytest.raises(RuntimeError), MissionWriter(path) as writer:
        writer.add_topic("/x", "std_msgs/msg/String")
        raise RuntimeError("boom")
    assert list(tmp_path.iterdir()) == []


def test_writer_compresses_chunks_with_zstd(tmp_path):
    from mcap.reader import make_reader

    path = tmp_path / "m.mcap"
    mask = np.zeros((720, 960), np.uint8)  # a label mask: mostly empty, as the simulator's
    mask[200:300, 100:700] = 3
    with MissionWriter(path) as writer:
        writer.add_topic("/sim/labels/camera", "sensor_msgs/msg/Image")
        for k in range(3):
            writer.write("/sim/labels/camera", k, array_to_image(mask, "mono8", k, "camera"))
    with path.open("rb") as handle:
        chunks = make_reader(handle).get_summary().chunk_indexes
    assert chunks and {c.compression for c in chunks} == {"zstd"}
    assert sum(c.compressed_size for c in chunks) < 0.05 * sum(c.uncompressed_size for c in chunks)
    assert path.stat().st_size < 0.05 * 3 * mask.size
    with Mission(path) as mission:
        items = list(mission.messages(["/sim/labels/camera"]))
    assert [i.log_time_ns for i in items] == [0, 1, 2]
    assert np.array_equal(image_to_array(items[2].message), mask)
