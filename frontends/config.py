"""Configuration of the per-sensor frontends (section ``frontends``)."""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field


class StereoConfig(BaseModel):
    """Stereo / point-cloud frontend (seed 000): segmentation, then the Information Extraction
    Algorithm (IEA). IEA defaults are the values of the seed authors' public code."""

    model_config = ConfigDict(extra="forbid", validate_assignment=True)

    enabled: bool = Field(True, description="run this frontend when its topic is present")
    segmentation: Literal["geometric", "learned", "both"] = Field(
        "both",
        description="geometric: no-training cylinder fitting on points + normals; learned: the "
        "EdgeConv network (frontends/models/stereo_edgeconv.pt); both: the network's pipes "
        "and valves kept where the geometry confirms them, the geometric segmentation where "
        "it confirms no pipe",
    )
    model_path: str = Field(
        "", description="EdgeConv weights (.pt); empty: the shipped frontends/models file"
    )
    learned_points: int = Field(
        4096, ge=256, description="points the network sees (a seeded subsample of the cloud)"
    )
    learned_knn: int = Field(16, ge=4, description="neighbours of a point in the EdgeConv graph")
    # Noise model of the rig (seed 000: Manta G283 pair, images decimated to 960x720).
    focal_px: float = Field(752.75, gt=0.0, description="focal length at 960x720, pixels")
    baseline_m: float = Field(
        0.12, gt=0.0, description="stereo baseline, m (not stated by seed 000; a typical AUV rig)"
    )
    disparity_noise_px: float = Field(
        0.25, gt=0.0,
        description="disparity noise sigma, pixels: range sigma_z = z^2 sigma_d / (f b)",
    )
    pixel_noise_px: float = Field(
        0.5, gt=0.0, description="image-plane noise sigma, pixels: lateral sigma = z sigma_u / f"
    )
    max_range_m: float = Field(4.0, gt=0.0, description="points farther than this are dropped, m")
    # Geometric segmentation.
    seg_voxel_m: float = Field(0.012, gt=0.0, description="voxel of the cylinder search, m")
    normal_knn: int = Field(12, ge=5, description="neighbours of the PCA normals")
    pipe_radius_range_m: tuple[float, float] = Field(
        (0.02, 0.125),
        description="radii of pipes to look for, m (4 to 25 cm outer diameter: pool PVC to the "
        "219 mm pipelines of the sonar seeds)",
    )
    shell_tolerance_m: float = Field(
        0.008, gt=0.0,
        description="cylinder shell half-width on top of two stereo noise sigmas along the radial "
        "direction (range along the viewing ray, image plane across it), m",
    )
    min_pipe_length_m: float = Field(0.2, gt=0.0, description="shortest accepted pipe run, m")
    min_length_diameters: float = Field(
        2.5, gt=0.0,
        description="shortest accepted pipe run in diameters (a short cylinder is any bump)",
    )
    max_gap_m: float = Field(
        0.06, gt=0.0, description="largest gap along one run (matching holes, occlusions), m"
    )
    min_arc_deg: float = Field(
        50.0, gt=0.0, le=180.0, description="narrowest visible arc of a pipe around its axis, deg"
    )
    max_inside_fraction: float = Field(
        0.3, ge=0.0,
        description="points inside the sensor-facing half of the bore allowed, as a fraction of "
        "the shell points (stereo smears the silhouette into the bore)",
    )
    min_bin_support: float = Field(
        0.7, gt=0.0, le=1.0,
        description="fraction of 2-diameter bins along a run that must hold shell points",
    )
    use_colour_hypotheses: bool = Field(
        True,
        description="also seed cylinder hypotheses from regions of unusual colour (acceptance "
        "stays geometric)",
    )
    colour_sigma: float = Field(
        4.0, gt=0.0, description="chromaticity distance from the frame's own, robust sigmas"
    )
    colour_support: float = Field(
        0.5, gt=0.0, le=1.0,
        description="a cylinder whose shell is this much unusual colour is colour-supported; "
        "one that is not must also pass the clean-cylinder tests (residual, normals)",
    )
    max_normal_error_deg: float = Field(
        15.0, gt=0.0,
        description="clean-cylinder test: median angle between normals and the radial direction "
        "at disparity_noise_px (in proportion to a noisier frame's measured noise), deg",
    )
    noise_min_depth_m: float = Field(
        1.5, gt=0.0,
        description="a frame's disparity noise is measured on its points beyond this depth, where "
        "it outweighs the seabed's relief, m",
    )
    noise_min_triples: int = Field(
        500, ge=1,
        description="fewest row triples (three successive, equally spaced pixels of an image row) "
        "a measured disparity noise needs; with fewer the frame keeps disparity_noise_px",
    )
    raised_cell_m: float = Field(
        0.05, gt=0.0, description="grid cell of the ground-depth map for raised regions, m"
    )
    raised_window_cells: int = Field(
        15, ge=3,
        description="median window of the ground depth, cells (0.75 m: over three diameters "
        "of the largest pipe, so a pipe never fills it)",
    )
    raised_seeds: int = Field(
        4, ge=0, description="largest raised regions where cylinder hypotheses are drawn, per frame"
    )
    pair_hypotheses: int = Field(
        300, ge=0, description="point + normal pair samples of cylinder hypotheses per frame"
    )
    refine_hypotheses: int = Field(
        8, ge=1, description="best-supported pair hypotheses refined and tested per frame"
    )
    patch_seeds: int = Field(
        4, ge=1,
        description="local patches (2.5 largest pipe radii across) of a pipe-coloured region or a "
        "network pipe instance fitted as cylinders of their own",
    )
    max_side_height: float = Field(
        0.0,
        description="median height of the surface beside a pipe (1.3-2.5 radii off its axis, "
        "towards the sensor), in radii, above which the cylinder is a bulge of a larger surface",
    )
    max_pipes: int = Field(8, ge=1, description="most pipe cylinders accepted per frame")
    seed: int = Field(0, description="seed of the hypothesis sampling")
    valve_reach_radii: float = Field(
        4.0, gt=1.0,
        description="valve candidates lie within this many pipe radii of an accepted pipe axis",
    )
    valve_min_height_radii: float = Field(
        1.8, gt=1.0,
        description="a valve reaches this many pipe radii above the axis (stem and handle; "
        "elbow and tee sockets reach 1.24)",
    )
    max_valve_extent_m: float = Field(
        0.6, gt=0.0, description="largest extent of one valve cluster, m"
    )
    fitting_radii: float = Field(
        1.3, gt=1.0,
        description="elbow and tee sockets (pipe in seed 000's labels) reach this many pipe radii "
        "from the axis and as far past a run's end (simulated sockets: 1.24)",
    )
    # Information Extraction Algorithm (seed 000 code defaults).
    grow_radius_m: float = Field(0.04, gt=0.0, description="instance region-growing radius, m")
    min_pipe_points: int = Field(50, ge=1, description="smallest pipe instance, points")
    min_valve_points: int = Field(30, ge=1, description="smallest valve instance, points")
    steal_radius_m: float = Field(
        0.1, gt=0.0, description="a valve takes the pipe points this close to its centre, m"
    )
    valve_yaw_steps: int = Field(32, ge=1, description="yaw starts of the valve registration")
    valve_icp_threshold_m: float = Field(
        0.015, gt=0.0,
        description="ICP correspondence distance for a valve on a 6 cm pipe (seed 000), m; "
        "scales with the pipe diameter",
    )
    valve_min_fitness: float = Field(
        0.4, ge=0.0, le=1.0, description="valves registering worse than this are dropped"
    )
    default_pipe_diameter_m: float = Field(
        0.06, gt=0.0, description="diameter assumed for a valve with no pipe near it, m"
    )
    skeleton_voxel_m: float = Field(0.008, gt=0.0, description="pipe skeleton voxel, m")
    closing_size: int = Field(6, ge=1, description="morphological closing, voxels square")
    opening_size: int = Field(2, ge=1, description="morphological opening, voxels square")
    min_chain_voxels: int = Field(8, ge=2, description="shortest skeleton chain kept, voxels")
    elbow_lookahead: int = Field(10, ge=1, description="chain points either side for the bend")
    elbow_angle_deg: float = Field(60.0, gt=0.0, description="bend above this is an elbow, deg")
    union_distance_m: float = Field(
        0.15, gt=0.0, description="chains with ends this close (and parallel) are one pipe, m"
    )
    union_angle_deg: float = Field(
        15.0, gt=0.0, description="chains this parallel (and close) are one pipe, deg"
    )
    grip_fraction: float = Field(
        0.5, ge=0.0, le=1.0, description="grip point at this fraction of each run's length"
    )
    valve_pipe_search_m: float = Field(
        0.2, gt=0.0, description="pipes this close to a valve centre refine its direction; "
        "in the both segmentation, a network valve cluster this close to a confirmed pipe can "
        "stay a valve, m",
    )
    axis_sample_spacing_m: float = Field(
        0.05, gt=0.0, description="spacing of the axis samples of a PipeObservation, m"
    )
    # Valve bodies the segmentation missed or made up (this project's, not in seed 000).
    bulge_min_flank_ratio: float = Field(
        0.08, gt=0.0,
        description="a run's stretch is a valve body the segmentation missed when its points on "
        "the body's flanks (both sides, or one side and the stem over the axis) are each at "
        "least this fraction of those on the pipe's top (and four times their typical fraction "
        "along the run), ratio",
    )
    bulge_min_top_points: int = Field(
        15, ge=1,
        description="points on the pipe's top over a body's length (two diameters) for a "
        "stretch to be searched for a missed valve body, points",
    )
    plain_pipe_min_top_points: int = Field(
        50, ge=1,
        description="a registered valve with a body flank empty of points is dropped when the "
        "pipe's top there (a body's length) holds at least this many points, points",
    )


class SonarConfig(BaseModel):
    """Forward-looking sonar frontend (seeds 001 and 004)."""

    model_config = ConfigDict(extra="forbid", validate_assignment=True)

    enabled: bool = Field(True, description="run this frontend when its topic is present")
    # Learned by default: in sonar-only SLAM it finds pipes in 0.82 of the pipe pings against
    # the classical detector's 0.36 (seeds 11 and 4: ATE 0.065 / 0.110 m against 0.092 / 0.240
    # m, DR 0.248 / 0.262 m), at about five times the CPU a ping.
    detector: Literal["classical", "learned"] = Field(
        "learned",
        description="classical: seed 004 (seabed band, threshold, outlier removal, RANSAC); "
        "learned: seed 001 (Wiener deconvolution, U-Net, skeleton, principal curve)",
    )
    # Polar sensor_msgs/Image input (rows = range bins, columns = beams from port to starboard).
    image_fov_rad: float = Field(
        2.2689280275926285,
        gt=0.0,
        description="horizontal aperture of a polar Image, rad (130 deg)",
    )
    image_range_m: tuple[float, float] = Field(
        (0.1, 10.0), description="first and last range-bin centre of a polar Image, m"
    )
    image_elevation_aperture_rad: float = Field(
        0.3490658503988659, gt=0.0, description="vertical aperture of a polar Image, rad (20 deg)"
    )
    # Flat-seabed geometry.
    altitude_m: float = Field(
        2.0, gt=0.0, description="base_link altitude over the seabed when no DVL value is given, m"
    )
    # The DVL measures the altitude under the vehicle; the sonar sees the seabed 2-6 m ahead.
    # Over the simulated pipe field (relief std 0.12 m, 9 m wavelength) the height difference
    # between the two is 0.14-0.18 m RMS, and sonar pipe axes sat 0.35-0.39 m off the stereo
    # ones in the default mission: 0.1 m made the sonar overconfident (its pipe runs did not
    # merge with the stereo ones: 13 duplicated runs against 4 at 0.25 m, ATE 0.073 vs 0.047 m).
    altitude_sigma_m: float = Field(
        0.25,
        gt=0.0,
        description="altitude uncertainty of the sonar's footprint: DVL noise plus the seabed "
        "relief between the vehicle's nadir and the fan, m",
    )
    azimuth_sigma_rad: float = Field(
        0.0087, gt=0.0, description="bearing noise of one return, rad (0.5 deg beam width)"
    )
    pipe_diameter_m: float = Field(
        0.219, gt=0.0, description="nominal pipe diameter for the target width, m (seed 004)"
    )
    # Classical detector (seed 004).
    savgol_window_bins: int = Field(
        31, ge=5, description="Savitzky-Golay window (order 2) over the per-bin std, range bins"
    )
    band_threshold: float = Field(
        0.25, gt=0.0, lt=1.0,
        description="seabed band: smoothed per-bin std above this fraction of its peak",
    )
    despeckle_kernel: tuple[int, int] = Field(
        (3, 7), description="mean filter before the threshold, range bins x beams"
    )
    intensity_threshold: float = Field(
        0.2, ge=0.0, lt=1.0, description="returns must exceed this fraction of full scale"
    )
    threshold_sigmas: float = Field(
        4.0,
        gt=0.0,
        description="returns must also exceed their local background by this many robust "
        "standard deviations (1.4826 MAD, after the despeckle filter)",
    )
    background_cell_m: float = Field(
        0.16,
        gt=0.0,
        description="local background: median over 5 x 5 cells of about this size (range; "
        "the same number of beams), m",
    )
    max_candidates: int = Field(
        1200, ge=100, description="at most this many returns (an even subsample) enter the filters"
    )
    sor_neighbours: int = Field(6, ge=1, description="statistical outlier removal: neighbours k")
    sor_std_ratio: float = Field(
        2.0, gt=0.0, description="statistical outlier removal: mean + ratio * std of k-NN distance"
    )
    ror_radius_m: float = Field(0.15, gt=0.0, description="radius outlier removal: radius, m")
    ror_min_neighbours: int = Field(
        5, ge=1, description="radius outlier removal: neighbours needed within the radius"
    )
    ransac_iterations: int = Field(96, ge=1, description="RANSAC line hypotheses per segment")
    min_support_gemini: int = Field(
        600, ge=1,
        description="RANSAC minimum inliers at Gemini 720is resolution (8 mm bins, 0.25 deg beams, "
        "seed 004), scaled by the ratio of pixel sizes to the fan's",
    )
    min_length_m: float = Field(1.0, gt=0.0, description="shortest accepted pipe segment, m")
    max_gap_m: float = Field(
        0.4, gt=0.0, description="largest gap between inliers along one segment, m"
    )
    edge_guard_m: float = Field(
        0.5,
        gt=0.0,
        description="returns this close in range to the seabed's leading edge (in their beam) "
        "are on the edge, m",
    )
    max_front_share: float = Field(
        0.5,
        ge=0.0,
        le=1.0,
        description="a segment with more of its returns on the seabed's leading edge is the "
        "edge's bright first return, not a pipe",
    )
    max_residual_ratio: float = Field(
        0.45,
        gt=0.0,
        description="a segment's RMS distance to its line must stay under this fraction of the "
        "RANSAC half width (returns spread evenly over the corridor give 0.58: clutter; pipe "
        "echoes gather along the axis, 0.2-0.35 in simulated pings)",
    )
    shadow_min_depth: float = Field(
        0.25,
        description="a segment's acoustic shadow must be at least this deep: (seabed - shadow) "
        "/ (seabed - water) in intensity, medians over its beams (simulated pipes: 0.3-0.7; a "
        "net panel's lower edge or the seabed's first return: -0.2-0.2)",
    )
    shadow_min_contrast: float = Field(
        0.03,
        ge=0.0,
        description="the shadow test applies only where the seabed stands this far above the "
        "water level, fraction of full scale (a dimmer seabed shows no shadow)",
    )
    max_segments: int = Field(2, ge=1, description="pipe segments per image (2: one branch)")
    sample_spacing_m: float = Field(0.25, gt=0.0, description="axis sample spacing, m")
    end_margin_m: float = Field(
        0.5,
        gt=0.0,
        description="a segment end is a real end when the axis continued this far would still "
        "be imaged (seabed band, beams, vertical aperture), m",
    )
    random_seed: int = Field(0, description="seed of the RANSAC sampling")
    # Learned detector (seed 001).
    model_path: str = Field(
        "", description="U-Net weights (.pt); empty: the shipped frontends/models/sonar_unet.pt"
    )
    wiener_noise_ratio: float = Field(
        0.05, gt=0.0, description="Wiener deconvolution noise-to-signal power ratio"
    )
    psf_beam_width_rad: float = Field(
        0.017453292519943295,
        gt=0.0,
        description="receive beam width (first null of the sinc^2 pattern), rad (1 deg, Gemini "
        "720is)",
    )
    side_lobe_db: float = Field(
        -13.3, le=0.0, description="first side-lobe level of the receive beam pattern, dB"
    )
    network_size: int = Field(
        512, ge=64, description="the U-Net input is the fan resized to this many pixels square"
    )
    mask_threshold: float = Field(0.5, gt=0.0, lt=1.0, description="U-Net pipe probability cut")
    min_mask_pixels: int = Field(
        40, ge=1, description="smallest pipe component kept, pixels at network_size"
    )
    max_fit_rms_m: float = Field(
        0.06,
        gt=0.0,
        description="a component whose second-order fit leaves a larger RMS residual is cut at "
        "its corner (elbow, tee) into pieces, m",
    )


class RunnerConfig(BaseModel):
    """How ``--frontends sensors`` runs the frontends over a mission (frontends/runner.py)."""

    model_config = ConfigDict(extra="forbid", validate_assignment=True)

    workers: int = Field(
        2,
        ge=0,
        description="worker processes running the frontends in parallel, one thread each (0: "
        "in the calling process, with its threads)",
    )
    frames_ahead_per_worker: int = Field(
        4,
        ge=1,
        description="sensor frames handed to the workers ahead of the one the backend waits "
        "for, per worker (bounds memory)",
    )


class FrontendsConfig(BaseModel):
    """All frontends."""

    model_config = ConfigDict(extra="forbid", validate_assignment=True)

    stereo: StereoConfig = Field(StereoConfig(), description="stereo point clouds")
    sonar: SonarConfig = Field(SonarConfig(), description="forward-looking sonar images")
    runner: RunnerConfig = Field(
        RunnerConfig(), description="running the frontends over a mission (--frontends sensors)"
    )
