"""Forward-looking sonar frontend: flat-seabed geometry, classical detection, inputs, CLI."""

from __future__ import annotations

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from frontends.config import SonarConfig
from frontends.observations import PipeEnd
from frontends.sonar import SonarFrontend, fan_from_message
from frontends.sonar_geometry import FlatSeabed, unit_direction
from slam.cli import app
from slam.config import InfraslamConfig
from slam.mission import MissionWriter, SonarFan, array_to_image, fan_to_sonar_image

TILT_RAD = np.radians(20.0)
APERTURE_RAD = np.radians(20.0)
FOV_RAD = np.radians(130.0)
DIAMETER_M = 0.219


def tilted_sonar(translation=(0.0, 0.0, 0.0)) -> np.ndarray:
    """base_T_sonar: the boresight pitched 20 degrees down."""
    base_T_sonar = np.eye(4)
    c, s = np.cos(TILT_RAD), np.sin(TILT_RAD)
    base_T_sonar[:3, :3] = [[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]]
    base_T_sonar[:3, 3] = translation
    return base_T_sonar


def synthetic_fan(
    seed: int,
    altitude_m: float,
    line: tuple[np.ndarray, np.ndarray] | None,
    bins: int = 400,
    beams: int = 512,
    shadow: bool = True,
) -> SonarFan:
    """A uint8 fan like the simulator's: exponential speckle everywhere, brighter returns
    where a pipe of DIAMETER_M lies on the flat seabed (``line`` = point, unit direction of its
    axis in the levelled plane). The pipe echoes from its near surface: a return at range r
    comes from the axis point at r + D/2 along the same ray. Behind it (``shadow``) the seabed
    whose ray passes through the pipe is hidden: noise only, a quarter of the seabed's level."""
    rng = np.random.default_rng(seed)
    ranges = np.linspace(0.1, 10.0, bins)
    azimuths = np.linspace(FOV_RAD / 2, -FOV_RAD / 2, beams)
    image = rng.exponential(0.12, (bins, beams))
    if line is not None:
        seabed = FlatSeabed.from_rig(tilted_sonar(), altitude_m, 0.1, APERTURE_RAD)
        r, theta = np.meshgrid(ranges, azimuths, indexing="ij")
        if shadow:
            _, p_floor, on_floor = seabed.project(r.ravel(), theta.ravel())
            # The ray from the sonar (height H) to a seabed point, at the fraction u of the
            # way, is a(u) = a0 + u (a1 - a0) across the axis line and H (1 - u) high; the
            # point is hidden when that passes through the pipe, a^2 + (z - D/2)^2 < D^2/4:
            # a quadratic in u with a root in (0, 1).
            height, radius = seabed.altitude_m, DIAMETER_M / 2
            normal = np.array([-line[1][1], line[1][0]])
            a0 = -line[0] @ normal
            delta = (p_floor[:, :2] - line[0]) @ normal - a0
            qa = delta**2 + height**2
            qb = 2.0 * (a0 * delta - height * (height - radius))
            qc = a0**2 + (height - radius) ** 2 - radius**2
            u = np.clip(-qb / (2.0 * qa), 0.0, 1.0)  # where the ray comes closest
            hidden = on_floor & (qa * u**2 + qb * u + qc < 0.0)
            image[hidden.reshape(bins, beams)] *= 0.25
        axis_r = r.ravel() + DIAMETER_M / 2
        _, p_level, valid = seabed.project(axis_r, theta.ravel(), DIAMETER_M / 2)
        phi, _, _ = seabed.elevation(axis_r, theta.ravel(), DIAMETER_M / 2)
        offset = p_level[:, :2] - line[0]
        across = np.abs(offset[:, 0] * line[1][1] - offset[:, 1] * line[1][0])
        pipe = (valid & (np.abs(phi) <= APERTURE_RAD / 2) & (across < DIAMETER_M / 2)).reshape(
            bins, beams
        )
        image[pipe] = 0.35 + rng.gamma(2.0, 0.08, pipe.sum())
    intensity = np.clip(image * 255.0, 0, 255).astype(np.uint8).astype(np.float32)
    return SonarFan(intensity, ranges, azimuths, APERTURE_RAD)


def frontend() -> SonarFrontend:
    return SonarFrontend(
        SonarConfig(detector="classical", pipe_diameter_m=DIAMETER_M), tilted_sonar()
    )


# ---------------------------------------------------------------------------------- geometry


def test_flat_seabed_point_straight_ahead():
    altitude = 2.0
    seabed = FlatSeabed.from_rig(tilted_sonar(), altitude, 0.1, APERTURE_RAD)
    depression = np.radians(25.0)  # 5 degrees below the boresight
    ground = altitude / np.tan(depression)
    slant = np.hypot(ground, altitude)
    p_sonar, p_level, valid = seabed.project(np.array([slant]), np.array([0.0]))
    assert valid[0]
    np.testing.assert_allclose(p_level[0], [ground, 0.0, -altitude], atol=1e-9)
    expected = slant * unit_direction(np.array([0.0]), np.array([-np.radians(5.0)]))[0]
    np.testing.assert_allclose(p_sonar[0], expected, atol=1e-9)


def test_flat_seabed_keeps_range_and_bearing_off_axis():
    seabed = FlatSeabed.from_rig(tilted_sonar((0.6, 0.0, -0.1)), 1.5, 0.1, APERTURE_RAD)
    assert seabed.altitude_m == pytest.approx(1.4)
    ranges = np.array([3.0, 4.5, 6.0])
    azimuths = np.radians([40.0, -20.0, 55.0])
    p_sonar, p_level, valid = seabed.project(ranges, azimuths)
    assert valid.all()
    np.testing.assert_allclose(p_level[:, 2], -1.4, atol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(p_sonar, axis=1), ranges, atol=1e-9)
    np.testing.assert_allclose(np.arctan2(p_sonar[:, 1], p_sonar[:, 0]), azimuths, atol=1e-9)
    # Closer than the altitude the seabed cannot be reached.
    assert not seabed.project(np.array([1.0]), np.array([0.0]))[2][0]


def test_vehicle_pitch_moves_the_seabed_point():
    level = FlatSeabed.from_rig(tilted_sonar(), 2.0, 0.1, APERTURE_RAD)
    pitched = FlatSeabed.from_rig(tilted_sonar(), 2.0, 0.1, APERTURE_RAD, pitch_rad=0.05)
    r, theta = np.array([5.0]), np.array([0.0])
    phi_level = level.elevation(r, theta)[0][0]
    phi_pitched = pitched.elevation(r, theta)[0][0]
    # Nose further down: the same seabed range lies higher in the beam.
    assert phi_pitched == pytest.approx(phi_level + 0.05, abs=1e-9)


def test_pipe_axis_lies_half_a_diameter_beyond_its_echo():
    seabed = FlatSeabed.from_rig(tilted_sonar(), 2.0, 0.1, APERTURE_RAD)
    # An axis point on the plane half a diameter over the seabed, 4 m ahead, 1 m to port.
    depth = seabed.altitude_m - DIAMETER_M / 2
    p_level = np.array([4.0, 1.0, -depth])
    p_sonar = seabed.to_sonar(p_level[None])[0]
    echo_range = np.linalg.norm(p_sonar) - DIAMETER_M / 2
    azimuth = np.arctan2(p_sonar[1], p_sonar[0])
    _, found, valid = seabed.project_axis(np.array([echo_range]), np.array([azimuth]), DIAMETER_M)
    assert valid[0]
    np.testing.assert_allclose(found[0], p_level, atol=1e-9)


def test_covariance_is_largest_along_the_elevation_arc():
    seabed = FlatSeabed.from_rig(tilted_sonar(), 2.0, 0.1, APERTURE_RAD)
    p_sonar, _, _ = seabed.project(np.array([3.0, 6.0]), np.radians([10.0, -30.0]))
    covariances = seabed.covariance(p_sonar, 0.006, 0.0087)
    for p, cov in zip(p_sonar, covariances, strict=True):
        values, vectors = np.linalg.eigh(cov)
        r = np.linalg.norm(p)
        theta = np.arctan2(p[1], p[0])
        phi = np.arcsin(p[2] / r)
        arc = np.array([-np.sin(phi) * np.cos(theta), -np.sin(phi) * np.sin(theta), np.cos(phi)])
        assert abs(vectors[:, -1] @ arc) > 0.999
        assert values[-1] > 3.0 * values[-2]
        # Never more than a uniform elevation over the aperture.
        assert np.sqrt(values[-1]) <= r * APERTURE_RAD / np.sqrt(12.0) + 1e-9


# ------------------------------------------------------------------------------- detection


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_classical_detects_a_synthetic_pipe(seed):
    altitude = 1.6
    heading = np.radians([12.0, -35.0, 70.0][seed])
    direction = np.array([np.cos(heading), np.sin(heading)])
    point = np.array([4.5, [0.3, -0.5, 0.8][seed]])
    fan = synthetic_fan(seed, altitude, (point, direction))
    detection = frontend().detect(fan, 123, 255.0, altitude)
    assert len(detection.observations) == 1
    observation, trace = detection.observations[0], detection.traces[0]
    assert observation.frame_id == "sonar" and observation.stamp_ns == 123
    found = trace.xy[-1] - trace.xy[0]
    error_deg = np.degrees(np.arccos(abs(found @ direction) / np.linalg.norm(found)))
    assert error_deg < 2.0
    offset = trace.xy - point
    lateral = np.abs(offset[:, 0] * direction[1] - offset[:, 1] * direction[0])
    assert lateral.max() < 0.05
    assert observation.length_m > 2.0
    # The axis samples are in the sonar frame, on the plane half a diameter over the seabed.
    p_level = observation.axis_sensor @ detection.seabed.level_R_sonar.T
    np.testing.assert_allclose(p_level[:, 2], -(altitude - DIAMETER_M / 2), atol=1e-9)
    # A pipe crossing the whole fan is cut by the field of view at both ends.
    assert observation.ends == (PipeEnd.CUT, PipeEnd.CUT)


def test_classical_rejects_a_line_of_echoes_without_a_shadow():
    # The same echoes with the seabed visible behind them (a net panel's lower edge, say):
    # no pipe.
    altitude = 1.6
    line = (np.array([4.5, 0.3]), np.array([np.cos(1.2), np.sin(1.2)]))
    fan = synthetic_fan(0, altitude, line, shadow=False)
    assert frontend().detect(fan, 0, 255.0, altitude).observations == []


def test_classical_sees_a_real_end():
    altitude = 1.6
    direction = np.array([1.0, 0.0])
    fan = synthetic_fan(3, altitude, (np.array([3.0, 0.2]), direction))
    # Erase the pipe beyond 5.5 m ground range: it ends inside the imaged seabed.
    seabed = FlatSeabed.from_rig(tilted_sonar(), altitude, 0.1, APERTURE_RAD)
    r, theta = np.meshgrid(fan.ranges_m, fan.azimuths_rad, indexing="ij")
    _, p_level, _ = seabed.project(r.ravel(), theta.ravel(), DIAMETER_M / 2)
    beyond = (p_level[:, 0] > 5.5).reshape(r.shape)
    rng = np.random.default_rng(9)
    intensity = fan.intensity.copy()
    intensity[beyond] = np.clip(rng.exponential(0.12, beyond.sum()) * 255, 0, 255).astype(np.uint8)
    fan = SonarFan(intensity, fan.ranges_m, fan.azimuths_rad, fan.elevation_aperture_rad)
    # The shadow test is off: this pipe runs straight out under the sonar, so its shadow lies
    # beside it and its end cap's shadow, behind it in range, was erased with the pipe; the
    # end's kind is what is tested.
    cfg = SonarConfig(detector="classical", pipe_diameter_m=DIAMETER_M, shadow_min_contrast=1.0)
    observation = SonarFrontend(cfg, tilted_sonar()).detect(fan, 0, 255.0, altitude).observations[0]
    far = int(np.argmax(observation.axis_sensor[:, 0] - observation.axis_sensor[0, 0]).clip(0))
    ends = {0: observation.ends[0], len(observation.axis_sensor) - 1: observation.ends[1]}
    assert ends[far] == PipeEnd.END
    assert ends[len(observation.axis_sensor) - 1 - far] == PipeEnd.CUT


@pytest.mark.parametrize("seed", range(5))
def test_no_detection_in_pipe_free_speckle(seed):
    fan = synthetic_fan(100 + seed, 1.6, None)
    assert frontend().detect(fan, 0, 255.0, 1.6).observations == []


def test_clutter_filling_a_strip_is_not_a_pipe():
    # Bright blobs (rocks, speckle on a slope) scattered evenly over a 1 m wide strip: as many
    # bright returns as a pipe gives, along a line, but spread over the RANSAC corridor.
    altitude = 1.6
    fan = synthetic_fan(7, altitude, None)
    seabed = FlatSeabed.from_rig(tilted_sonar(), altitude, 0.1, APERTURE_RAD)
    r, theta = np.meshgrid(fan.ranges_m, fan.azimuths_rad, indexing="ij")
    _, p_level, valid = seabed.project(r.ravel(), theta.ravel())
    strip = valid & (np.abs(p_level[:, 1] - 0.3) < 0.5) & (np.abs(p_level[:, 0] - 5.0) < 2.0)
    rng = np.random.default_rng(8)
    centres = rng.choice(np.flatnonzero(strip), 60, replace=False)
    intensity = fan.intensity.copy()
    for row, col in zip(*np.unravel_index(centres, r.shape), strict=True):
        intensity[row : row + 4, col : col + 8] = 200.0  # a blob wider than the despeckle filter
    fan = SonarFan(intensity, fan.ranges_m, fan.azimuths_rad, APERTURE_RAD)
    assert frontend().detect(fan, 0, 255.0, altitude).observations == []


def test_projected_sonar_image_and_polar_image_inputs_agree():
    cfg = SonarConfig(detector="classical", pipe_diameter_m=DIAMETER_M, image_range_m=(0.1, 10.0))
    fan = synthetic_fan(4, 1.6, (np.array([4.0, 0.0]), np.array([0.9, 0.3]) / np.hypot(0.9, 0.3)))
    projected, scale_a = fan_from_message(fan_to_sonar_image(fan, 7), cfg)
    image = array_to_image(fan.intensity.astype(np.uint8), "mono8", 7, "sonar")
    polar, scale_b = fan_from_message(image, cfg)
    assert scale_a == scale_b == 255.0
    np.testing.assert_allclose(projected.azimuths_rad, fan.azimuths_rad, atol=1e-6)
    np.testing.assert_allclose(polar.azimuths_rad, fan.azimuths_rad, atol=1e-9)
    front = SonarFrontend(cfg, tilted_sonar())
    a = front.detect(projected, 7, scale_a, 1.6).observations[0].axis_sensor
    b = front.detect(polar, 7, scale_b, 1.6).observations[0].axis_sensor
    np.testing.assert_allclose(a, b, atol=1e-3)


def test_rejects_other_message_types():
    with pytest.raises(ValueError, match="ProjectedSonarImage"):
        fan_from_message(object(), SonarConfig())


# ------------------------------------------------------------------------------------- CLI


def test_detect_sonar_cli_json(tmp_path):
    cfg = InfraslamConfig()
    altitude = 1.6
    # The default rig: tilted 20 degrees down, 0.1 m under base_link.
    seabed_height = altitude + cfg.rig.base_T("sonar")[2, 3]
    fan = synthetic_fan(5, seabed_height, (np.array([4.5, 0.0]), np.array([1.0, 0.0])))
    mission = tmp_path / "one.mcap"
    topic = cfg.mission.topics.sonar_image
    with MissionWriter(mission) as writer:
        writer.add_topic(topic, "marine_acoustic_msgs/msg/ProjectedSonarImage")
        for stamp in (1_000, 2_000):
            writer.write(topic, stamp, fan_to_sonar_image(fan, stamp))
    plot = tmp_path / "sonar.png"
    result = CliRunner().invoke(
        app,
        ["detect", "sonar", str(mission), "--index", "1", "--altitude", str(altitude),
         "--detector", "classical", "--json", "--plot", str(plot)],
    )
    assert result.exit_code == 0, result.output
    summary = json.loads(result.output)
    assert {"source", "index", "stamp_ns", "detector", "frame_id", "sonar_altitude_m",
            "pipe_pixels", "pipes", "plot"} <= summary.keys()
    assert summary["stamp_ns"] == 2_000 and summary["detector"] == "classical"
    assert len(summary["pipes"]) == 1
    pipe = summary["pipes"][0]
    assert {"axis_sensor", "direction_sensor", "length_m", "diameter_m", "ends", "score",
            "support", "sigma_m"} <= pipe.keys()
    assert plot.stat().st_size > 10_000


def test_detect_sonar_cli_names_a_missing_topic(tmp_path):
    mission = tmp_path / "empty.mcap"
    with MissionWriter(mission) as writer:
        writer.add_topic("/other", "sensor_msgs/msg/Image")
        writer.write("/other", 1, array_to_image(np.zeros((4, 4), np.uint8), "mono8", 1, "x"))
    result = CliRunner().invoke(app, ["detect", "sonar", str(mission)])
    assert result.exit_code != 0
    assert "/sonar/image" in str(result.exception) + result.output
