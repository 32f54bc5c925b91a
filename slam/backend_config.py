"""Configuration of the backend: keyframes, factors, association, iSAM2 (section ``backend``)."""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field

_STRICT = ConfigDict(extra="forbid", validate_assignment=True)


class KeyframeConfig(BaseModel):
    """When odometry makes a new keyframe (whichever threshold is crossed first)."""

    model_config = _STRICT

    distance_m: float = Field(
        0.5, gt=0.0, description="translation since the last keyframe, metres"
    )
    angle_rad: float = Field(0.2, gt=0.0, description="rotation since the last keyframe, radians")
    interval_s: float = Field(2.0, gt=0.0, description="time since the last keyframe, seconds")


class DeadReckoningConfig(BaseModel):
    """Noise of dead-reckoning increments when the odometry message carries no usable covariance."""

    model_config = _STRICT

    translation_sigma_per_sqrt_s: float = Field(
        0.02, gt=0.0, description="random-walk density of the translation increment, m/sqrt(s)"
    )
    rotation_sigma_per_sqrt_s: float = Field(
        0.002, gt=0.0, description="random-walk density of the rotation increment, rad/sqrt(s)"
    )
    initial_sigmas: tuple[float, float, float, float, float, float] = Field(
        (0.01, 0.01, 0.01, 0.05, 0.05, 0.05),
        description="prior on the first keyframe: rx ry rz (rad) then x y z (m)",
    )
    absolute_tolerance_s: float = Field(
        0.1,
        gt=0.0,
        description="an absolute measurement attaches to a keyframe this close, seconds",
    )


class FactorsConfig(BaseModel):
    """Factor models and robust kernels."""

    model_config = _STRICT

    robust_kernel: Literal["huber", "cauchy", "none"] = Field(
        "huber", description="robust kernel on landmark factors: huber, cauchy or none"
    )
    robust_k: float = Field(
        1.345, gt=0.0, description="robust kernel threshold, in whitened sigmas"
    )
    use_depth: bool = Field(True, description="add depth (world z) factors at keyframes")
    use_attitude: bool = Field(True, description="add roll/pitch (gravity direction) factors")
    use_position_fixes: bool = Field(True, description="add USBL/GNSS position factors")
    node_on_line_sigma_m: float = Field(
        0.01,
        gt=0.0,
        description="how far a pipe node (elbow, tee, valve, end) may sit off its run's axis, m",
    )
    hole_on_plane_sigma_m: float = Field(
        0.02, gt=0.0, description="how far a net hole may sit off its panel's plane, m"
    )
    run_gauge_sigma_m: float = Field(
        10.0, gt=0.0, description="weak prior fixing a run's free position along its own axis, m"
    )
    run_gauge_sigma_rad: float = Field(
        3.0, gt=0.0, description="weak prior fixing a run's free rotation about its own axis, rad"
    )
    run_prior_sigma_m: float = Field(
        2.0, gt=0.0, description="weak prior on a run's position across its axis, m"
    )
    run_prior_sigma_rad: float = Field(
        0.5, gt=0.0, description="weak prior on a run's axis direction (tilt), rad"
    )
    max_pipe_samples: int = Field(
        8, ge=2, description="a pipe observation's axis is resampled to at most this many samples"
    )


class AssociationConfig(BaseModel):
    """Data association, landmark confirmation (seed 000's unification) and loop-closure checks."""

    model_config = _STRICT

    gate_probability: float = Field(
        0.99,
        gt=0.0,
        lt=1.0,
        description="chi-square gate on the Mahalanobis distance (probability)",
    )
    confirm_count: int = Field(
        2, ge=1, description="keyframes a new landmark must be seen in before it enters the graph"
    )
    confirm_check_every: int = Field(
        5,
        ge=1,
        description="every K keyframes, drop candidates older than K seen fewer than confirm_count",
    )
    search_radius_m: float = Field(
        3.0,
        gt=0.0,
        description="tracks farther than this from an observation are not considered (a bound "
        "on drift between revisits), m",
    )
    track_sigma_floor_m: float = Field(
        0.05,
        gt=0.0,
        description="a track's fused position sigma never drops below this in gating (its "
        "estimate also carries pose errors that fusion does not model), m",
    )
    # Above the flat-seabed sonar's honest vertical sigma (about 0.25-0.3 m: DVL altitude plus
    # relief under the fan), so a sonar-only mission still maps pipes (default mission, sonar
    # only: SLAM/DR ATE 0.54; at 0.25 m no run starts and SLAM is DR); below what a sonar
    # return with its elevation left to the aperture gives.
    run_seed_max_sigma_m: float = Field(
        0.35,
        gt=0.0,
        description="a pipe observation starts a run only if every sample's sigma is below this "
        "(a sonar's elevation left free over its aperture is not), m",
    )
    run_confirm_direction_sigma_rad: float = Field(
        0.05,
        gt=0.0,
        description="a candidate run enters the graph once its direction sigma is below this, rad",
    )
    candidate_timeout_keyframes: int = Field(
        20, ge=1, description="an unconfirmed candidate unseen for this many keyframes is dropped"
    )
    max_pending: int = Field(
        30, ge=1, description="observations a candidate landmark buffers at most (the latest)"
    )
    run_direction_sigma_floor_rad: float = Field(
        0.03, gt=0.0, description="a run's direction sigma never drops below this in gating, rad"
    )
    pipe_max_gap_m: float = Field(
        1.0,
        ge=0.0,
        description="largest gap along the axis between a pipe observation and its run, m",
    )
    pipe_end_gap_m: float = Field(
        0.2,
        ge=0.0,
        description="the same past a run's end where a node was seen or the observation claims "
        "a real end, m",
    )
    pipe_junction_tolerance_m: float = Field(
        0.5,
        ge=0.0,
        description="an observation with a real end at most this far inside a run's end, the "
        "rest past it, meets the run there (a junction) rather than continuing it, m",
    )
    run_merge_overlap_m: float = Field(
        0.3,
        gt=0.0,
        description="two confirmed runs on one line (chi-square gate on their axes) whose seen "
        "extents overlap by at least this are one pipe seen twice and are merged, m",
    )
    loop_gap_keyframes: int = Field(
        30,
        ge=1,
        description="an association to a landmark unseen for this many keyframes closes a loop",
    )
    loop_gate_probability: float = Field(
        0.9999,
        gt=0.0,
        lt=1.0,
        description="wider chi-square gate for loop-closing matches (PCM checks them), probability",
    )
    pcm_window_keyframes: int = Field(
        10,
        ge=1,
        description="loop-closing associations wait this many keyframes for consistent support",
    )
    pcm_min_landmarks: int = Field(
        2,
        ge=1,
        description="distinct landmarks a consistent loop closure needs (or pcm_min_frames)",
    )
    pcm_min_frames: int = Field(
        3,
        ge=1,
        description="keyframes a single-landmark loop closure needs to be seen consistently in",
    )
    pcm_probability: float = Field(
        0.99, gt=0.0, lt=1.0, description="chi-square probability of the pairwise consistency test"
    )
    residual_check_delay: int = Field(
        3, ge=1, description="keyframes after which a new landmark factor's residual is checked"
    )
    residual_probability: float = Field(
        0.9999,
        gt=0.0,
        lt=1.0,
        description="a factor whose whitened residual exceeds this chi-square "
        "quantile is a wrong association and is removed",
    )


class SolverConfig(BaseModel):
    """iSAM2 and the final batch refinement."""

    model_config = _STRICT

    relinearize_threshold: float = Field(
        0.01, gt=0.0, description="iSAM2 relinearisation threshold of keyframe pose rotations, rad"
    )
    relinearize_translation_threshold: float = Field(
        0.05,
        gt=0.0,
        description="iSAM2 relinearisation threshold of keyframe pose translations, m (the "
        "factors are nearly linear in it; a loop closure shifts hundreds of poses by cm)",
    )
    landmark_relinearize_threshold: float = Field(
        0.02, gt=0.0, description="iSAM2 relinearisation threshold of landmarks (m, rad)"
    )
    relinearize_skip: int = Field(
        5, ge=1, description="iSAM2 checks relinearisation every n updates"
    )
    marginals_every: int = Field(
        10, ge=1, description="landmark marginal covariances are refreshed every n keyframes"
    )
    batch_refinement: bool = Field(
        True, description="Levenberg-Marquardt from the iSAM2 estimate at the end"
    )
    batch_max_iterations: int = Field(50, ge=1, description="Levenberg-Marquardt iteration limit")


class BackendConfig(BaseModel):
    """Factor-graph backend settings."""

    model_config = _STRICT

    keyframes: KeyframeConfig = Field(KeyframeConfig(), description="keyframe selection")
    dead_reckoning: DeadReckoningConfig = Field(
        DeadReckoningConfig(), description="odometry noise fallback and the first keyframe's prior"
    )
    factors: FactorsConfig = Field(FactorsConfig(), description="factor models and robust kernels")
    association: AssociationConfig = Field(
        AssociationConfig(), description="gating, confirmation, loop-closure consistency"
    )
    solver: SolverConfig = Field(SolverConfig(), description="iSAM2 and batch refinement")
