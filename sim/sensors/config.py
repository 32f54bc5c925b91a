"""Configuration of the simulated sensors (section ``sim.sensors``).

A default that comes from a source names it: a seed paper in ``../seeds`` (000 stereo pipes
and valves, 001 / 004 forward-looking sonar, 002 in-pipe LiDAR, 003 net camera) or a sensor
datasheet; the others are modelling choices, tuned so the previews look like the real data.
Angles are radians (the description gives degrees).
"""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field


class _Section(BaseModel):
    model_config = ConfigDict(extra="forbid", validate_assignment=True)


class WaterOpticsConfig(_Section):
    """Light in water, shared by the stereo rig and the camera."""

    attenuation_rgb_per_m: tuple[float, float, float] = Field(
        (0.25, 0.07, 0.09),
        description="beam attenuation of red, green, blue, 1/m (clear coastal water, as seed "
        "000's Mediterranean trials: red dies first)",
    )
    backscatter_rgb: tuple[float, float, float] = Field(
        (0.05, 0.12, 0.14), description="veiling light (haze) colour at infinite range, 0-1"
    )


class StereoConfig(_Section):
    """Downward stereo rig of seed 000: two Manta G283, images decimated 1920x1440 -> 960x720."""

    enabled: bool = Field(True, description="simulate the stereo point cloud")
    rate_hz: float = Field(
        1.0, gt=0.0, description="cloud rate, Hz (seed 000 processes 0.72 fps on the AUV)"
    )
    width_px: int = Field(960, gt=0, description="decimated image width, pixels (seed 000)")
    height_px: int = Field(720, gt=0, description="decimated image height, pixels (seed 000)")
    focal_px: float = Field(
        752.75,
        gt=0.0,
        description="focal length at 960x720, pixels (seed 000: 1505.5 at 1920x1440)",
    )
    baseline_m: float = Field(
        0.12,
        gt=0.0,
        description="stereo baseline, m (seed 000 does not state it; a typical AUV rig value)",
    )
    pixel_stride: int = Field(
        4,
        ge=1,
        description="cast one ray every n-th pixel in u and v, standing in for the voxel-grid "
        "downsampling of seed 000 (gives 20-40k points at 1.5 m like the real clouds)",
    )
    disparity_noise_px: float = Field(
        0.15, ge=0.0, description="disparity noise sigma, pixels (sub-pixel block matching)"
    )
    disparity_step_px: float = Field(
        0.0625, ge=0.0, description="disparity quantisation, pixels (1/16 as OpenCV SGBM)"
    )
    min_range_m: float = Field(0.4, gt=0.0, description="closest matched depth, m")
    max_range_m: float = Field(
        3.5, gt=0.0, description="farthest matched depth, m (light and texture fade beyond)"
    )
    low_texture_failure: float = Field(
        0.35,
        ge=0.0,
        le=1.0,
        description="fraction of a uniform surface (pipes, valves) where matching fails, in blobs",
    )
    failure_blob_m: float = Field(
        0.06, gt=0.0, description="size of the matching-failure blobs on surfaces, m"
    )
    light_position_m: tuple[float, float, float] = Field(
        (0.0, -0.35, 0.05),
        description="vehicle lamp in the left-camera optical frame, m; points in its shadow are "
        "too dark to match",
    )
    exposure: float = Field(
        0.2, gt=0.0, description="camera exposure gain (after white balance) of the cloud colours"
    )
    min_points: int = Field(
        500, ge=0, description="fewer valid points than this: no cloud is published (no seabed)"
    )


SonarModel = Literal["gemini_720is", "oculus_m750d_1200khz", "oculus_m750d_750khz"]


class SonarConfig(_Section):
    """Forward-looking multibeam imaging sonar (seeds 001 and 004)."""

    enabled: bool = Field(True, description="simulate the forward-looking sonar")
    model: SonarModel = Field(
        "gemini_720is",
        description="fan geometry: gemini_720is 512 beams 130x20 deg (seed 004), "
        "oculus_m750d_750khz 512 beams 130x20 deg, oculus_m750d_1200khz 512 beams 70x12 deg "
        "(seed 001; datasheet)",
    )
    rate_hz: float = Field(5.0, gt=0.0, description="ping rate, Hz")
    min_range_m: float = Field(0.1, ge=0.0, description="first range bin, m")
    max_range_m: float = Field(10.0, gt=0.0, description="last range bin, m")
    range_resolution_m: float = Field(0.02, gt=0.0, description="range bin size, m")
    elevation_rays: int = Field(
        24, ge=2, description="rays sampled across the vertical aperture per beam"
    )
    beam_stride: int = Field(
        2, ge=1, description="ray-cast every n-th beam and share its returns with its neighbours"
    )
    side_lobe_db: float = Field(
        -13.3, le=0.0, description="first side-lobe level of the receive array, dB (uniform array)"
    )
    speckle_looks: float = Field(
        1.0, gt=0.0, description="speckle: gamma intensity of this many looks (1 = Rayleigh)"
    )
    noise_floor: float = Field(
        0.02, ge=0.0, description="additive noise at 1 m, fraction of full scale"
    )
    noise_growth_per_m: float = Field(
        0.12, ge=0.0, description="relative noise growth per metre of range (TVG amplification)"
    )
    tvg_residual_db_per_m: float = Field(
        -0.6, description="uncompensated gain slope of the TVG, dB/m (darker far field)"
    )
    gain: float = Field(40.0, gt=0.0, description="linear gain before the 8-bit log compression")


class LidarConfig(_Section):
    """Velodyne VLP-16 (seed 002, Table 3) in the in-pipe world."""

    enabled: bool = Field(True, description="simulate the LiDAR")
    rate_hz: float = Field(10.0, gt=0.0, description="rotation rate, Hz (VLP-16: 5-20 Hz)")
    rings: int = Field(16, ge=1, description="laser channels (VLP-16: 16)")
    vertical_fov_rad: tuple[float, float] = Field(
        (-0.2617993877991494, 0.2617993877991494),
        description="lowest and highest ring elevation, rad (VLP-16: -15 to +15 deg)",
    )
    azimuth_resolution_rad: float = Field(
        0.003490658503988659, gt=0.0, description="azimuth step, rad (0.2 deg at 10 Hz)"
    )
    range_noise_m: float = Field(
        0.015, ge=0.0, description="range noise sigma, m (VLP-16 accuracy +-3 cm typical = 2 sigma)"
    )
    min_range_m: float = Field(0.1, ge=0.0, description="closest return, m")
    max_range_m: float = Field(100.0, gt=0.0, description="farthest return, m (VLP-16: 100 m)")
    dropout: float = Field(
        0.02, ge=0.0, le=1.0, description="fraction of returns lost (wet or dark walls)"
    )


class CameraConfig(_Section):
    """Forward monocular camera of the net inspection (seed 003), with an underwater look."""

    enabled: bool = Field(True, description="simulate the camera")
    rate_hz: float = Field(1.0, gt=0.0, description="frame rate, Hz")
    width_px: int = Field(640, gt=0, description="image width, pixels")
    height_px: int = Field(480, gt=0, description="image height, pixels")
    horizontal_fov_rad: float = Field(
        1.0471975511965976, gt=0.0, lt=3.0, description="horizontal field of view, rad (60 deg)"
    )
    max_range_m: float = Field(
        4.0, gt=0.0, description="the net must be closer than this along the optical axis, m"
    )
    lamp_position_m: tuple[float, float, float] = Field(
        (0.0, -0.2, 0.0), description="vehicle lamp in the camera optical frame, m (above the lens)"
    )
    daylight_irradiance: float = Field(
        0.4,
        ge=0.0,
        description="daylight from above on a level surface at the net's depth, relative to the "
        "lamp's irradiance 1.5 m ahead on its axis (the net pens are shallow: a daylit seabed "
        "behind the dark twine, as seed 003's light background)",
    )
    blur_px: float = Field(0.8, ge=0.0, description="optical blur sigma, pixels")
    vignetting: float = Field(
        0.45, ge=0.0, le=1.0, description="light fall-off at the image corners (uneven lighting)"
    )
    pixel_noise: float = Field(0.02, ge=0.0, description="sensor noise sigma, fraction of scale")


class WorldMeshConfig(_Section):
    """How the ground-truth layout is turned into meshes (the layout itself, net cell size,
    twine, deformation, sewer ovality and joint spacing, is ``sim.world``)."""

    pipe_segments: int = Field(24, ge=6, description="facets around a pipe's circumference")
    seabed_cell_m: float = Field(0.1, gt=0.0, description="seabed height-field grid step, m")
    seabed_margin_m: float = Field(
        12.0, ge=0.0, description="seabed extent beyond the layout's bounding box, m"
    )
    sewer_wall_m: float = Field(
        0.064, gt=0.0, description="sewer wall thickness, m (18 inch RCP, ASTM C76 wall B: 2.5 in)"
    )
    sewer_joint_gap_m: float = Field(0.02, gt=0.0, description="width of a section joint, m")
    sewer_joint_depth_m: float = Field(
        0.012, ge=0.0, description="radial depth of an open joint, m"
    )
    sewer_facets: int = Field(96, ge=12, description="facets around the sewer circumference")
    sewer_ring_step_m: float = Field(0.02, gt=0.0, description="sewer mesh ring spacing, m")


class SensorsConfig(_Section):
    """Which simulated sensors run, and their models."""

    enabled: bool = Field(
        True, description="simulate sensor data (off: navigation and oracle only)"
    )
    raycast_threads: int = Field(
        1, ge=0, description="Embree threads per ray batch (0 = all cores)"
    )
    workers: int = Field(
        2,
        ge=0,
        description="processes rendering sensor frames in parallel with the recording "
        "(0 or 1: render in the simulating process; the output is the same)",
    )
    labels: bool = Field(True, description="publish per-frame labels under /sim/labels")
    water: WaterOpticsConfig = Field(WaterOpticsConfig(), description="water optics")
    world: WorldMeshConfig = Field(WorldMeshConfig(), description="world meshes")
    stereo: StereoConfig = Field(StereoConfig(), description="downward stereo point cloud")
    sonar: SonarConfig = Field(SonarConfig(), description="forward-looking imaging sonar")
    lidar: LidarConfig = Field(LidarConfig(), description="in-pipe LiDAR")
    camera: CameraConfig = Field(CameraConfig(), description="net inspection camera")
