"""Simulated sensors: stereo depth noise, sonar returns and shadows, LiDAR rings, camera holes,
schedules and message round trips."""

from __future__ import annotations

import json

import numpy as np
import pytest
from conftest import real_data

from frontends.observations import PipeEnd, PointKind
from landmarks.types import LandmarkMap, PipeRun
from sim.layout import Seabed
from sim.layout import build_world as build_layout
from sim.sensors import SensorSuite
from sim.sensors.labels import LabelClass
from slam.config import InfraslamConfig
from slam.mission import image_to_array, pointcloud2_to_array, sonar_image_to_fan, typestore

SEABED_Z = -20.0
PIPE_X = 5.0
PIPE_DIAMETER = 0.22


def _pose(x: float, y: float, z: float, yaw: float = 0.0) -> np.ndarray:
    transform = np.eye(4)
    c, s = np.cos(yaw), np.sin(yaw)
    transform[:3, :3] = [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]
    transform[:3, 3] = [x, y, z]
    return transform


def _config(*sensors: str) -> InfraslamConfig:
    cfg = InfraslamConfig()
    for name in ("stereo", "sonar", "lidar", "camera"):
        getattr(cfg.sim.sensors, name).enabled = name in sensors
    return cfg


def _flat_world() -> tuple[LandmarkMap, Seabed]:
    """A flat seabed with one pipe along y at x = PIPE_X, lying on it."""
    seabed = Seabed(SEABED_Z, np.zeros(1), np.zeros((1, 2)), np.zeros(1))
    z = SEABED_Z + PIPE_DIAMETER / 2
    run = PipeRun(
        "run-0",
        np.array([PIPE_X, -15.0, z]),
        np.array([PIPE_X, 15.0, z]),
        PIPE_DIAMETER,
        PipeEnd.CUT,
        PipeEnd.CUT,
    )
    return LandmarkMap(pipe_runs=[run]), seabed


def _by_topic(messages):
    return {topic: message for topic, _, message in messages}


@pytest.fixture(scope="module")
def layout():
    return build_layout(InfraslamConfig().sim.world, seed=5)


def test_stereo_depth_noise_grows_with_range_squared():
    gt_map, seabed = _flat_world()
    cfg = _config("stereo")
    suite = SensorSuite(gt_map, seabed, cfg, np.random.default_rng(1))
    camera_below_base = -cfg.rig.base_T("stereo")[2, 3]
    spread = {}
    for height in (1.2, 2.4):
        # Far from the pipe, looking straight down on flat sand: every pixel's true depth is
        # the camera height, so the spread of z is the depth noise.
        base_z = SEABED_Z + height + camera_below_base
        messages = _by_topic(suite.render(_pose(-5.0, 0.0, base_z), int(height * 1e10)))
        cloud = pointcloud2_to_array(messages[cfg.mission.topics.stereo_cloud])
        assert len(cloud) > 5000
        np.testing.assert_allclose(np.median(cloud["z"]), height, atol=0.01)
        spread[height] = np.std(cloud["z"])
    # Depth sigma = z^2 sigma_d / (f B): twice the range, four times the noise.
    assert 3.0 < spread[2.4] / spread[1.2] < 5.5
    stereo = cfg.sim.sensors.stereo
    expected = 2.4**2 * stereo.disparity_noise_px / (stereo.focal_px * stereo.baseline_m)
    np.testing.assert_allclose(spread[2.4], expected, rtol=0.25)


def test_stereo_labels_lie_on_the_pipe_and_the_seabed():
    gt_map, seabed = _flat_world()
    cfg = _config("stereo")
    suite = SensorSuite(gt_map, seabed, cfg, np.random.default_rng(2))
    world_T_body = _pose(PIPE_X - 0.3, 0.0, SEABED_Z + 1.8, yaw=np.pi / 2)
    messages = _by_topic(suite.render(world_T_body, 0))
    cloud = pointcloud2_to_array(messages[cfg.mission.topics.stereo_cloud])
    labels = pointcloud2_to_array(messages["/sim/labels/stereo"])
    assert len(labels) == len(cloud) and 20_000 < len(cloud) < 45_000
    np.testing.assert_array_equal(labels["x"], cloud["x"])
    xyz = np.column_stack([cloud["x"], cloud["y"], cloud["z"]]).astype(float)
    world_T_stereo = world_T_body @ cfg.rig.base_T("stereo")
    p_world = xyz @ world_T_stereo[:3, :3].T + world_T_stereo[:3, 3]
    pipe = labels["class"] == LabelClass.PIPE
    assert pipe.sum() > 1000 and np.all(labels["instance"][pipe] == 1)
    radial = np.hypot(p_world[pipe, 0] - PIPE_X, p_world[pipe, 2] - (SEABED_Z + PIPE_DIAMETER / 2))
    assert abs(np.median(radial) - PIPE_DIAMETER / 2) < 0.005
    sand = labels["class"] == LabelClass.SEABED
    assert abs(np.median(p_world[sand, 2]) - SEABED_Z) < 0.005
    # Yellow pipe, not sand-coloured: red and green dominate blue on the pipe.
    rgb = cloud["rgb"].view("<u4")
    red, blue = (rgb >> 16) & 255, rgb & 255
    assert np.median(red[pipe].astype(int) - blue[pipe]) > 30
    # The occlusion and lamp shadows beside the pipe leave gaps: no points are labelled where
    # the right camera cannot see.
    assert len(cloud) < 0.95 * (cfg.sim.sensors.stereo.width_px // 4) * (
        cfg.sim.sensors.stereo.height_px // 4
    )


def test_stereo_cloud_resembles_the_real_uib_clouds():
    import open3d as o3d

    folder = real_data("stereo_uib/pointclouds")
    counts, depths, colours = [], [], []
    for index in range(0, 25, 3):
        real = o3d.io.read_point_cloud(str(folder / f"{index}.pcd"))
        counts.append(len(real.points))
        depths.append(np.median(np.asarray(real.points)[:, 2]))
        colours.append(np.median(np.asarray(real.colors), axis=0))
    gt_map, seabed = _flat_world()
    cfg = _config("stereo")
    suite = SensorSuite(gt_map, seabed, cfg, np.random.default_rng(8))
    camera_below_base = -cfg.rig.base_T("stereo")[2, 3]
    height = float(np.median(depths))
    world_T_body = _pose(PIPE_X - 0.3, 0.0, SEABED_Z + height + camera_below_base, yaw=np.pi / 2)
    cloud = pointcloud2_to_array(_by_topic(suite.render(world_T_body, 0))["/stereo/points"])
    # As many points as the real keyframe clouds, and the same grey (white-balanced) colour.
    assert 0.5 < len(cloud) / np.median(counts) < 2.0
    rgb = cloud["rgb"].view("<u4")
    simulated = (
        np.median(np.column_stack([(rgb >> 16) & 255, (rgb >> 8) & 255, rgb & 255]), 0) / 255
    )
    real_colour = np.median(colours, axis=0)
    np.testing.assert_allclose(simulated, real_colour, atol=0.08)


@pytest.mark.parametrize("model", ["gemini_720is", "oculus_m750d_1200khz"])
def test_sonar_shows_the_pipe_return_and_its_shadow(model):
    gt_map, seabed = _flat_world()
    cfg = _config("sonar")
    cfg.sim.sensors.sonar.model = model
    suite = SensorSuite(gt_map, seabed, cfg, np.random.default_rng(3))
    world_T_body = _pose(-1.0, 0.0, SEABED_Z + 2.0)
    messages = _by_topic(suite.render(world_T_body, 0))
    fan = sonar_image_to_fan(messages[cfg.mission.topics.sonar_image])
    labels = image_to_array(messages["/sim/labels/sonar"])
    assert labels.shape == fan.intensity.shape == (len(fan.ranges_m), 512)
    # The sonar frame is FLU and tilted down: predict the ranges in the central beams.
    origin = (world_T_body @ cfg.rig.base_T("sonar"))[:3, 3]
    dx, dz = PIPE_X - origin[0], origin[2] - (SEABED_Z + PIPE_DIAMETER / 2)
    front = np.hypot(dx, dz) - PIPE_DIAMETER / 2
    # The shadow ends where the ray grazing the pipe top meets the seabed.
    top = SEABED_Z + PIPE_DIAMETER
    shadow_end_x = dx * (origin[2] - SEABED_Z) / (origin[2] - top)
    shadow_end = np.hypot(shadow_end_x, origin[2] - SEABED_Z)
    central = np.abs(fan.azimuths_rad) < np.radians(10.0)

    def window(low: float, high: float) -> np.ndarray:
        rows = (fan.ranges_m >= low) & (fan.ranges_m < high)
        return fan.intensity[np.ix_(rows, central)]

    seabed_before = window(front - 0.8, front - 0.2).mean()
    pipe_return = window(front - 0.05, front + 0.15).mean()
    shadow = window(front + 0.3, shadow_end - 0.1).mean()
    seabed_after = window(shadow_end + 0.2, shadow_end + 1.0).mean()
    # 8-bit log display: 25 levels are about 3 dB.
    assert pipe_return > seabed_before + 30
    assert shadow < seabed_before - 40 and seabed_after > shadow + 30
    rows = (fan.ranges_m >= front - 0.05) & (fan.ranges_m < front + 0.15)
    assert np.mean(labels[np.ix_(rows, central)] == LabelClass.PIPE) > 0.3
    rows = (fan.ranges_m >= front + 0.3) & (fan.ranges_m < shadow_end - 0.1)
    assert not np.any(labels[np.ix_(rows, central)] == LabelClass.PIPE)


def test_sonar_label_is_the_scenes_not_the_pings_draw():
    """Image and label come from one elevation integral of fixed rays: pings of one pose with
    other random draws differ in their speckle only, and the label from the fixed and edge rays
    is the one 32 rays in every slice give (the fixed rays alone miss the pipe's edges)."""
    from sim.sensors.sonar import _Rays
    from sim.sensors.vectors import rotate

    gt_map, seabed = _flat_world()
    cfg = _config("sonar")
    world_T_body = _pose(-1.0, 0.0, SEABED_Z + 2.0, yaw=0.4)
    pings = []
    for seed in (3, 4):
        suite = SensorSuite(gt_map, seabed, cfg, np.random.default_rng(seed))
        pings.append(_by_topic(suite.render(world_T_body, 0)))
    images = [ping[cfg.mission.topics.sonar_image].image.data for ping in pings]
    labels = [image_to_array(ping["/sim/labels/sonar"]) for ping in pings]
    assert not np.array_equal(*images)
    np.testing.assert_array_equal(*labels)
    sonar = suite._slots[0].sensor
    world_T_sonar = world_T_body @ cfg.rig.base_T("sonar")

    def pipe_label(rays: _Rays) -> np.ndarray:
        directions = rotate(rays.directions, world_T_sonar[:3, :3])
        hits = sonar.world.scene.cast(world_T_sonar[:3, 3], directions)
        footprints = sonar._footprints(
            directions, hits.t, hits.normals, hits.label, rays.beam, rays.weight,
            rays.elevation_step,
        )
        return sonar._labels(sonar._summed([footprints])) == LabelClass.PIPE

    def dice(a: np.ndarray, b: np.ndarray) -> float:
        return 2.0 * np.sum(a & b) / (a.sum() + b.sum())

    dense = pipe_label(
        _Rays.make(sonar.cast_azimuths, cfg.sim.sensors.sonar.elevation_rays,
                   sonar.fan.vertical_rad, 32)
    )
    assert dense.sum() > 1000
    assert dice(labels[0] == LabelClass.PIPE, dense) > 0.93
    assert dice(pipe_label(sonar.rays), dense) < 0.85


def test_lidar_rings_and_wall_inside_the_sewer(layout):
    cfg = _config("lidar")
    suite = SensorSuite(layout.map, layout.seabed, cfg, np.random.default_rng(4))
    index = next(i for i, r in enumerate(layout.map.pipe_runs) if r.id.startswith("sewer"))
    run = layout.map.pipe_runs[index]
    axis_point = run.p0_world + 3.0 * run.direction_world
    world_T_body = _pose(*(axis_point - [0.0, 0.0, 0.12]))
    messages = _by_topic(suite.render(world_T_body, 0))
    scan = pointcloud2_to_array(messages[cfg.mission.topics.lidar_cloud])
    labels = pointcloud2_to_array(messages["/sim/labels/lidar"])
    lidar = cfg.sim.sensors.lidar
    assert 0.9 * (1 - lidar.dropout) * 16 * 1800 < len(scan) <= 16 * 1800
    elevation = np.arctan2(scan["z"], np.hypot(scan["x"], scan["y"]))
    rings = np.linspace(*lidar.vertical_fov_rad, lidar.rings)
    assert set(np.unique(scan["ring"])) == set(range(16))
    np.testing.assert_allclose(elevation, rings[scan["ring"]], atol=1e-4)
    azimuth = np.mod(np.arctan2(scan["y"], scan["x"]), 2 * np.pi)
    steps = azimuth / lidar.azimuth_resolution_rad
    np.testing.assert_allclose(steps, np.round(steps), atol=1e-2)
    # Wall points are at the sewer radius from its axis (with +-3 cm range noise).
    world_T_lidar = world_T_body @ cfg.rig.base_T("lidar")
    xyz = np.column_stack([scan["x"], scan["y"], scan["z"]]).astype(float)
    p_world = xyz @ world_T_lidar[:3, :3].T + world_T_lidar[:3, 3]
    wall = labels["class"] == LabelClass.SEWER_WALL
    rel = p_world[wall] - run.p0_world
    radial = np.linalg.norm(rel - np.outer(rel @ run.direction_world, run.direction_world), axis=1)
    assert abs(np.median(radial) - run.diameter_m / 2) < 0.01
    # Outside the sewer the LiDAR is silent.
    assert suite.render(_pose(0.0, 0.0, -18.0), 10**9) == []


def test_camera_sees_a_hole_in_the_dark_net(layout):
    cfg = _config("camera")
    suite = SensorSuite(layout.map, layout.seabed, cfg, np.random.default_rng(5))
    hole_index, hole = next(
        (i, p) for i, p in enumerate(layout.map.points) if p.kind == PointKind.HOLE
    )
    camera_ahead = cfg.rig.base_T("camera")[0, 3]
    # Facing the panel (normal -y) from 1 m, camera centred on the hole.
    world_T_body = _pose(
        hole.p_world[0], hole.p_world[1] - 1.0 - camera_ahead, hole.p_world[2], np.pi / 2
    )
    messages = _by_topic(suite.render(world_T_body, 0))
    image = image_to_array(messages[cfg.mission.topics.camera_image])
    mask = image_to_array(messages["/sim/labels/camera"])
    info = messages[cfg.mission.topics.camera_info]
    assert image.shape == (480, 640, 3) and mask.shape == (480, 640)
    assert info.k[0] == pytest.approx(320 / np.tan(cfg.sim.sensors.camera.horizontal_fov_rad / 2))
    holes = json.loads(messages["/sim/labels/camera_holes"].data)["holes"]
    seen = {h["id"]: h for h in holes}
    assert hole.id in seen and seen[hole.id]["instance"] == hole_index + 1
    u0, v0, u1, v1 = seen[hole.id]["box"]
    assert u0 < 320 < u1 and v0 < 240 < v1
    np.testing.assert_allclose(seen[hole.id]["p_camera"], [0.0, 0.0, 1.0], atol=0.01)
    assert mask[240, 320] == LabelClass.HOLE
    # Seed 003: the net is darker than the water behind it, most clearly in blue.
    blue = image[..., 2].astype(float)
    assert blue[mask == LabelClass.NET].mean() < blue[mask == LabelClass.HOLE].mean() - 15
    assert 0.1 < np.mean(mask == LabelClass.NET) < 0.6


def test_each_sensor_keeps_its_own_rate_and_world(layout, tmp_path):
    cfg = _config("stereo", "sonar", "lidar", "camera")
    suite = SensorSuite(layout.map, layout.seabed, cfg, np.random.default_rng(6))
    topics = dict(suite.connections())
    assert topics[cfg.mission.topics.sonar_image] == "marine_acoustic_msgs/msg/ProjectedSonarImage"
    counts: dict[str, int] = {}
    # 2 s over the pipe field at the trajectory's 50 Hz.
    for k in range(100):
        x = -1.0 + 0.4 * k / 50
        for topic, _, _ in suite.render(_pose(x, 0.0, -18.0), k * 20_000_000):
            counts[topic] = counts.get(topic, 0) + 1
    assert counts[cfg.mission.topics.stereo_cloud] == 2  # 1 Hz
    assert counts[cfg.mission.topics.sonar_image] == 10  # 5 Hz
    assert cfg.mission.topics.lidar_cloud not in counts
    assert cfg.mission.topics.camera_image not in counts
    stats = suite.stats()
    assert stats["stereo"].frames == 2 and stats["lidar"].frames == 0
    written = suite.previews(tmp_path)
    assert {p.name for p in written} == {"preview_stereo.png", "preview_sonar.png"}
    assert all(p.stat().st_size > 10_000 for p in written)


def test_every_message_survives_cdr_serialization(layout):
    cfg = _config("stereo", "sonar", "lidar", "camera")
    suite = SensorSuite(layout.map, layout.seabed, cfg, np.random.default_rng(7))
    store = typestore()
    hole = layout.map.points_of(PointKind.HOLE)[0]
    sewer = next(r for r in layout.map.pipe_runs if r.id.startswith("sewer"))
    inside = sewer.p0_world + 2.0 * sewer.direction_world - [0.0, 0.0, 0.1]
    poses = [
        _pose(1.0, 0.0, -18.0),
        _pose(hole.p_world[0], hole.p_world[1] - 1.5, hole.p_world[2], np.pi / 2),
        _pose(*inside),
    ]
    seen = set()
    for k, pose in enumerate(poses):
        for topic, msgtype, message in suite.render(pose, k * 10**10):
            data = store.serialize_cdr(message, msgtype)
            back = store.deserialize_cdr(data, msgtype)
            if msgtype == "std_msgs/msg/String":
                assert json.loads(back.data) == json.loads(message.data)
            else:
                assert back.header.stamp.sec == k * 10
                assert back.header.frame_id == message.header.frame_id
            if msgtype == "sensor_msgs/msg/PointCloud2":
                np.testing.assert_array_equal(
                    pointcloud2_to_array(back), pointcloud2_to_array(message)
                )
            elif msgtype == "sensor_msgs/msg/Image":
                np.testing.assert_array_equal(image_to_array(back), image_to_array(message))
            elif msgtype == "marine_acoustic_msgs/msg/ProjectedSonarImage":
                np.testing.assert_array_equal(
                    sonar_image_to_fan(back).intensity, sonar_image_to_fan(message).intensity
                )
            seen.add(topic)
    assert seen == {topic for topic, _ in suite.connections()}


def test_sonar_bin_energy_and_dominant_class_match_a_dense_sum():
    """The sonar spreads only the (class, beam) rows that occur; the result must be the
    dense per-class sum, the dominant class its argmax (the first of equals) and its energy the
    max."""
    from sim.sensors.sonar import _energy_by_class, _exponential

    rng = np.random.default_rng(2)
    n_beams, n_bins, n = 64, 80, 900
    klass = rng.integers(0, 4, n)
    # Class 0 everywhere (the seabed), the others on blocks of beams, one of them broken.
    beam = np.where(klass == 0, rng.integers(0, n_beams, n), 8 * klass + rng.integers(0, 6, n))
    beam[klass == 3] = rng.choice([2, 3, 40, 41], int(np.sum(klass == 3)))
    first = rng.integers(0, n_bins, n)
    last = np.minimum(first + rng.integers(1, 12, n), n_bins)
    density = rng.random(n)
    dense = np.zeros((4, n_beams, n_bins))
    for k, b, f, la, d in zip(klass, beam, first, last, density, strict=True):
        dense[k, b, f:la] += d
    total, dominant, best = _energy_by_class(klass, beam, first, last, density, n_beams, n_bins)
    np.testing.assert_allclose(total, dense.sum(axis=0), atol=1e-5)
    np.testing.assert_allclose(best, dense.max(axis=0), atol=1e-5)
    lit = dense.max(axis=0) > 1e-4  # ties of exact zeros and float noise aside
    assert np.mean(dominant[lit] == dense.argmax(axis=0)[lit]) > 0.999
    draws = _exponential(rng, (400, 500))
    assert draws.dtype == np.float32 and draws.min() > 0.0
    assert abs(draws.mean() - 1.0) < 0.01 and abs(draws.var() - 1.0) < 0.03


def test_sonar_pings_serialise_as_rosbags_does(layout):
    """The sonar reuses its template's CDR bytes: they must be rosbags' own, restamped or not,
    and a ping that is not from the template goes the long way."""
    from sim.faults import restamped
    from slam.mission import SonarFan, fan_to_sonar_image

    cfg = _config("sonar")
    sonar = SensorSuite(layout.map, layout.seabed, cfg, np.random.default_rng(5))._slots[0].sensor
    store = typestore()
    msgtype = "marine_acoustic_msgs/msg/ProjectedSonarImage"
    pings = [sonar.render(_pose(1.0 + 0.5 * k, 0.0, -18.0), 10**9 + k).messages for k in range(2)]
    pings = [m for messages in pings for _, t, m in messages if t == msgtype]
    foreign = fan_to_sonar_image(
        SonarFan(np.ones((4, 3)), np.arange(4.0), np.arange(3.0), 0.2), 7, "sonar"
    )
    for message in [*pings, restamped(pings[1], 1_234_567_890_123), foreign]:
        assert sonar.serialize(msgtype, message) == bytes(store.serialize_cdr(message, msgtype))


def test_a_frame_does_not_depend_on_the_frames_rendered_before_it(layout):
    """Each frame draws its noise and faults from its own stream, so neither the order of
    rendering nor the process that renders it can change a recording."""
    cfg = _config("stereo", "sonar")
    cfg.sim.faults.jitter.enabled = True
    stamps = np.arange(4) * 300_000_000
    poses = np.stack([_pose(1.0 + 0.12 * k, 0.0, -18.0) for k in range(4)])
    in_order = SensorSuite(layout.map, layout.seabed, cfg, np.random.default_rng(3))
    tasks = in_order.schedule(stamps, poses)
    assert [(t.slot, t.index) for t in tasks] == [(0, 0), (1, 0), (1, 1), (1, 2), (1, 3)]
    forward = [in_order.frame(task) for task in tasks]
    other = SensorSuite(layout.map, layout.seabed, cfg, np.random.default_rng(3))
    backward = [other.frame(task) for task in reversed(tasks)][::-1]
    for a, b in zip(forward, backward, strict=True):
        assert a.rendered and a.records == b.records and a.copies == b.copies
    # The header stamps were jittered (the faults stream is in use) ...
    store = typestore()
    sonar_topic = cfg.mission.topics.sonar_image
    message = store.deserialize_cdr(
        dict(forward[2].records)[sonar_topic], "marine_acoustic_msgs/msg/ProjectedSonarImage"
    )
    assert message.header.stamp.sec * 10**9 + message.header.stamp.nanosec != tasks[2].stamp_ns
    # ... and another seed gives other noise.
    reseeded = SensorSuite(layout.map, layout.seabed, cfg, np.random.default_rng(4))
    assert reseeded.frame(tasks[1]).records != forward[1].records


def test_the_plan_skips_exactly_the_frames_that_would_render_nothing(layout):
    """Crossing the sewer mouth: the LiDAR renders only inside, the stereo and sonar only
    outside. The plan (``schedule``) leaves out the others, keeps every frame's index, and a
    suite without meshes (the mission's own, when workers render) plans the same frames."""
    cfg = _config("stereo", "sonar", "lidar")
    run = next(r for r in layout.map.pipe_runs if r.id.startswith("sewer"))
    along = np.linspace(-2.0, 2.0, 41)  # 1 s at 10 Hz, from 2 m outside to 2 m inside
    yaw = np.arctan2(run.direction_world[1], run.direction_world[0])
    poses = np.stack([_pose(*(run.p0_world + a * run.direction_world), yaw=yaw) for a in along])
    stamps = np.arange(len(poses)) * 100_000_000
    full = SensorSuite(layout.map, layout.seabed, cfg, np.random.default_rng(2))
    plan = full.schedule(stamps, poses)
    planner = SensorSuite(layout.map, layout.seabed, cfg, np.random.default_rng(2), meshes=False)
    assert planner.world.scene.empty
    assert [(t.stamp_ns, t.slot, t.index) for t in planner.schedule(stamps, poses)] == [
        (t.stamp_ns, t.slot, t.index) for t in plan
    ]
    planned = {(t.slot, t.index) for t in plan}
    assert {slot for slot, _ in planned} == {0, 1, 2}
    # Every due frame, planned or not: a frame left out renders nothing; the LiDAR (which
    # sees the wall wherever it is inside) renders every frame planned.
    check = SensorSuite(layout.map, layout.seabed, cfg, np.random.default_rng(2))
    for slot, (name, period_s) in enumerate((("stereo", 1.0), ("sonar", 0.2), ("lidar", 0.1))):
        rate = round(period_s / 0.1)
        for index, pose in enumerate(poses[::rate]):
            task = plan[0]._replace(
                stamp_ns=index * rate * 10**8, slot=slot, index=index, world_T_body=pose
            )
            rendered = check.frame(task).rendered
            if (slot, index) not in planned:
                assert not rendered, (name, index)
            elif name == "lidar":
                assert rendered, (name, index)


def test_the_camera_renders_only_where_it_sees_a_net_panel(layout):
    cfg = _config("camera")
    suite = SensorSuite(layout.map, layout.seabed, cfg, np.random.default_rng(1))
    camera = suite._slots[0].sensor
    panel = layout.map.planes[0]
    normal = np.asarray(panel.normal_world)
    # Facing the panel from 1 m and 6 m (beyond max_range_m), and turned away from it.
    base_T_camera = cfg.rig.base_T("camera")
    poses = []
    for distance, turn in ((1.0, 0.0), (6.0, 0.0), (1.0, np.pi)):
        centre = np.asarray(panel.center_world) - distance * normal
        yaw = np.arctan2(normal[1], normal[0]) + turn
        poses.append(_pose(*(centre - base_T_camera[:3, 3]), yaw=yaw))
    world_T_camera = np.stack(poses) @ base_T_camera
    seen = camera.sees_its_world(world_T_camera)
    assert seen.tolist() == [True, False, False]
    assert [camera.render(p, 0) is not None for p in world_T_camera] == seen.tolist()


def test_camera_twine_stands_out_against_the_daylit_seabed_behind_the_net(layout):
    """Looking down through the lower part of the panel, the seabed fills the background: the
    dark twine must stay visible against it (daylight lights the seabed, as seed 003's light
    background), and the seabed must fade towards the water colour with range."""
    cfg = _config("camera")
    suite = SensorSuite(layout.map, layout.seabed, cfg, np.random.default_rng(5))
    panel = layout.map.planes[0]
    centre = np.asarray(panel.center_world)
    bottom = centre[2] - panel.size_m[1] / 2
    pitch = np.radians(25.0)  # nose down: FLU pitch about +y
    tilt = np.array(
        [[np.cos(pitch), 0.0, np.sin(pitch)], [0.0, 1.0, 0.0], [-np.sin(pitch), 0.0, np.cos(pitch)]]
    )
    world_T_body = _pose(centre[0], centre[1] - 1.2, bottom + 1.5, np.pi / 2)
    world_T_body[:3, :3] = world_T_body[:3, :3] @ tilt
    messages = _by_topic(suite.render(world_T_body, 0))
    image = image_to_array(messages[cfg.mission.topics.camera_image]).astype(float)
    mask = image_to_array(messages["/sim/labels/camera"])
    lower = np.zeros(mask.shape, bool)
    lower[300:] = True  # below the horizon: the seabed behind the net
    luminance = image.mean(axis=2)
    twine = luminance[lower & (mask == LabelClass.NET)].mean()
    behind = luminance[lower & (mask == LabelClass.NONE)].mean()
    assert twine < behind - 12, (twine, behind)
