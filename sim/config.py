"""Configuration of the simulator (section ``sim``).

Every parameter names its source: a seed document (``/work/shared/seeds``: 000 stereo pipes and
valves on a SPARUS II, 001 Oculus sonar on a BlueROV2 with an RTI SeaPilot DVL, a VectorNav
VN-100 and a Bar30, 002 18-inch sewer pipe, 003 fish-farm net, 004 219 mm pipeline) or a
datasheet. Angles are radians, lengths metres, rates hertz.
"""

from __future__ import annotations

import math
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field

from sim.sensors.config import SensorsConfig


def _deg(value: float) -> float:
    return math.radians(value)


class _Section(BaseModel):
    model_config = ConfigDict(extra="forbid", validate_assignment=True)


# ------------------------------------------------------------------------------- world


class SeabedConfig(_Section):
    """Seabed relief and rocks of the pipe field."""

    z_m: float = Field(-20.0, description="mean seabed height in the ENU map frame, m (20 m deep)")
    relief_amplitude_m: float = Field(
        0.12, ge=0.0, description="standard deviation of the smooth seabed relief, m"
    )
    relief_wavelength_m: float = Field(
        9.0, gt=0.0, description="dominant wavelength of the relief (sum of 6 random waves), m"
    )
    rock_count: int = Field(30, ge=0, description="rocks scattered over the pipe field")
    rock_radius_m: tuple[float, float] = Field(
        (0.06, 0.3), description="range of rock radii (half-buried spheres), m"
    )
    rock_clearance_m: float = Field(
        0.5, ge=0.0, description="no rock closer than this to a pipe axis, the net or the sewer, m"
    )
    ridge_count: int = Field(
        0,
        ge=0,
        description="elongated half-buried rocks (ridges, ledges) in addition to the round "
        "ones, their whole axis rock_clearance_m plus their half-width from the pipes and the net",
    )
    ridge_width_m: tuple[float, float] = Field(
        (0.05, 0.5), description="range of ridge widths (before the rocks' 0.7-1.2 jitter), m"
    )
    ridge_elongation: tuple[float, float] = Field(
        (2.0, 6.0), description="range of ridge length-to-width ratios (horizontal, any heading)"
    )
    ripple_amplitude_m: float = Field(
        0.0,
        ge=0.0,
        description="standard deviation of sand ripples on the relief (3 near-parallel waves), "
        "m; 0: none (resolving them needs sim.sensors.world.seabed_cell_m well below "
        "ripple_wavelength_m)",
    )
    ripple_wavelength_m: float = Field(
        0.4, gt=0.0, description="wavelength of the sand ripples, m"
    )


class PipeFieldConfig(_Section):
    """The subsea pipe network: a trunk with a valve, two tees and elbows, two branches."""

    trunk_diameter_m: float = Field(
        0.219, gt=0.0, description="trunk outer diameter, m (seed 004's 219 mm pipeline)"
    )
    branch_diameter_m: float = Field(
        0.1143, gt=0.0, description="branch outer diameter, m (seed 001's 4.5-inch pipe)"
    )
    spur_diameter_m: float = Field(
        0.1683, gt=0.0, description="spur outer diameter, m (6-inch NPS, ASME B36.10)"
    )
    length_jitter: float = Field(
        0.1, ge=0.0, lt=0.5, description="relative random change of each run length (seeded)"
    )


class NetConfig(_Section):
    """A vertical fish-farm net panel with holes (seed 003)."""

    center_m: tuple[float, float] = Field(
        (5.0, 10.0), description="panel centre x, y in the map frame, m"
    )
    bottom_above_seabed_m: float = Field(0.4, ge=0.0, description="gap under the panel, m")
    size_m: tuple[float, float] = Field((6.0, 3.0), description="panel width and height, m")
    cell_size_m: float = Field(
        0.015, gt=0.0, description="square mesh cell side, m (seed 003: 1.5 cm)"
    )
    twine_diameter_m: float = Field(
        0.0025, gt=0.0, description="twine thickness, m (2-3 mm nylon aquaculture netting)"
    )
    deformation_m: float = Field(
        0.04, ge=0.0, description="amplitude of the mild out-of-plane billowing, m (renderers)"
    )
    hole_count: int = Field(6, ge=0, description="holes in the panel")
    hole_diameter_m: tuple[float, float] = Field(
        (0.04, 0.2), description="range of hole diameters, m (seed 003 Fig. 3 sizes)"
    )


class SewerConfig(_Section):
    """An 18-inch concrete sewer segment lying on the seabed (seed 002)."""

    mouth_m: tuple[float, float] = Field(
        (11.5, 8.8), description="x, y of the open mouth; the pipe runs along +x from here, m"
    )
    inner_diameter_m: float = Field(
        0.457, gt=0.0, description="inner diameter, m (seed 002: 18 inch)"
    )
    length_m: float = Field(9.0, gt=0.0, description="segment length, m")
    joint_spacing_m: float = Field(
        2.44, gt=0.0, description="spacing of the section joints, m (8 ft concrete pipe sections)"
    )
    ovality: float = Field(
        0.03, ge=0.0, lt=0.2, description="(Dmax - Dmin) / D of the cross-section (renderers)"
    )
    defect_count: int = Field(
        4, ge=0, description="wall defects (crack, fracture, surface damage, deposit)"
    )
    defect_size_m: tuple[float, float] = Field((0.03, 0.15), description="range of defect sizes, m")


class WorldConfig(_Section):
    """The ground-truth world."""

    seabed: SeabedConfig = Field(SeabedConfig(), description="seabed relief and rocks")
    pipes: PipeFieldConfig = Field(PipeFieldConfig(), description="subsea pipe network")
    net: NetConfig = Field(NetConfig(), description="fish-farm net panel")
    sewer: SewerConfig = Field(SewerConfig(), description="in-pipe segment")


# ------------------------------------------------------------------------------ vehicle


class TrajectoryConfig(_Section):
    """The mission plan: lawnmower survey with cross lines, net pass, in-pipe crawl."""

    sample_rate_hz: float = Field(
        50.0, gt=0.0, description="rate of the ground-truth trajectory samples"
    )
    survey_altitude_m: float = Field(
        2.0,
        ge=0.5,
        description="altitude over the mean seabed, m (seed 000: >= 1.5; seed 004: 2.3)",
    )
    survey_speed_m_s: float = Field(
        0.4, gt=0.0, description="survey speed, m/s (seed 000: SPARUS II up to 0.4)"
    )
    transit_speed_m_s: float = Field(0.5, gt=0.0, description="speed between legs, m/s")
    line_y_m: list[float] = Field(
        [0.0, 2.5, 5.0], description="y of the survey lines (alternating direction along x), m"
    )
    line_x_m: tuple[float, float] = Field(
        (-1.0, 9.5), description="x extent of the survey lines, m"
    )
    cross_x_m: list[float] = Field(
        [8.0, 4.0, 2.0],
        description="x of the cross lines (alternating direction along y): revisits, m",
    )
    cross_y_m: tuple[float, float] = Field(
        (-0.8, 5.8), description="y extent of the cross lines, m"
    )
    net_standoff_m: float = Field(
        1.7, ge=0.3, description="body to net on the net pass, m (the camera is 0.5 m closer)"
    )
    net_approach_m: float = Field(2.7, ge=0.3, description="standoff where the net leg starts, m")
    net_speed_m_s: float = Field(0.25, gt=0.0, description="speed along the net, m/s")
    inpipe_length_m: float = Field(4.0, gt=0.0, description="distance crawled inside the sewer, m")
    inpipe_speed_m_s: float = Field(0.2, gt=0.0, description="crawler speed, m/s")
    inpipe_below_axis_m: float = Field(
        0.08, ge=0.0, description="crawler body centre below the pipe axis, m (rides on the invert)"
    )
    smoothing_s: float = Field(
        2.0, gt=0.0, description="Gaussian smoothing of the plan in time: rounds corners, s"
    )
    roll_pitch_amplitude_rad: float = Field(
        _deg(1.0), ge=0.0, description="amplitude of the slow roll/pitch oscillation (swell), rad"
    )


# --------------------------------------------------------------------------- navigation


class NavigationConfig(_Section):
    """Navigation sensors and their dead-reckoning fusion (seed 001: RTI SeaPilot DVL,
    VectorNav VN-100 AHRS, Bar30 depth)."""

    rate_hz: float = Field(10.0, gt=0.0, description="DVL ping, AHRS, depth and DR output rate")
    dvl_noise_m_s: float = Field(
        0.005,
        ge=0.0,
        description="DVL velocity white noise per axis and ping, m/s (SeaPilot class)",
    )
    dvl_scale_error: float = Field(
        0.004, description="DVL velocity scale error (fixed), fraction (SeaPilot: +-0.4 %)"
    )
    dvl_scale_sigma: float = Field(
        0.004, ge=0.0, description="scale uncertainty the DR covariance assumes, fraction"
    )
    gyro_bias_rad_s: float = Field(
        _deg(10.0) / 3600.0, description="z-gyro bias (fixed), rad/s (VN-100: 10 deg/h in-run)"
    )
    gyro_bias_walk_rad_s2: float = Field(
        1e-6, ge=0.0, description="gyro bias random walk, rad/s/sqrt(s)"
    )
    gyro_arw_rad_s_rthz: float = Field(
        _deg(0.0035),
        ge=0.0,
        description="gyro angle random walk, rad/s/sqrt(Hz) (VN-100: 0.0035 deg/s/rtHz)",
    )
    heading_bias_rad: float = Field(
        _deg(0.5), description="AHRS magnetic heading bias (fixed), rad"
    )
    heading_deviation_rad: tuple[float, float] = Field(
        (_deg(1.0), _deg(1.5)),
        description="hard-iron compass deviation A sin(yaw) + B cos(yaw): (A, B), rad",
    )
    heading_disturbance_rad: float = Field(
        _deg(2.0),
        ge=0.0,
        description="magnetic disturbance (steel pipes, thrusters): Gauss-Markov sigma, rad",
    )
    heading_disturbance_time_s: float = Field(
        30.0, gt=0.0, description="correlation time of the magnetic disturbance, s"
    )
    heading_noise_rad: float = Field(_deg(0.3), ge=0.0, description="AHRS heading white noise, rad")
    heading_sigma_rad: float = Field(
        _deg(2.5),
        gt=0.0,
        description="heading accuracy the DR covariance assumes, rad (VN-100: 2 deg + disturbance)",
    )
    heading_time_constant_s: float = Field(
        10.0, gt=0.0, description="complementary filter: gyro short-term, compass over this long, s"
    )
    attitude_noise_rad: float = Field(
        _deg(0.1), gt=0.0, description="AHRS roll/pitch noise, rad (VN-100: 0.1 deg pitch/roll)"
    )
    depth_noise_m: float = Field(
        0.01,
        gt=0.0,
        description="depth sensor noise, m (Bar30: 2 mm resolution, ~1 cm in practice)",
    )
    dropout_noise_m_s: float = Field(
        0.1, gt=0.0, description="velocity uncertainty when the DVL has lost bottom lock, m/s"
    )
    altitude_noise_m: float = Field(
        0.02,
        ge=0.0,
        description="DVL altitude noise, m (bottom-track range of a 1 MHz DVL: ~1-2 cm at 2 m)",
    )


# ------------------------------------------------------------------------------- oracle


class OracleSensorConfig(_Section):
    """One oracle detector: field of view, what it detects and its noise model.

    Point noise in the sensor frame: lateral sigma = hypot(sigma0, range * angular_sigma);
    along the line of sight sigma = hypot(sigma0, range * range_sigma_per_m,
    range**2 * range_sigma_per_m2); elevation (sonar) sigma = range * elevation_sigma_rad.
    """

    enabled: bool = Field(True, description="emit this oracle's observations")
    rate_hz: float = Field(2.0, gt=0.0, description="detector frame rate")
    model: Literal["pinhole", "sonar", "lidar"] = Field(
        "pinhole",
        description="FOV shape: pinhole frustum (optical frame), sonar wedge or lidar band (FLU)",
    )
    fov_h_rad: float = Field(_deg(60.0), gt=0.0, description="horizontal field of view, rad")
    fov_v_rad: float = Field(_deg(45.0), gt=0.0, description="vertical field of view, rad")
    range_m: tuple[float, float] = Field((0.5, 3.0), description="detection range, m")
    point_kinds: list[str] = Field(
        ["valve", "elbow", "tee", "pipe_end"], description="point landmark classes it detects"
    )
    pipes: bool = Field(True, description="detects pipe runs (axis clipped to the FOV)")
    planes: bool = Field(False, description="detects net panels")
    sigma0_m: float = Field(0.015, gt=0.0, description="isotropic noise floor of a detection, m")
    angular_sigma_rad: float = Field(0.001, ge=0.0, description="bearing noise, rad")
    range_sigma_per_m: float = Field(0.0, ge=0.0, description="range noise growing with range, m/m")
    range_sigma_per_m2: float = Field(
        0.0028, ge=0.0, description="range noise growing with range squared, 1/m (stereo)"
    )
    elevation_sigma_rad: float = Field(
        0.0, ge=0.0, description="elevation noise (sonar ambiguity), rad"
    )
    diameter_sigma: float = Field(
        0.05, ge=0.0, description="relative noise of a reported pipe diameter"
    )
    pipe_sample_spacing_m: float = Field(
        0.1, gt=0.0, description="spacing of the pipe axis samples, m"
    )
    pipe_min_length_m: float = Field(
        0.3, gt=0.0, description="shortest visible pipe piece reported, m"
    )
    plane_normal_sigma_rad: float = Field(0.02, gt=0.0, description="net plane normal noise, rad")
    plane_distance_sigma_m: float = Field(0.02, gt=0.0, description="net plane distance noise, m")
    plane_min_fraction: float = Field(
        0.3, gt=0.0, le=1.0, description="fraction of the view the panel must fill"
    )


def _stereo() -> OracleSensorConfig:
    # Seed 000: Manta G283, f = 1505.5 px at 1920x1440 (65 x 51 deg per camera; the stereo
    # overlap is narrower), decimated to 960x720: f = 752.75 px. Depth sigma = z^2 sd / (f B)
    # with 0.25 px disparity noise and a 0.12 m baseline: 0.0028 z^2.
    return OracleSensorConfig(rate_hz=2.0, angular_sigma_rad=0.5 / 752.75)


def _sonar() -> OracleSensorConfig:
    # Seed 001: M1200d mode 130 x 20 deg, 0.1-10 m, 10 Hz pings (detector at 5 Hz); elevation is
    # unknown inside the 20 deg aperture: uniform -> sigma = aperture / sqrt(12).
    return OracleSensorConfig(
        rate_hz=5.0,
        model="sonar",
        fov_h_rad=_deg(130.0),
        fov_v_rad=_deg(20.0),
        range_m=(0.1, 10.0),
        point_kinds=[],
        sigma0_m=0.02,
        angular_sigma_rad=_deg(0.5),
        range_sigma_per_m2=0.0,
        range_sigma_per_m=0.002,
        elevation_sigma_rad=_deg(20.0) / math.sqrt(12.0),
        pipe_sample_spacing_m=0.25,
        pipe_min_length_m=0.5,
    )


def _camera() -> OracleSensorConfig:
    # Seed 003: monocular hole localisation from the known 1.5 cm mesh scale: depth error a few
    # percent of range.
    return OracleSensorConfig(
        rate_hz=2.0,
        fov_h_rad=_deg(80.0),
        fov_v_rad=_deg(64.0),
        range_m=(0.3, 3.0),
        point_kinds=["hole"],
        pipes=False,
        planes=True,
        sigma0_m=0.01,
        angular_sigma_rad=0.003,
        range_sigma_per_m=0.04,
        range_sigma_per_m2=0.0,
    )


def _lidar() -> OracleSensorConfig:
    # Seed 002 / VLP-16: 360 x 30 deg, +-3 cm per return; features fitted to many returns.
    return OracleSensorConfig(
        rate_hz=5.0,
        model="lidar",
        fov_h_rad=2.0 * math.pi,
        fov_v_rad=_deg(30.0),
        range_m=(0.3, 8.0),
        point_kinds=["defect"],
        sigma0_m=0.015,
        angular_sigma_rad=0.0,
        range_sigma_per_m2=0.0,
        range_sigma_per_m=0.002,
        pipe_sample_spacing_m=0.2,
    )


class OracleConfig(_Section):
    """Oracle observations: ground truth in each sensor's view, with noise, misses and false
    positives, on ``mission.topics.oracle_prefix + '/' + sensor``."""

    enabled: bool = Field(True, description="write oracle observation topics")
    miss_probability: float = Field(
        0.1, ge=0.0, lt=1.0, description="chance a visible landmark is missed"
    )
    false_positive_rate: float = Field(
        0.05,
        ge=0.0,
        description="false detections per true detection in view (Poisson)",
    )
    valve_type_error: float = Field(
        0.05, ge=0.0, le=1.0, description="chance a valve is reported with the wrong type"
    )
    axis_sigma_rad: float = Field(0.05, ge=0.0, description="noise of a reported valve axis, rad")
    stereo: OracleSensorConfig = Field(_stereo(), description="downward stereo (seed 000)")
    sonar: OracleSensorConfig = Field(_sonar(), description="forward-looking sonar (seed 001)")
    camera: OracleSensorConfig = Field(
        _camera(), description="forward camera on the net (seed 003)"
    )
    lidar: OracleSensorConfig = Field(_lidar(), description="LiDAR in the sewer (seed 002)")


# ------------------------------------------------------------------------------- faults


class DvlDropoutFault(_Section):
    """DVL bottom-lock loss: no velocity, DR coasts on the last velocity and degrades."""

    enabled: bool = Field(False, description="inject DVL bottom-lock losses")
    windows_s: list[tuple[float, float]] = Field(
        [(70.0, 15.0), (150.0, 10.0)],
        description="(start, duration) of each loss, s from mission start",
    )


class FrameFault(_Section):
    """Dropped and duplicated sensor / oracle frames."""

    enabled: bool = Field(False, description="drop and duplicate frames")
    drop_probability: float = Field(
        0.05, ge=0.0, le=1.0, description="chance a frame is not written"
    )
    duplicate_probability: float = Field(
        0.03, ge=0.0, le=1.0, description="chance a frame is written twice"
    )


class JitterFault(_Section):
    """Timestamp jitter on sensor / oracle headers (the stamp lies about the capture time)."""

    enabled: bool = Field(False, description="jitter header stamps")
    sigma_s: float = Field(0.01, ge=0.0, description="standard deviation of the stamp error, s")


class ClutterFault(_Section):
    """Clutter: random spurious detections every frame, and persistent spurious objects."""

    enabled: bool = Field(False, description="add clutter detections")
    per_frame: float = Field(0.3, ge=0.0, description="mean random false detections per frame")
    objects: int = Field(
        3, ge=0, description="persistent spurious objects (debris) in the pipe field"
    )


class HeadingJumpFault(_Section):
    """A step in the compass heading bias (a magnetic disturbance)."""

    enabled: bool = Field(False, description="inject a heading-bias jump")
    time_s: float = Field(100.0, ge=0.0, description="when the jump happens, s from mission start")
    jump_rad: float = Field(_deg(5.0), description="size of the jump, rad")


class FaultsConfig(_Section):
    """Switchable faults (all off by default)."""

    dvl_dropout: DvlDropoutFault = Field(DvlDropoutFault(), description="DVL bottom-lock loss")
    frames: FrameFault = Field(FrameFault(), description="dropped and duplicated frames")
    jitter: JitterFault = Field(JitterFault(), description="timestamp jitter")
    clutter: ClutterFault = Field(ClutterFault(), description="clutter and spurious objects")
    heading_jump: HeadingJumpFault = Field(HeadingJumpFault(), description="heading-bias jump")


# --------------------------------------------------------------------------------- root


class SimConfig(_Section):
    """Simulated inspection mission."""

    duration_s: float = Field(
        240.0, gt=0.0, description="vehicle time simulated, s; the plan is cut here if longer"
    )
    world: WorldConfig = Field(WorldConfig(), description="ground-truth world")
    trajectory: TrajectoryConfig = Field(TrajectoryConfig(), description="mission plan")
    navigation: NavigationConfig = Field(
        NavigationConfig(), description="navigation sensors and DR"
    )
    oracle: OracleConfig = Field(OracleConfig(), description="oracle observations")
    faults: FaultsConfig = Field(FaultsConfig(), description="switchable faults")
    previews: bool = Field(True, description="write preview PNGs")
    sensors: SensorsConfig = Field(SensorsConfig(), description="simulated sensors")
