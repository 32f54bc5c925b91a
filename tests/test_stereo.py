"""Stereo / point-cloud frontend: cloud I/O, noise model, geometric segmentation and the IEA on
synthetic scenes seen by a downward camera (seeded), and the ``detect stereo`` command."""

from __future__ import annotations

import json

import numpy as np
import open3d as o3d
import pytest
from typer.testing import CliRunner

from frontends.config import StereoConfig
from frontends.iea import extract, region_grow, register_valve
from frontends.observations import PipeObservation, PointKind, PointObservation
from frontends.pointcloud_io import cloud_from_pointcloud2, make_cloud, read_cloud
from frontends.segmentation import (
    PIPE,
    VALVE,
    Cylinder,
    range_sigma,
    ray_noise,
    segment_geometric,
    shell_halfwidth,
    shell_tolerance,
)
from frontends.skeleton import bends, skeleton_chains, thin
from frontends.stereo import StereoFrontend, stereo_covariance
from frontends.valve_models import load_valve_model
from slam.mission import array_to_pointcloud2

CFG = StereoConfig(segmentation="geometric")  # the no-training frontend these tests are about


def _downward_scene(rng, pipe=True, valve: str | None = None, rocks: int = 12, radius=0.06):
    """A depth map seen from 1.5 m: a rough seabed with half-buried rock domes and, optionally,
    a pipe lying on it along a diagonal (and a valve model on the pipe). Returns the cloud
    (optical frame, range noise of the rig) and the true pipe axis (point, direction)."""
    f = CFG.focal_px
    u, v = np.meshgrid(np.arange(0, 960, 4), np.arange(0, 720, 4))
    rays = np.stack([(u.ravel() - 480) / f, (v.ravel() - 360) / f, np.ones(u.size)], 1)
    depth = 1.6 + 0.02 * np.sin(rays[:, 0] * 9.0)
    xy_ground = rays[:, :2] * depth[:, None]
    for _ in range(rocks):
        centre = rng.uniform([-0.9, -0.7], [0.9, 0.7])
        r = rng.uniform(0.08, 0.2)
        d2 = ((xy_ground - centre) ** 2).sum(1)
        dome = np.sqrt(np.clip(r**2 - d2, 0.0, None))
        depth = np.minimum(depth, np.where(d2 < r**2, 1.6 + 0.3 * r - dome, np.inf))
    axis_point = np.array([0.0, 0.0, 1.6 - radius])
    direction = np.array([0.8, 0.6, 0.0])
    if pipe:
        # Ray-cylinder intersection (nearest hit) for every ray.
        o, d, a = np.zeros(3), rays, direction
        d_perp = d - np.outer(d @ a, a)
        o_perp = (o - axis_point) - ((o - axis_point) @ a) * a
        qa = (d_perp**2).sum(1)
        qb = 2.0 * d_perp @ o_perp
        qc = o_perp @ o_perp - radius**2
        disc = qb**2 - 4 * qa * qc
        t = np.where(disc > 0, (-qb - np.sqrt(np.maximum(disc, 0))) / (2 * qa), np.inf)
        depth = np.minimum(depth, t)  # t along rays with unit z is the depth
    xyz = rays * depth[:, None]
    if valve is not None:
        up = np.array([0.0, 0.0, -1.0])
        side = np.cross(up, direction)
        rotation = np.column_stack([direction, side, up])
        model = load_valve_model(valve) * 2 * radius
        xyz = np.concatenate([xyz, model @ rotation.T + axis_point])
    xyz[:, 2] += rng.normal(size=len(xyz)) * range_sigma(xyz[:, 2], CFG)
    return make_cloud(xyz, None), (axis_point, direction)


def test_pcd_colours_roundtrip(tmp_path):
    xyz = np.random.default_rng(0).uniform(-1, 1, (50, 3))
    rgb = np.random.default_rng(1).integers(0, 256, (50, 3)) / 255.0
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(xyz))
    cloud.colors = o3d.utility.Vector3dVector(rgb)
    for suffix in (".pcd", ".ply"):
        path = tmp_path / f"c{suffix}"
        o3d.io.write_point_cloud(str(path), cloud)
        read = read_cloud(path)
        assert np.allclose(read.xyz, xyz, atol=1e-5)
        assert np.allclose(read.rgb, rgb, atol=1.0 / 255.0)


def test_npy_and_pointcloud2_inputs(tmp_path):
    rng = np.random.default_rng(2)
    xyz = rng.uniform(-1, 1, (40, 3)).astype(np.float32)
    rgb8 = rng.integers(0, 256, (40, 3))
    np.save(tmp_path / "a.npy", np.c_[xyz, rgb8])
    cloud = read_cloud(tmp_path / "a.npy")
    assert np.allclose(cloud.rgb, rgb8 / 255.0)
    # PointCloud2 with PCL's packed float32 rgb, as the simulator and the real rig publish.
    packed = (rgb8[:, 0] << 16 | rgb8[:, 1] << 8 | rgb8[:, 2]).astype(np.uint32).view(np.float32)
    array = np.zeros(40, dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("rgb", "<f4")])
    array["x"], array["y"], array["z"], array["rgb"] = *xyz.T, packed
    msg = array_to_pointcloud2(array, 123, "stereo")
    cloud = cloud_from_pointcloud2(msg)
    assert cloud.stamp_ns == 123 and cloud.frame_id == "stereo"
    assert np.allclose(cloud.xyz, xyz) and np.allclose(cloud.rgb, rgb8 / 255.0)
    with pytest.raises(ValueError, match="unknown point cloud format"):
        read_cloud(_touch(tmp_path / "b.xyz"))
    with pytest.raises(FileNotFoundError):
        read_cloud(tmp_path / "missing.pcd")


def _touch(path):
    path.write_text("1 2 3\n")
    return path


def test_stereo_covariance_follows_the_rig():
    z = 1.5
    cov = stereo_covariance(np.array([0.0, 0.0, z]), CFG)
    assert np.sqrt(cov[2, 2]) == pytest.approx(z**2 * CFG.disparity_noise_px
                                               / (CFG.focal_px * CFG.baseline_m))
    assert np.sqrt(cov[0, 0]) == pytest.approx(z * CFG.pixel_noise_px / CFG.focal_px)
    # Off-axis the range error runs along the viewing ray.
    p = np.array([0.6, 0.0, z])
    _, v = np.linalg.eigh(stereo_covariance(p, CFG))
    assert abs(v[:, -1] @ p / np.linalg.norm(p)) > 0.99


def test_pipe_found_without_colour_and_rocks_rejected():
    rng = np.random.default_rng(3)
    cloud, (_, direction) = _downward_scene(rng)
    seg = segment_geometric(cloud, CFG)
    assert len(seg.cylinders) == 1
    cyl = seg.cylinders[0]
    assert np.degrees(np.arccos(abs(cyl.direction @ direction))) < 3.0
    assert cyl.radius == pytest.approx(0.06, rel=0.2)
    rocks_only, _ = _downward_scene(np.random.default_rng(4), pipe=False, rocks=25)
    assert segment_geometric(rocks_only, CFG).cylinders == []
    assert StereoFrontend(CFG).process(rocks_only) == []


def test_frontend_pipe_observation():
    cloud, (axis_point, direction) = _downward_scene(np.random.default_rng(5))
    observations = StereoFrontend(CFG).process(cloud)
    pipes = [o for o in observations if isinstance(o, PipeObservation)]
    assert len(pipes) == 1
    axis = pipes[0].axis_sensor
    run_dir = (axis[-1] - axis[0]) / np.linalg.norm(axis[-1] - axis[0])
    assert np.degrees(np.arccos(abs(run_dir @ direction))) < 4.0
    # Axis samples lie on the true axis (within a couple of centimetres).
    rel = axis - axis_point
    off_axis = np.linalg.norm(rel - np.outer(rel @ direction, direction), axis=1)
    assert np.median(off_axis) < 0.02
    assert pipes[0].diameter_m == pytest.approx(0.12, rel=0.25)
    assert pipes[0].length_m > 1.2  # the diagonal across the view


@pytest.mark.parametrize("valve_type", ["2way", "3way"])
def test_valve_registration_recovers_type_and_axis(valve_type):
    rng = np.random.default_rng(6)
    axis = np.array([np.cos(0.7), np.sin(0.7), 0.0])
    up = np.array([0.0, 0.0, -1.0])
    rotation = np.column_stack([axis, np.cross(up, axis), up])
    points = load_valve_model(valve_type)[::2] * 0.1 @ rotation.T + [0.1, 0.2, 1.4]
    points += rng.normal(scale=0.002, size=points.shape)
    found, transform, fitness, _ = register_valve(points, up, 0.1, CFG)
    assert found == valve_type
    assert fitness >= CFG.valve_min_fitness
    assert abs(transform[:3, 0] @ axis) > np.cos(np.radians(10))


def test_valve_registration_is_reproducible():
    """open3d's threaded ICP sums in a varying order: the same valve must register to the
    same bits every time (a valve near a threshold otherwise flips from run to run)."""
    rng = np.random.default_rng(6)
    axis = np.array([np.cos(0.7), np.sin(0.7), 0.0])
    up = np.array([0.0, 0.0, -1.0])
    rotation = np.column_stack([axis, np.cross(up, axis), up])
    points = load_valve_model("2way") * 0.1 @ rotation.T + [0.1, 0.2, 1.4]
    points += rng.normal(scale=0.004, size=points.shape)
    results = set()
    for _ in range(40):
        _, transform, _, rmse = register_valve(points, up, 0.1, CFG)
        results.add(transform.tobytes() + np.float64(rmse).tobytes())
    assert len(results) == 1


def test_valve_on_pipe_segmented_and_extracted():
    cloud, (axis_point, direction) = _downward_scene(np.random.default_rng(7), valve="2way",
                                                     rocks=6)
    seg = segment_geometric(cloud, CFG)
    assert (seg.labels == VALVE).sum() > CFG.min_valve_points
    valves = [o for o in StereoFrontend(CFG).process(cloud)
              if isinstance(o, PointObservation) and o.kind == PointKind.VALVE]
    assert len(valves) == 1
    # On the pipe axis across, and within one pipe diameter along it: ICP slides the valve
    # body along the pipe it sits on (the simulator benchmark measures the same error).
    offset = valves[0].p_sensor - axis_point
    along = offset @ direction
    assert np.linalg.norm(offset - along * direction) < 0.03
    assert abs(along) < 0.12
    assert abs(np.asarray(valves[0].attributes["axis"]) @ direction) > np.cos(np.radians(15))


def test_shell_is_thin_across_the_viewing_ray():
    """The shell half-width follows the stereo noise: range noise along the viewing ray, the
    image plane's across it, so at 2 m a pipe's silhouette has a shell under half as wide as
    its top (where the range noise lies across the shell)."""
    xyz = np.array([[0.0, 0.0, 2.0]])
    noise2 = ray_noise(xyz, CFG)
    top = shell_halfwidth(np.array([1.0]), noise2, CFG)
    assert top == pytest.approx(shell_tolerance(xyz, CFG))
    flank = shell_halfwidth(np.array([0.0]), noise2, CFG)
    assert flank == pytest.approx(CFG.shell_tolerance_m + 4.0 * CFG.pixel_noise_px / CFG.focal_px)
    assert flank < 0.5 * top


def test_pipe_labels_keep_off_the_seabed_beside_it():
    """The pipe labels stay on the pipe: the seabed beside its silhouette is not pipe."""
    cloud, (axis_point, direction) = _downward_scene(np.random.default_rng(5))
    labels = segment_geometric(cloud, CFG).labels
    rel = cloud.xyz - axis_point
    off_axis = np.linalg.norm(rel - np.outer(rel @ direction, direction), axis=1)
    on_pipe = off_axis < 0.06 + 0.004
    assert np.mean(labels[on_pipe] == PIPE) > 0.95
    assert np.mean(off_axis[labels == PIPE] < 0.06 + 0.006) > 0.75


def test_skeleton_elbow_and_junction():
    image = np.zeros((60, 60), bool)
    image[5:45, 10:16] = True  # a vertical bar ...
    image[39:45, 10:55] = True  # ... turning right: an L
    chains, junctions = skeleton_chains(thin(image), 8)
    assert len(chains) == 1 and len(junctions) == 0
    chain3d = np.c_[chains[0].astype(float), np.zeros(len(chains[0]))]
    found = bends(chain3d, 10, 60.0)
    assert len(found) == 1
    assert np.abs(chains[0][found[0]] - [42, 13]).max() <= 4
    image[20:26, 16:50] = True  # a branch: a T junction on the bar
    _, junctions = skeleton_chains(thin(image), 8)
    assert len(junctions) >= 1
    assert np.abs(junctions.mean(0) - [23, 13]).max() <= 4


def test_iea_on_labels_counts_instances():
    rng = np.random.default_rng(8)
    t = rng.uniform(0, 1, 3000)
    angle = rng.uniform(-1.2, 1.2, 3000)
    pipe_a = np.c_[t, 0.03 * np.sin(angle), 1.5 - 0.03 * np.cos(angle)]
    pipe_b = pipe_a + np.array([0.0, 0.5, 0.0])  # a second, separate pipe
    xyz = np.concatenate([pipe_a, pipe_b])
    labels = np.full(len(xyz), PIPE, np.uint8)
    extraction = extract(xyz, labels, CFG)
    assert len(extraction.runs) == 2
    assert sorted(round(r.length_m, 1) for r in extraction.runs) == [1.0, 1.0]
    assert len(np.unique(extraction.instances)) == 2


def test_detect_stereo_cli(tmp_path):
    from slam.cli import app

    cloud, _ = _downward_scene(np.random.default_rng(9))
    path = tmp_path / "frame.npy"
    np.save(path, cloud.xyz)
    result = CliRunner().invoke(app, ["detect", "stereo", str(path), "--json",
                                      "--plot", str(tmp_path / "frame.png")])
    assert result.exit_code == 0, result.output
    summary = json.loads(result.output)
    kinds = [o["kind"] for o in summary["observations"]]
    assert kinds.count("pipe") == 1
    assert (tmp_path / "frame.png").stat().st_size > 1000


def _pipe_surface(rng, start, direction, length, radius=0.03, n=3000, depth=1.5):
    """Points on the sensor-facing half of a pipe lying at ``depth`` along ``direction`` (xy)."""
    direction = np.r_[direction, 0.0] / np.linalg.norm(direction)
    side = np.array([-direction[1], direction[0], 0.0])
    t, angle = rng.uniform(0, length, n), rng.uniform(-1.2, 1.2, n)
    axis = np.r_[start, depth] + np.outer(t, direction)
    return axis + radius * (np.outer(np.sin(angle), side) - np.outer(np.cos(angle), [0, 0, 1]))


def test_iea_cuts_a_gentle_bend_into_two_runs():
    """A 45-degree elbow bends less than the elbow angle over the look-ahead, yet ends two
    straight runs: the chain is cut where it strays from its chord."""
    rng = np.random.default_rng(10)
    corner = np.array([0.6, 0.0])
    second = np.array([np.cos(np.pi / 4), np.sin(np.pi / 4)])
    xyz = np.concatenate([_pipe_surface(rng, [0.0, 0.0], [1.0, 0.0], 0.6),
                          _pipe_surface(rng, corner, second, 0.6)])
    extraction = extract(xyz, np.full(len(xyz), PIPE, np.uint8), CFG)
    assert len(extraction.runs) == 2
    angles = sorted(np.degrees(np.arctan2(abs(r.direction[1]), abs(r.direction[0])))
                    for r in extraction.runs)
    assert angles[0] < 4.0 and abs(angles[1] - 45.0) < 4.0
    # The elbow where the two runs' axes meet (on the axis, not the visible top surface).
    assert len(extraction.elbows) == 1
    assert np.linalg.norm(extraction.elbows[0] - [*corner, 1.5]) < 0.02
    assert all(abs(r.length_m - 0.6) < 0.03 for r in extraction.runs)


def test_iea_unites_pieces_split_by_a_gap():
    """A pipe broken by a matching gap is two instances, the short one too short for a skeleton
    chain: one run over both, along the pipe."""
    rng = np.random.default_rng(11)
    direction = np.array([0.0, 1.0])
    xyz = np.concatenate([_pipe_surface(rng, [0.0, 0.0], direction, 0.8, n=3000),
                          _pipe_surface(rng, [0.0, 0.9], direction, 0.15, n=500)])
    extraction = extract(xyz, np.full(len(xyz), PIPE, np.uint8), CFG)
    assert len(np.unique(extraction.instances[extraction.instances >= 0])) == 2
    assert len(extraction.runs) == 1
    run = extraction.runs[0]
    assert run.length_m == pytest.approx(1.05, abs=0.05)
    assert abs(run.direction[1]) > np.cos(np.radians(2.0))


def test_iea_lengthens_a_run_over_crumbs_in_line():
    """Far along a sparse pipe, matching gaps leave clusters too small for an instance: they
    still lengthen the run they lie in line with; one off its axis does not."""
    rng = np.random.default_rng(12)
    direction = np.array([1.0, 0.0])
    crumbs = [_pipe_surface(rng, [0.8 + 0.08 * k, 0.0], direction, 0.03, n=30) for k in range(4)]
    aside = _pipe_surface(rng, [0.85, 0.3], direction, 0.03, n=30)
    xyz = np.concatenate([_pipe_surface(rng, [0.0, 0.0], direction, 0.75), *crumbs, aside])
    extraction = extract(xyz, np.full(len(xyz), PIPE, np.uint8), CFG)
    assert len(extraction.runs) == 1
    assert extraction.runs[0].length_m == pytest.approx(1.07, abs=0.03)
    assert len(np.unique(extraction.instances[extraction.instances >= 0])) == 1


@pytest.mark.parametrize("valve", ["2way", None])
def test_iea_finds_a_valve_the_labels_missed(valve):
    """A valve labelled as pipe and background (its body's flanks): the run through it bulges
    to the body's width there, so the IEA registers a valve on it and cuts the run; a plain
    pipe labelled the same way stays one run with no valve."""
    radius = 0.06
    cloud, labels, axis_point = _valve_labelled_pipe(valve, radius=radius)
    extraction = extract(cloud.xyz, labels, CFG)
    if valve is None:
        assert not extraction.valves
        assert len(extraction.runs) == 1
        return
    assert len(extraction.valves) == 1
    assert extraction.valves[0].valve_type == "2way"
    assert np.linalg.norm(extraction.valves[0].centre - axis_point) < radius
    assert sorted(r.ends.count("valve") for r in extraction.runs) == [1, 1]


def _valve_labelled_pipe(valve: str | None, radius: float = 0.06, seed: int = 3,
                         valve_label_at: float | None = None):
    """(cloud, labels, axis point) of a downward scene of one pipe (with a ``valve`` on it, if
    any) whose points within 1.2 radii of the axis are labelled pipe, and those within a
    radius along it of ``valve_label_at`` (m along the axis from the axis point, if given)
    valve."""
    cloud, (axis_point, direction) = _downward_scene(np.random.default_rng(seed), valve=valve,
                                                     rocks=0, radius=radius)
    rel = cloud.xyz - axis_point
    along = rel @ direction
    off_axis = np.linalg.norm(rel - np.outer(along, direction), axis=1)
    labels = np.where(off_axis < 1.2 * radius, PIPE, 0).astype(np.uint8)
    if valve_label_at is not None:
        labels[(labels == PIPE) & (np.abs(along - valve_label_at) < radius)] = VALVE
    return cloud, labels, axis_point


def test_iea_drops_a_valve_label_on_a_plain_pipe():
    """A stretch of a pipe's top labelled valve registers as one (the models' body top is a
    pipe's) but the cloud shows no body beside it: no valve, one run through."""
    cloud, labels, _ = _valve_labelled_pipe(None, radius=0.03, seed=5, valve_label_at=0.2)
    extraction = extract(cloud.xyz, labels, CFG)
    assert not extraction.valves
    assert len(extraction.runs) == 1
    assert not (extraction.point_labels() == VALVE).any()


def test_iea_valve_body_thresholds_are_the_configs():
    """The body checks read their thresholds from the config: a flank ratio no stretch
    reaches finds no missed valve; a plain-pipe test asking for more top points than the
    cloud holds keeps the valve label on a plain pipe."""
    cloud, labels, _ = _valve_labelled_pipe("2way")
    strict = CFG.model_copy(update={"bulge_min_flank_ratio": 100.0})
    assert not extract(cloud.xyz, labels, strict).valves
    cloud, labels, _ = _valve_labelled_pipe(None, radius=0.03, seed=5, valve_label_at=0.2)
    lenient = CFG.model_copy(update={"plain_pipe_min_top_points": 10**6})
    assert len(extract(cloud.xyz, labels, lenient).valves) == 1


def test_iea_elbow_between_two_instances():
    """Two legs of a 45-degree elbow that the labels leave apart (two instances, no skeleton
    bend): one elbow where their axes meet, each run ending there."""
    rng = np.random.default_rng(2)
    leg = np.array([np.cos(np.radians(45.0)), np.sin(np.radians(45.0))])
    xyz = np.concatenate([_pipe_surface(rng, [0.0, 0.0], np.array([1.0, 0.0]), 0.6),
                          _pipe_surface(rng, [0.66, 0.0], leg, 0.6)])
    extraction = extract(xyz, np.full(len(xyz), PIPE, np.uint8), CFG)
    assert len(extraction.elbows) == 1
    assert np.linalg.norm(extraction.elbows[0] - [0.66, 0.0, 1.5]) < 0.02
    assert sorted(r.ends.count("elbow") for r in extraction.runs) == [1, 1]
    assert not extraction.pipe_ends
    for run in extraction.runs:
        assert min(np.linalg.norm(end - extraction.elbows[0]) for end in (run.p0, run.p1)) < 0.02


def _valve_on_a_tee(seed: int, diameter: float = 0.1):
    """(cloud, labels, cylinders, valve centre) of a 3-way valve joining a trunk (along x, cut
    at the body's faces) and a branch (along -y, from the port's end) on a flat seabed, seen
    from above: the labels call the valve's stem and lever valve and its body and port pipe
    (as the geometric segmentation does), and the pipes' cylinders are a fifth too narrow
    (fitted to the narrow arc of their tops)."""
    rng = np.random.default_rng(seed)
    radius = diameter / 2
    x, y = np.array([1.0, 0.0]), np.array([0.0, -1.0])
    pipes = np.concatenate([_pipe_surface(rng, -0.7 * x, x, 0.7 - diameter, radius),
                            _pipe_surface(rng, diameter * x, x, 0.7 - diameter, radius),
                            _pipe_surface(rng, diameter * y, y, 0.6 - diameter, radius)])
    centre = np.array([0.0, 0.0, 1.5])
    up = np.array([0.0, 0.0, -1.0])
    model = load_valve_model("3way") * diameter  # its port on the model's +y: world -y
    valve = model @ np.column_stack([[1.0, 0.0, 0.0], np.cross(up, [1.0, 0.0, 0.0]), up]).T \
        + centre
    gx, gy = np.meshgrid(np.arange(-0.8, 0.8, 0.012), np.arange(-0.7, 0.5, 0.012))
    seabed = np.c_[gx.ravel(), gy.ravel(), np.full(gx.size, 1.5 + radius)]
    hidden = (np.abs(seabed[:, 1]) < 0.8 * diameter) | (
        (np.abs(seabed[:, 0]) < 0.8 * diameter) & (seabed[:, 1] < 0.0))
    xyz = np.concatenate([pipes, valve, seabed[~hidden]])
    xyz += rng.normal(scale=0.002, size=xyz.shape)
    labels = np.zeros(len(xyz), np.uint8)
    labels[:len(pipes) + len(valve)] = PIPE
    labels[len(pipes):len(pipes) + len(valve)][model[:, 2] > 0.8 * diameter] = VALVE
    cylinders = [Cylinder(centre, np.r_[axis, 0.0], 0.4 * diameter, (-0.7, 0.7), 0.001)
                 for axis in (x, y)]
    return xyz, labels, cylinders, centre


@pytest.mark.parametrize("seed", [0, 2])
def test_iea_valve_on_a_tee_parts_the_three_pipes(seed):
    """A valve found at a tee takes its whole body, though the labels call it pipe and the
    pipes' cylinders read narrow: its diameter is the pipes' as their silhouettes show them,
    and it is registered to the cloud around it whatever the labels. Its body then parts the
    trunk's two halves and the branch (three pipe instances, each run ending at the valve's
    body: the branch 0.5 m long, the trunk's halves 0.6 m)."""
    xyz, labels, cylinders, centre = _valve_on_a_tee(seed)
    extraction = extract(xyz, labels, CFG, cylinders)
    assert len(extraction.valves) == 1
    valve = extraction.valves[0]
    assert valve.valve_type == "3way"
    assert abs(valve.diameter_m - 0.1) < 0.01
    assert np.linalg.norm(valve.centre - centre) < 0.03
    pipes = region_grow(xyz, np.flatnonzero(extraction.point_labels() == PIPE), CFG,
                        CFG.min_pipe_points)
    assert len(pipes) == 3
    assert sorted(r.ends.count("valve") for r in extraction.runs) == [1, 1, 1]
    assert np.allclose(sorted(r.length_m for r in extraction.runs), [0.5, 0.6, 0.6], atol=0.04)


def valve_scene_frame(seed: int, radius: float):
    """A downward scene of a 2-way valve on a pipe (no rocks): the cloud, the valve's axis
    point and every point's (along the pipe, beside it, up towards the rig, off its axis), m."""
    cloud, (axis_point, direction) = _downward_scene(np.random.default_rng(seed), valve="2way",
                                                     rocks=0, radius=radius)
    rel = cloud.xyz - axis_point
    along = rel @ direction
    off_axis = np.linalg.norm(rel - np.outer(along, direction), axis=1)
    return cloud, axis_point, (along, rel @ np.cross([0.0, 0.0, -1.0], direction), -rel[:, 2],
                               off_axis)


@pytest.mark.parametrize("seed", range(4))
def test_iea_keeps_a_valve_whose_body_flank_is_a_hole(seed):
    """Stereo leaves holes on a textureless valve body. Labels as the segmentation gives them
    when a body is wider than its pipe's shell: the body pipe, the stem and handle valve. With
    one flank of the body gone from the cloud, the stem and handle standing over the pipe
    still make it a valve (a stretch of plain pipe top has nothing above it)."""
    radius = 0.06
    cloud, axis_point, (along, side, up, off_axis) = valve_scene_frame(seed, radius)
    labels = np.where(off_axis < 1.6 * radius, PIPE, 0).astype(np.uint8)
    at_valve = np.abs(along) < 2 * radius
    labels[at_valve & (up > 1.6 * radius) & (np.abs(side) < 2 * radius)] = VALVE
    kept = ~(at_valve & (side > 1.1 * radius) & (up > 0.3 * radius))
    extraction = extract(cloud.xyz[kept], labels[kept], CFG)
    assert len(extraction.valves) == 1
    assert np.linalg.norm(extraction.valves[0].centre - axis_point) < radius
    assert sorted(r.ends.count("valve") for r in extraction.runs) == [1, 1]


def test_iea_skips_a_ring_of_valve_labels():
    """A ring of points labelled valve (0.2 m across) has none near its centroid to register
    a valve model on: no valve, and no error."""
    angle = np.linspace(0.0, 2.0 * np.pi, 400, endpoint=False)
    ring = np.column_stack((0.2 * np.cos(angle), 0.2 * np.sin(angle), np.full(400, 1.5)))
    extraction = extract(ring, np.full(len(ring), VALVE, np.uint8), CFG)
    assert not extraction.valves
