"""The simulator's ground-truth world (sim/layout.py) and trajectory (sim/vehicle.py)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from frontends.observations import PipeEnd, PointKind
from landmarks.types import LandmarkMap
from sim.config import SimConfig
from sim.layout import build_world, inside_pipe
from sim.vehicle import fly

END_OF_KIND = {
    "valve": PipeEnd.VALVE,
    "elbow": PipeEnd.ELBOW,
    "tee": PipeEnd.TEE,
    "pipe_end": PipeEnd.END,
}


@pytest.fixture(scope="module")
def world():
    return build_world(SimConfig().world, seed=3)


def test_same_seed_same_world_other_seed_other_world():
    cfg = SimConfig().world
    first = json.dumps(build_world(cfg, 5).map.to_json())
    assert first == json.dumps(build_world(cfg, 5).map.to_json())
    assert first != json.dumps(build_world(cfg, 6).map.to_json())


def test_map_validates_and_has_every_class(world):
    document = world.map.to_json()
    parsed = LandmarkMap.from_json(json.loads(json.dumps(document)))
    assert parsed.to_json() == document
    for kind in PointKind:
        assert world.map.points_of(kind), f"no {kind} in the ground truth"
    assert {p.attributes["valve_type"] for p in world.map.points_of("valve")} == {"2way", "3way"}
    diameters = {round(r.diameter_m, 4) for r in world.map.pipe_runs}
    assert {0.1143, 0.219, 0.457} <= diameters
    assert all(0.1 <= d <= 0.3 for d in diameters - {0.457})
    assert len(world.map.planes) == 1


def test_runs_form_a_network_graph(world):
    points = {p.id: p for p in world.map.points}
    degree: dict[str, int] = {}
    for run in world.map.pipe_runs:
        for node, end, position in (
            (run.node0, run.end0, run.p0_world),
            (run.node1, run.end1, run.p1_world),
        ):
            assert node in points
            assert END_OF_KIND[str(points[node].kind)] == end
            np.testing.assert_allclose(points[node].p_world, position)
            degree[node] = degree.get(node, 0) + 1
    for node, count in degree.items():
        kind = points[node].kind
        expected = {PointKind.PIPE_END: 1, PointKind.ELBOW: 2, PointKind.TEE: 3}.get(kind)
        if kind == PointKind.VALVE:
            expected = 3 if points[node].attributes["valve_type"] == "3way" else 2
        assert count == expected, f"{node} joins {count} runs"


def test_elbow_angles_are_the_deflection_between_runs(world):
    angles = set()
    for elbow in world.map.points_of("elbow"):
        runs = [r for r in world.map.pipe_runs if elbow.id in (r.node0, r.node1)]
        directions = [
            r.direction_world if r.node0 == elbow.id else -r.direction_world for r in runs
        ]
        # The deflection is pi minus the angle between the two outgoing directions (in plan view).
        outgoing = [d[:2] / np.linalg.norm(d[:2]) for d in directions]
        deflection = math.pi - math.acos(float(np.clip(outgoing[0] @ outgoing[1], -1, 1)))
        assert deflection == pytest.approx(elbow.attributes["angle_rad"], abs=1e-6)
        angles.add(round(math.degrees(deflection)))
    assert angles == {45, 90}


def test_valves_holes_and_defects_carry_their_attributes(world):
    for valve in world.map.points_of("valve"):
        for key in ("axis_world", "handle_world"):
            assert np.linalg.norm(valve.attributes[key]) == pytest.approx(1.0)
    panel = world.map.planes[0]
    u, v = panel.axes_world()
    assert abs(u @ panel.normal_world) < 1e-12 and v[2] == pytest.approx(1.0)
    for hole in world.map.points_of("hole"):
        assert panel.normal_world @ hole.p_world == pytest.approx(panel.distance_m)
        offset = hole.p_world - panel.center_world
        assert abs(offset @ u) < panel.size_m[0] / 2 and abs(offset @ v) < panel.size_m[1] / 2
        assert hole.attributes["panel"] == panel.id and 0.0 < hole.attributes["diameter_m"] < 0.3
    sewer = world.run("sewer-0")
    types = set()
    for defect in world.map.points_of("defect"):
        types.add(defect.attributes["defect_type"])
        radial = np.linalg.norm(np.cross(defect.p_world - sewer.p0_world, sewer.direction_world))
        expected = 0.0 if defect.attributes["defect_type"] == "joint" else sewer.diameter_m / 2
        assert radial == pytest.approx(expected, abs=1e-9)
    assert "joint" in types and len(types) > 1


def test_pipes_rest_on_the_seabed_and_rocks_keep_clear(world):
    field_nodes = {
        n for r in world.map.pipe_runs if r.id.startswith("run") for n in (r.node0, r.node1)
    }
    for node in field_nodes:
        point = world.point(node)
        ground = float(world.seabed.height(*point.p_world[:2]))
        assert point.p_world[2] - ground == pytest.approx(
            point.attributes["diameter_m"] / 2, abs=1e-9
        )
    assert len(world.seabed.rocks) == SimConfig().world.seabed.rock_count
    for rock in world.seabed.rocks:
        for run in world.map.pipe_runs:
            t = np.clip(
                (rock.center_world - run.p0_world)[:2] @ run.direction_world[:2] / run.length_m,
                0,
                1,
            )
            closest = run.p0_world + t * (run.p1_world - run.p0_world)
            assert (
                np.linalg.norm((rock.center_world - closest)[:2])
                > rock.radius_m + run.diameter_m / 2
            )


def test_trajectory_is_smooth_and_covers_every_leg(world):
    cfg = SimConfig()
    truth = fly(cfg, world)
    assert [leg.name for leg in truth.legs] == ["survey", "transit", "net", "transit", "inpipe"]
    assert 200e9 < truth.end_ns - truth.start_ns <= round(cfg.duration_s * 1e9)
    dt = 1.0 / cfg.trajectory.sample_rate_hz
    speed = np.linalg.norm(truth.velocities_world, axis=1)
    assert speed.max() <= cfg.trajectory.transit_speed_m_s + 1e-6
    acceleration = np.linalg.norm(np.diff(truth.velocities_world, axis=0), axis=1) / dt
    assert acceleration.max() < 0.5  # m/s^2: continuous velocity, no jumps
    forward = truth.trajectory.poses[:, :3, 0]
    yaw = np.unwrap(np.arctan2(forward[:, 1], forward[:, 0]))
    assert np.abs(np.diff(yaw)).max() / dt < math.radians(45.0)  # continuous heading
    # The smoothing kernel reaches ~3 sigma into the next leg's descent.
    survey = truth.trajectory.subset(truth.trajectory.stamps_ns <= truth.legs[0].end_ns - 5 * 10**9)
    altitude = survey.positions[:, 2] - cfg.world.seabed.z_m
    assert np.allclose(altitude, cfg.trajectory.survey_altitude_m, atol=1e-6)
    crawl = truth.trajectory.subset(
        truth.trajectory.stamps_ns >= truth.legs[-1].start_ns + 12 * 10**9
    )
    assert inside_pipe(world.run("sewer-0"), crawl.positions, margin_m=0.05).all()
    net = truth.trajectory.subset(
        (truth.trajectory.stamps_ns >= truth.legs[2].start_ns + 6 * 10**9)
        & (truth.trajectory.stamps_ns <= truth.legs[2].end_ns - 5 * 10**9)
    )
    panel = world.map.planes[0]
    standoff = panel.normal_world @ net.positions.T - panel.distance_m
    assert np.allclose(standoff, cfg.trajectory.net_standoff_m, atol=0.05)
    assert np.all(net.poses[:, :3, 0] @ panel.normal_world < -0.99)  # facing the net


def test_poses_at_interpolates_inside_and_refuses_outside(world):
    truth = fly(SimConfig(), world)
    middle = (truth.trajectory.stamps_ns[10] + truth.trajectory.stamps_ns[11]) // 2
    pose = truth.poses_at(np.array([middle]))[0]
    np.testing.assert_allclose(
        pose[:3, 3], truth.trajectory.positions[10:12].mean(axis=0), atol=1e-6
    )
    with pytest.raises(ValueError, match="outside the trajectory"):
        truth.poses_at(np.array([truth.end_ns + 1]))
