"""The ray-cast world of the simulated sensors: labels agree with the ground-truth geometry."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from frontends.observations import PointKind
from sim.layout import build_world as build_layout
from sim.sensors.labels import LabelClass
from sim.sensors.world import SEWER_PREFIX, build_world, unmeshed_world
from sim.sensors.world_net import panel_frame
from slam.config import InfraslamConfig

DOWN = np.array([0.0, 0.0, -1.0])


@pytest.fixture(scope="module")
def world():
    cfg = InfraslamConfig()
    layout = build_layout(cfg.sim.world, seed=3)
    sim_world = build_world(
        layout.map,
        layout.seabed,
        cfg.sim.world,
        cfg.sim.sensors.world,
        np.random.default_rng(3),
        threads=1,
    )
    return cfg, layout, sim_world


def _axis_distance(points: np.ndarray, p0: np.ndarray, p1: np.ndarray) -> np.ndarray:
    axis = (p1 - p0) / np.linalg.norm(p1 - p0)
    rel = points - p0
    return np.linalg.norm(rel - np.outer(rel @ axis, axis), axis=1)


def test_pipe_rays_hit_the_pipe_surface_at_its_radius(world):
    _, layout, sim_world = world
    rng = np.random.default_rng(0)
    for index, run in enumerate(layout.map.pipe_runs):
        if run.id.startswith("sewer"):
            continue
        # Rays down onto the run's middle half (the fittings cover its ends).
        s = rng.uniform(0.3, 0.7, 20)
        on_axis = run.p0_world + s[:, None] * (run.p1_world - run.p0_world)
        lateral = (
            rng.uniform(-0.3, 0.3, 20)[:, None]
            * run.diameter_m
            * np.cross(run.direction_world, DOWN)
        )
        hits = sim_world.scene.cast(on_axis + lateral + [0, 0, 2.0], np.tile(DOWN, (20, 1)))
        assert np.all(hits.label == LabelClass.PIPE), f"{run.id}: {hits.label}"
        assert np.all(hits.instance == index + 1)
        radius = _axis_distance(hits.points, run.p0_world, run.p1_world)
        # 24 facets: the flat facets lie up to 1 - cos(pi / 24) = 0.9 % inside the circle.
        np.testing.assert_allclose(radius, run.diameter_m / 2, rtol=0.01)


def test_point_landmarks_and_seabed_are_labelled_where_they_are(world):
    _, layout, sim_world = world
    for kind, label in (
        (PointKind.VALVE, LabelClass.VALVE),
        (PointKind.ELBOW, LabelClass.ELBOW),
        (PointKind.TEE, LabelClass.TEE),
    ):
        points = [(i, p) for i, p in enumerate(layout.map.points) if p.kind == kind]
        assert points
        for index, point in points:
            hits = sim_world.scene.cast(point.p_world + np.array([0, 0, 2.0]), DOWN[None])
            assert hits.label[0] == label and hits.instance[0] == index + 1, point.id
    # Away from every structure the first hit is the seabed, at the seabed height.
    xy = np.random.default_rng(1).uniform([-8, -8], [-3, -3], (200, 2))
    origins = np.column_stack([xy, np.full(len(xy), -15.0)])
    hits = sim_world.scene.cast(origins, np.tile(DOWN, (len(xy), 1)))
    seabed = hits.label == LabelClass.SEABED
    assert seabed.mean() > 0.9  # a few rays land on rocks
    height = layout.seabed.height(hits.points[seabed, 0], hits.points[seabed, 1])
    np.testing.assert_allclose(hits.points[seabed, 2], height, atol=0.005)
    rocks = hits.label == LabelClass.ROCK
    for point, instance in zip(hits.points[rocks], hits.instance[rocks], strict=True):
        rock = layout.seabed.rocks[instance - 1]
        assert np.linalg.norm(point - rock.center_world) < 1.3 * rock.radius_m


def test_net_has_twine_on_the_grid_and_open_holes(world):
    cfg, layout, sim_world = world
    panel = layout.map.planes[0]
    centre, u, v, n = panel_frame(panel)
    cell = cfg.sim.world.net.cell_size_m
    # A ray through the middle of a cell passes; a ray on a knot line hits twine.
    knot = centre + round(0.3 / cell) * cell * u  # a knot column near the centre
    start = knot + 0.5 * n
    through = sim_world.scene.cast(start + 0.5 * cell * u + 0.5 * cell * v, -n[None])
    assert through.label[0] != LabelClass.NET
    on_twine = sim_world.scene.cast(start + 0.5 * cell * v, -n[None])
    assert on_twine.label[0] == LabelClass.NET and on_twine.instance[0] == 1
    # Across a hole: no twine within half its radius (pieces are cut by their middle, so a
    # ragged end may reach in by half a cell).
    for point in layout.map.points_of(PointKind.HOLE):
        radius = point.attributes["diameter_m"] / 2
        offsets = np.random.default_rng(2).uniform(-0.5, 0.5, (50, 2)) * radius
        offsets = offsets[np.hypot(*offsets.T) < 0.5 * radius]
        origins = point.p_world + offsets[:, :1] * u + offsets[:, 1:] * v + 0.5 * n
        hits = sim_world.scene.cast(origins, np.tile(-n, (len(origins), 1)))
        assert not np.any(hits.label == LabelClass.NET), point.id


def test_sewer_interior_is_an_oval_tube_with_joints_and_defects(world):
    cfg, layout, sim_world = world
    index = next(i for i, r in enumerate(layout.map.pipe_runs) if r.id.startswith("sewer"))
    run = layout.map.pipe_runs[index]
    radius = run.diameter_m / 2
    along = np.random.default_rng(4).uniform(0.5, run.length_m - 0.5, 400)
    angle = np.random.default_rng(5).uniform(-np.pi, np.pi, 400)
    axis_points = run.p0_world + along[:, None] * run.direction_world
    directions = np.column_stack([np.zeros(400), np.cos(angle), np.sin(angle)])
    hits = sim_world.scene.cast(axis_points, directions)
    assert np.all(hits.hit)
    wall = hits.label == LabelClass.SEWER_WALL
    assert wall.mean() > 0.9 and np.all(hits.instance[wall] == index + 1)
    ovality = cfg.sim.world.sewer.ovality
    expected = radius * (1 + ovality / 2 * np.cos(2 * angle[wall]))
    error = np.abs(hits.t[wall] / expected - 1.0)
    # Facets sit within 0.1 % of the oval; the triangles bordering a joint or a defect take
    # the wall label but share a displaced vertex.
    assert np.quantile(error, 0.95) < 0.002 and error.max() < 0.08
    # Each joint ring is labelled with its joint landmark.
    joints = [
        (i, p)
        for i, p in enumerate(layout.map.points)
        if p.kind == PointKind.DEFECT and p.attributes["defect_type"] == "joint"
    ]
    assert joints
    for joint_index, joint in joints:
        ring = sim_world.scene.cast(
            np.tile(joint.p_world, (8, 1)),
            np.column_stack([np.zeros(8), np.cos(angle[:8]), np.sin(angle[:8])]),
        )
        assert np.all(ring.label == LabelClass.SEWER_JOINT) and np.all(
            ring.instance == joint_index + 1
        )
        assert np.all(ring.t > radius * (1 - ovality))
    # Wall defects: a ray from the axis towards the defect point hits the defect.
    for defect_index, defect in enumerate(layout.map.points):
        if defect.kind != PointKind.DEFECT or defect.attributes["defect_type"] == "joint":
            continue
        s = (defect.p_world - run.p0_world) @ run.direction_world
        origin = run.p0_world + s * run.direction_world
        hit = sim_world.scene.cast(origin, (defect.p_world - origin)[None] / radius)
        assert hit.label[0] == LabelClass.DEFECT and hit.instance[0] == defect_index + 1, defect.id


def test_inside_sewer_tells_each_bore_apart_from_the_water_around_it():
    layout = build_layout(InfraslamConfig().sim.world, seed=3)
    sewer = next(r for r in layout.map.pipe_runs if r.id.startswith(SEWER_PREFIX))
    shift = np.array([0.0, 5.0, 0.0])  # a second, parallel sewer run beside the first
    second = dataclasses.replace(
        sewer, id=f"{sewer.id}-b", p0_world=sewer.p0_world + shift, p1_world=sewer.p1_world + shift
    )
    gt_map = dataclasses.replace(layout.map, pipe_runs=[*layout.map.pipe_runs, second])
    world = unmeshed_world(gt_map)
    assert len(world.sewer_runs) == 2
    middle = (sewer.p0_world + sewer.p1_world) / 2
    radius = sewer.diameter_m / 2
    side = np.cross(sewer.direction_world, [0.0, 0.0, 1.0])
    side /= np.linalg.norm(side)
    points = np.array(
        [
            middle,  # on the first axis
            middle + shift,  # on the second
            middle + 0.9 * radius * side,  # inside, near the wall
            middle + 1.1 * radius * side,  # just outside the wall
            middle + shift / 2,  # between the two runs
            sewer.p0_world - 0.1 * sewer.direction_world,  # beyond the mouth
        ]
    )
    assert world.inside_sewer(points).tolist() == [True, True, True, False, False, False]
    assert world.inside_sewer(middle).tolist() == [True]
    assert not unmeshed_world(dataclasses.replace(gt_map, pipe_runs=[])).inside_sewer(points).any()


def test_misses_are_unlabelled_and_hits_face_the_sensor_in_one_batch(world):
    _, layout, sim_world = world
    run = layout.map.pipe_runs[0]
    above = (run.p0_world + run.p1_world) / 2 + [0.0, 0.0, 2.0]
    directions = np.array([DOWN, -DOWN, DOWN, -DOWN])  # hits and misses interleaved
    hits = sim_world.scene.cast(above, directions)
    assert hits.hit.tolist() == [True, False, True, False]
    assert hits.label.tolist() == [LabelClass.PIPE, LabelClass.NONE] * 2
    assert hits.instance[1] == hits.instance[3] == 0 and hits.instance[0] > 0
    assert np.isinf(hits.t[1::2]).all()
    assert np.isnan(hits.points[1::2]).all() and np.isnan(hits.normals[1::2]).all()
    np.testing.assert_allclose(hits.points[0::2], above + np.outer(hits.t[0::2], DOWN))
    assert np.all(hits.normals[0::2] @ DOWN < 0.0)  # towards the sensor above
