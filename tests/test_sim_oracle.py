"""Oracle observations (sim/oracle.py) and their codec (frontends/oracle.py)."""

from __future__ import annotations

import dataclasses
import json

import gtsam
import numpy as np
import pytest
from scipy.stats import chi2

from frontends.observations import (
    PipeEnd,
    PipeObservation,
    PlaneObservation,
    PointKind,
    PointObservation,
)
from frontends.oracle import decode, decode_labels, encode, encode_text
from sim.config import OracleConfig
from sim.layout import build_world, stream
from sim.oracle import ORACLE_SENSORS, Oracle, frame_stamps
from sim.vehicle import fly
from slam.config import InfraslamConfig


@pytest.fixture(scope="module")
def scene():
    cfg = InfraslamConfig()
    world = build_world(cfg.sim.world, 4)
    return cfg, world, fly(cfg.sim, world)


def _frames(scene, oracle_cfg: OracleConfig, sensor: str, every: int = 1):
    """(world_T_sensor, items) of every ``every``-th frame of a sensor over the mission."""
    cfg, world, truth = scene
    oracle = Oracle(world, oracle_cfg, [], stream(0, "oracle"))
    stamps = frame_stamps(oracle.sensor_config(sensor), truth.start_ns, truth.end_ns)[::every]
    poses = truth.poses_at(stamps) @ cfg.rig.base_T(sensor)
    return [
        (pose, oracle.observe(sensor, pose, int(stamp)))
        for pose, stamp in zip(poses, stamps, strict=True)
    ]


def _clean() -> OracleConfig:
    return OracleConfig(miss_probability=0.0, false_positive_rate=0.0)


@pytest.fixture(scope="module")
def clean(scene):
    """Every other frame of every sensor without misses or false positives (computed once)."""
    return {sensor: _frames(scene, _clean(), sensor, every=2) for sensor in ORACLE_SENSORS}


def _in_sensor(pose: np.ndarray, p_world: np.ndarray) -> np.ndarray:
    return np.linalg.solve(pose, np.append(p_world, 1.0))[:3]


@pytest.mark.parametrize("sensor", ["stereo", "camera", "lidar"])
def test_point_observations_land_on_the_landmarks_within_their_covariance(scene, clean, sensor):
    _, world, _ = scene
    d2 = []
    for pose, items in clean[sensor]:
        for item in items:
            if isinstance(item.observation, PointObservation):
                obs = item.observation
                assert obs.frame_id == sensor
                residual = obs.p_sensor - _in_sensor(pose, world.point(item.label).p_world)
                d2.append(residual @ np.linalg.solve(obs.covariance, residual))
    assert len(d2) > 30
    assert np.mean(d2) == pytest.approx(3.0, rel=0.25)
    assert np.mean(np.array(d2) < chi2.ppf(0.99, 3)) > 0.97


def test_stereo_noise_grows_with_range_squared():
    from sim.oracle import point_covariances

    cfg = OracleConfig().stereo
    near, far = point_covariances(cfg, np.array([[0.0, 0.0, 1.5], [0.0, 0.0, 3.0]]))
    excess = lambda cov: cov[2, 2] - cfg.sigma0_m**2  # noqa: E731 - the range-dependent part
    assert excess(far) / excess(near) == pytest.approx(16.0, rel=0.02)


def test_pipe_samples_lie_on_the_run_axis_within_their_covariance(scene, clean):
    _, world, _ = scene
    d2, real_ends = [], 0
    for sensor in ("stereo", "sonar"):
        for pose, items in clean[sensor][::2]:
            for item in items:
                obs = item.observation
                if not isinstance(obs, PipeObservation):
                    continue
                run = world.run(item.label)
                a, b = _in_sensor(pose, run.p0_world), _in_sensor(pose, run.p1_world)
                axis = (b - a) / np.linalg.norm(b - a)
                basis = np.linalg.svd(np.eye(3) - np.outer(axis, axis))[0][:, :2]  # across the axis
                for sample, cov in zip(obs.axis_sensor, obs.covariances, strict=True):
                    residual = basis.T @ (sample - a)
                    d2.append(residual @ np.linalg.solve(basis.T @ cov @ basis, residual))
                for end, node_end, node in ((obs.ends[0], run.end0, a), (obs.ends[1], run.end1, b)):
                    if end != PipeEnd.CUT:
                        assert end == node_end
                        sample = obs.axis_sensor[0] if node is a else obs.axis_sensor[-1]
                        cov = obs.covariances[0] if node is a else obs.covariances[-1]
                        residual = sample - node
                        assert residual @ np.linalg.solve(cov, residual) < chi2.ppf(0.9999, 3)
                        real_ends += 1
    assert np.mean(d2) == pytest.approx(2.0, rel=0.25)
    assert real_ends > 20


def test_cut_ends_are_at_the_edge_of_the_view(scene):
    cfg, world, _ = scene
    oracle = Oracle(world, _clean(), [], stream(0, "oracle"))
    sensor_cfg = oracle.sensor_config("stereo")
    # Straight above the middle of the longest field run: both ends fall outside the view.
    run = max((r for r in world.map.pipe_runs if r.id.startswith("run")), key=lambda r: r.length_m)
    world_T_body = np.eye(4)
    world_T_body[:3, :3] = gtsam.Rot3.Yaw(float(np.arctan2(*run.direction_world[1::-1]))).matrix()
    world_T_body[:3, 3] = (run.p0_world + run.p1_world) / 2 + np.array([0.0, 0.0, 2.0])
    pose = world_T_body @ cfg.rig.base_T("stereo")
    pipes = [i for i in oracle.observe("stereo", pose, 0) if i.label == run.id]
    assert len(pipes) == 1
    obs = pipes[0].observation
    assert obs.ends == (PipeEnd.CUT, PipeEnd.CUT)
    half_fov = max(sensor_cfg.fov_h_rad, sensor_cfg.fov_v_rad) / 2
    for sample in (obs.axis_sensor[0], obs.axis_sensor[-1]):
        off_axis = np.arctan2(np.hypot(*sample[:2]), sample[2])
        assert off_axis > 0.6 * half_fov  # it ends where the view does, not before


def test_plane_observations_match_the_panel(scene, clean):
    _, world, _ = scene
    panel = world.map.planes[0]
    errors = []
    for pose, items in clean["camera"]:
        for item in items:
            if isinstance(item.observation, PlaneObservation):
                obs = item.observation
                normal = pose[:3, :3].T @ panel.normal_world
                distance = panel.distance_m - panel.normal_world @ pose[:3, 3]
                xi = np.append(
                    gtsam.Unit3(normal).localCoordinates(gtsam.Unit3(obs.normal)),
                    obs.distance_m - distance,
                )
                errors.append(xi @ np.linalg.solve(obs.covariance, xi))
    assert len(errors) > 10
    assert np.mean(errors) == pytest.approx(3.0, rel=0.35)


def test_lidar_sees_only_inside_the_sewer_and_defects_only_from_inside(scene, clean):
    _, world, truth = scene
    inpipe = next(leg for leg in truth.legs if leg.name == "inpipe")
    for sensor in ORACLE_SENSORS:
        for _, items in clean[sensor]:
            for item in items:
                obs = item.observation
                if sensor == "lidar":
                    assert (
                        item.label == "sewer-0" or world.point(item.label).kind == PointKind.DEFECT
                    )
                    assert obs.stamp_ns >= inpipe.start_ns
                elif isinstance(obs, PointObservation):
                    assert obs.kind != PointKind.DEFECT


def test_every_structure_is_seen_on_several_passes(scene, clean):
    _, world, _ = scene
    seen_at: dict[str, list[int]] = {}
    for _, items in clean["stereo"]:
        for item in items:
            seen_at.setdefault(item.label, []).append(item.observation.stamp_ns)
    for kind in ("valve", "elbow", "tee"):
        for point in world.map.points_of(kind):
            stamps = np.array(sorted(seen_at.get(point.id, [])))
            # A new pass starts after 5 s without a sighting.
            passes = 1 + int(np.sum(np.diff(stamps) > 5e9)) if stamps.size else 0
            assert passes >= 2, f"{point.id} seen on {passes} pass(es)"


def test_misses_and_false_positives_follow_their_rates(scene, clean):
    counts = {"true": 0, "false": 0}
    clean_count = sum(len(items) for _, items in clean["sonar"][::2])
    for _, items in _frames(scene, OracleConfig(), "sonar", every=4):
        for item in items:
            counts["true" if item.label else "false"] += 1
    assert counts["true"] / clean_count == pytest.approx(0.9, abs=0.03)
    assert counts["false"] / clean_count == pytest.approx(0.05, abs=0.02)


def test_codec_round_trips_exactly(scene, clean):
    # Camera frames with false positives (label None), stereo points and pipes.
    frames = clean["stereo"][::4] + _frames(scene, OracleConfig(), "camera", every=2)
    items = [item for _, frame in frames for item in frame]
    kinds = {type(i.observation) for i in items}
    assert kinds == {PointObservation, PipeObservation, PlaneObservation}
    observations = [i.observation for i in items]
    labels = [i.label for i in items]
    message = encode(123, "stereo", observations, labels)
    decoded = decode(message)
    assert decode_labels(message) == labels
    assert encode_text(123, "stereo", decoded, labels) == message.data
    for original, back in zip(observations, decoded, strict=True):
        assert type(back) is type(original)
        for name, value in vars(original).items():
            if isinstance(value, np.ndarray):
                assert np.array_equal(getattr(back, name), value)
            else:
                assert getattr(back, name) == value
    assert decode(encode(5, "sonar", [])) == []


def test_codec_refuses_foreign_messages():
    with pytest.raises(ValueError, match="schema"):
        decode(json.dumps({"schema": "other/1", "observations": []}))
    with pytest.raises(ValueError, match="not JSON"):
        decode("{not json")
    bad = json.dumps({"schema": "infraslam.oracle/1", "observations": [{"type": "blob"}]})
    with pytest.raises(ValueError, match="unknown observation type"):
        decode(bad)


def test_a_world_without_pipe_runs_still_gives_point_and_plane_observations(scene):
    cfg, world, truth = scene
    # No pipes, so none of the defects that lie inside them either.
    points = [p for p in world.map.points if "pipe" not in p.attributes]
    bare_map = dataclasses.replace(world.map, points=points, pipe_runs=[])
    bare = dataclasses.replace(world, map=bare_map)
    oracle = Oracle(bare, _clean(), [], stream(0, "oracle"))
    found = []
    for sensor in ORACLE_SENSORS:
        stamps = frame_stamps(oracle.sensor_config(sensor), truth.start_ns, truth.end_ns)[::10]
        poses = truth.poses_at(stamps) @ cfg.rig.base_T(sensor)
        for pose, stamp in zip(poses, stamps, strict=True):
            found += oracle.observe(sensor, pose, int(stamp))
    kinds = {type(item.observation) for item in found}
    assert PipeObservation not in kinds
    assert {PointObservation, PlaneObservation} <= kinds
