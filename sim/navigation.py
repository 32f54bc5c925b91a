"""Navigation sensors and dead reckoning (DR), as a low-cost AUV does it (seed 001's
BlueROV2: RTI SeaPilot DVL, VectorNav VN-100 AHRS, Bar30 depth).

Sensors, at ``config.sim.navigation.rate_hz``:

- DVL: body-frame velocity with a fixed scale error and white noise; during bottom-lock loss
  (fault) there is no velocity and DR coasts on the last one.
- gyro (z): true yaw increment + bias (fixed + random walk) * dt + angle random walk.
- compass: true yaw + fixed bias + hard-iron deviation ``A sin(yaw) + B cos(yaw)`` + a
  Gauss-Markov magnetic disturbance (steel pipes, thrusters) + noise (+ a bias jump, fault).
  The deviation changes sign between opposite survey lines, so its lateral errors add up over
  a lawnmower instead of cancelling, and the disturbance wanders: drift grows with distance
  travelled and is not a rigid rotation that a trajectory alignment would remove.
- roll/pitch (AHRS, gravity-referenced) and depth: near-absolute, white noise.

DR: heading from a complementary filter (gyro short-term, compass with time constant tau),
roll/pitch from the AHRS, body velocity rotated into the world and integrated (trapezoid) in
x and y, z from the depth sensor. It starts at the true start position with the compass heading.

Published (topics from ``mission.topics``):

- ``odometry`` (``nav_msgs/msg/Odometry``, frame ``odom`` = ``map`` at the start, child
  ``base_link``): ``pose`` is the DR pose with its growing covariance (ROS order x y z roll
  pitch yaw, in ``odom``), propagated EKF-style over (x, y, yaw) with z, roll and pitch
  absolute. ``twist`` is the mean body velocity over the step since the previous message
  (ROS order vx vy vz wx wy wz, in ``base_link``) and ``twist.covariance`` is its covariance:
  **the relative pose covariance between consecutive DR messages k-1 -> k, in the body frame
  at k-1, is ``twist.covariance * dt**2``** (dt the stamp difference; translation block first,
  reorder to GTSAM's rotation-first for a BetweenFactorPose3).
- ``ground_truth`` (``nav_msgs/msg/Odometry``, frame ``map``): the true pose, zero covariance.
- ``imu`` (``sensor_msgs/msg/Imu``): AHRS orientation (roll, pitch, fused heading) with its
  covariance, gyro rates with covariance, no acceleration (covariance[0] = -1, REP 145).
- ``depth`` (``geometry_msgs/msg/PoseWithCovarianceStamped``, frame ``map``): ``position.z`` is the
  measured z of ``base_link``; its variance is ``covariance[14]``; every other diagonal entry is
  1e6 (unmeasured).
- ``altitude`` (``sensor_msgs/msg/Range``, frame ``base_link``): the DVL's bottom-track altitude
  of ``base_link`` over the seabed relief (rocks and pipes aside: the four beams' footprints are
  metres apart), ``+inf`` while bottom lock is lost (REP 117: no return).
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from eval.trajectory import NS_PER_S, Trajectory
from sim.config import FaultsConfig, NavigationConfig
from sim.faults import dvl_lock_mask, heading_bias_offsets
from sim.layout import Seabed
from sim.vehicle import GroundTruth
from slam.config import TopicsConfig
from slam.mission import header, typestore

UNMEASURED_VARIANCE = 1e6
DVL_MAX_RANGE_M = 50.0  # bottom-track range of a 1 MHz DVL (Range.max_range)


@dataclass(frozen=True)
class Navigation:
    """Simulated navigation: measurements and the DR solution at the navigation stamps."""

    stamps_ns: np.ndarray  # (N,)
    truth: Trajectory  # ground truth at the stamps
    dead_reckoning: Trajectory
    pose_covariances: np.ndarray  # (N, 6, 6) ROS order x y z roll pitch yaw, odom frame
    twist_body: np.ndarray  # (N, 6) mean body velocity and rate over the step ending at k
    truth_twist: np.ndarray  # (N, 6) true body velocity and rate
    twist_covariances: np.ndarray  # (N, 6, 6) ROS order, base_link
    imu_rates: np.ndarray  # (N, 3) measured body rates, rad/s
    imu_rate_variances: np.ndarray  # (3,) rad^2/s^2
    attitude_variances: np.ndarray  # (3,) roll, pitch, heading, rad^2
    depths_m: np.ndarray  # (N,) measured z of base_link
    depth_variance: float
    dvl_locked: np.ndarray  # (N,) bool
    altitudes_m: np.ndarray | None = None  # (N,) DVL altitude, inf without bottom lock

    def final_error_percent_of_distance(self) -> float:
        """DR final position error as a percentage of the true distance travelled."""
        error = np.linalg.norm(self.dead_reckoning.positions[-1] - self.truth.positions[-1])
        return 100.0 * float(error) / max(self.truth.path_length_m(), 1e-9)


def _wrap(angle: np.ndarray | float) -> np.ndarray | float:
    return (np.asarray(angle) + math.pi) % (2 * math.pi) - math.pi


def simulate_navigation(
    cfg: NavigationConfig, faults: FaultsConfig, truth: GroundTruth, rng: np.random.Generator
) -> Navigation:
    """Navigation measurements along ``truth`` and the DR solution fused from them."""
    dt = 1.0 / cfg.rate_hz
    step_ns = round(NS_PER_S / cfg.rate_hz)
    stamps = np.arange(truth.start_ns, truth.end_ns + 1, step_ns, dtype=np.int64)
    count = stamps.size
    poses = truth.poses_at(stamps)
    seconds = (stamps - stamps[0]) / NS_PER_S
    yaw_pitch_roll = Rotation.from_matrix(poses[:, :3, :3]).as_euler("ZYX")
    yaw_true = np.unwrap(yaw_pitch_roll[:, 0])
    velocity_body = np.einsum("nji,nj->ni", poses[:, :3, :3], truth.velocities_at(stamps))

    # Sensors.
    locked = dvl_lock_mask(faults.dvl_dropout, seconds)
    dvl = (1.0 + cfg.dvl_scale_error) * velocity_body + rng.normal(
        0.0, cfg.dvl_noise_m_s, (count, 3)
    )
    bias = cfg.gyro_bias_rad_s + np.cumsum(
        rng.normal(0.0, cfg.gyro_bias_walk_rad_s2 * math.sqrt(dt), count)
    )
    gyro_increment = np.diff(yaw_true, prepend=yaw_true[0]) + bias * dt
    gyro_increment += rng.normal(0.0, cfg.gyro_arw_rad_s_rthz * math.sqrt(dt), count)
    deviation_a, deviation_b = cfg.heading_deviation_rad
    compass = (
        _gauss_markov(rng, count, cfg.heading_disturbance_rad, cfg.heading_disturbance_time_s, dt)
        + yaw_true
        + cfg.heading_bias_rad
        + deviation_a * np.sin(yaw_true)
        + deviation_b * np.cos(yaw_true)
        + heading_bias_offsets(faults.heading_jump, seconds)
        + rng.normal(0.0, cfg.heading_noise_rad, count)
    )
    roll_measured = yaw_pitch_roll[:, 2] + rng.normal(0.0, cfg.attitude_noise_rad, count)
    pitch_measured = yaw_pitch_roll[:, 1] + rng.normal(0.0, cfg.attitude_noise_rad, count)
    depths = poses[:, 2, 3] + rng.normal(0.0, cfg.depth_noise_m, count)

    # Fusion.
    alpha = dt / cfg.heading_time_constant_s
    heading = np.empty(count)
    heading[0] = compass[0]
    for k in range(1, count):
        predicted = heading[k - 1] + gyro_increment[k]
        heading[k] = predicted + alpha * float(_wrap(compass[k] - predicted))
    rotations = Rotation.from_euler(
        "ZYX", np.column_stack([heading, pitch_measured, roll_measured])
    )
    velocity_used = dvl.copy()
    for k in np.flatnonzero(~locked):
        # Bottom lock lost: coast on the last velocity (zero if the mission starts unlocked).
        velocity_used[k] = velocity_used[k - 1] if k > 0 else 0.0
    velocity_world = rotations.apply(velocity_used)
    steps = 0.5 * (velocity_world[1:] + velocity_world[:-1]) * dt
    positions = np.empty((count, 3))
    positions[0, :2] = poses[0, :2, 3]
    positions[1:, :2] = poses[0, :2, 3] + np.cumsum(steps[:, :2], axis=0)
    positions[:, 2] = depths
    dr_poses = np.tile(np.eye(4), (count, 1, 1))
    dr_poses[:, :3, :3] = rotations.as_matrix()
    dr_poses[:, :3, 3] = positions

    # Uncertainty.
    speed_variance = np.where(
        locked[:, None],
        cfg.dvl_noise_m_s**2 + (cfg.dvl_scale_sigma * velocity_used) ** 2,
        cfg.dropout_noise_m_s**2,
    )
    yaw_step_variance = (
        (cfg.gyro_arw_rad_s_rthz**2) * dt
        + (cfg.gyro_bias_rad_s * dt) ** 2
        + alpha**2 * (cfg.heading_noise_rad**2 + cfg.heading_sigma_rad**2)
    )
    pose_cov = _propagate(
        cfg, rotations.as_matrix(), speed_variance, steps, alpha, yaw_step_variance, dt
    )
    twist_cov = np.zeros((count, 6, 6))
    twist_cov[:, 0:3, 0:3] = speed_variance[:, :, None] * np.eye(3)
    # z, roll and pitch are absolute readings: a step differences two independent readings.
    twist_cov[:, 2, 2] += 2.0 * cfg.depth_noise_m**2 / dt**2
    twist_cov[:, 3, 3] = twist_cov[:, 4, 4] = 2.0 * cfg.attitude_noise_rad**2 / dt**2
    twist_cov[:, 5, 5] = yaw_step_variance / dt**2
    twist = np.zeros((count, 6))
    relative = np.linalg.inv(dr_poses[:-1]) @ dr_poses[1:]
    twist[1:, :3] = relative[:, :3, 3] / dt
    twist[1:, 3:] = Rotation.from_matrix(relative[:, :3, :3]).as_rotvec() / dt
    rates = _body_rates(poses[:, :3, :3], dt)
    truth_twist = np.column_stack([velocity_body, rates])
    rates = rates.copy()
    rates[:, 2] = gyro_increment / dt
    rate_noise = cfg.gyro_arw_rad_s_rthz * math.sqrt(cfg.rate_hz)
    rates[:, :2] += rng.normal(0.0, rate_noise, (count, 2))
    return Navigation(
        stamps_ns=stamps,
        truth=Trajectory(stamps, poses),
        dead_reckoning=Trajectory(stamps, dr_poses),
        pose_covariances=pose_cov,
        twist_body=twist,
        truth_twist=truth_twist,
        twist_covariances=twist_cov,
        imu_rates=rates,
        imu_rate_variances=np.full(3, rate_noise**2),
        attitude_variances=np.array(
            [cfg.attitude_noise_rad**2, cfg.attitude_noise_rad**2, cfg.heading_sigma_rad**2]
        ),
        depths_m=depths,
        depth_variance=cfg.depth_noise_m**2,
        dvl_locked=locked,
    )


def with_altitudes(
    nav: Navigation, cfg: NavigationConfig, seabed: Seabed, rng: np.random.Generator
) -> Navigation:
    """``nav`` with the DVL altitudes over ``seabed`` (drawn from their own ``rng``, so adding
    them leaves every other navigation draw of a seed as it was)."""
    positions = nav.truth.positions
    altitudes = positions[:, 2] - seabed.height(positions[:, 0], positions[:, 1])
    altitudes = altitudes + rng.normal(0.0, cfg.altitude_noise_m, altitudes.size)
    return replace(nav, altitudes_m=np.where(nav.dvl_locked, altitudes, np.inf))


def _gauss_markov(
    rng: np.random.Generator, count: int, sigma: float, time_s: float, dt: float
) -> np.ndarray:
    """A stationary first-order Gauss-Markov sequence (standard deviation ``sigma``)."""
    decay = math.exp(-dt / time_s)
    drive = sigma * math.sqrt(1.0 - decay**2) * rng.standard_normal(count)
    values = np.empty(count)
    values[0] = sigma * rng.standard_normal()
    for k in range(1, count):
        values[k] = decay * values[k - 1] + drive[k]
    return values


def _body_rates(world_R_body: np.ndarray, dt: float) -> np.ndarray:
    rates = np.zeros((world_R_body.shape[0], 3))
    relative = np.einsum("nji,njk->nik", world_R_body[:-1], world_R_body[1:])
    rates[1:] = Rotation.from_matrix(relative).as_rotvec() / dt
    return rates


def _propagate(
    cfg: NavigationConfig,
    world_R_body: np.ndarray,
    speed_variance: np.ndarray,
    steps: np.ndarray,
    alpha: float,
    yaw_step_variance: float,
    dt: float,
) -> np.ndarray:
    """Pose covariance of DR: an EKF propagation over (x, y, yaw); the heading error is
    bias-dominated, so its variance relaxes to heading_sigma**2 rather than averaging away."""
    count = world_R_body.shape[0]
    out = np.zeros((count, 6, 6))
    state = np.zeros((3, 3))
    state[2, 2] = cfg.heading_sigma_rad**2
    keep = (1.0 - alpha) ** 2
    for k in range(count):
        if k > 0:
            jacobian = np.array(
                [[1.0, 0.0, -steps[k - 1, 1]], [0.0, 1.0, steps[k - 1, 0]], [0.0, 0.0, 1.0]]
            )
            rotation = world_R_body[k, :3, :3]
            noise = np.zeros((3, 3))
            noise[:2, :2] = (rotation @ np.diag(speed_variance[k]) @ rotation.T)[:2, :2] * dt**2
            noise[2, 2] = yaw_step_variance
            state = jacobian @ state @ jacobian.T + noise
            state[2, 2] = keep * state[2, 2] + (1.0 - keep) * cfg.heading_sigma_rad**2
            state[:2, 2] = state[2, :2] = (1.0 - alpha) * state[:2, 2]
        out[k, :2, :2] = state[:2, :2]
        out[k, :2, 5] = out[k, 5, :2] = state[:2, 2]
        out[k, 5, 5] = state[2, 2]
        out[k, 2, 2] = cfg.depth_noise_m**2
        out[k, 3, 3] = out[k, 4, 4] = cfg.attitude_noise_rad**2
    return out


def _pose(position: np.ndarray, quat_xyzw: np.ndarray) -> Any:
    # slam.mission.matrix_to_pose converts one matrix at a time (~1 ms); the quaternions of a
    # whole trajectory are converted at once by Trajectory.quaternions_xyzw.
    types = typestore(2).types
    return types["geometry_msgs/msg/Pose"](
        position=types["geometry_msgs/msg/Point"](*map(float, position)),
        orientation=types["geometry_msgs/msg/Quaternion"](*map(float, quat_xyzw)),
    )


def _odometry(
    stamp_ns: int,
    frame: str,
    pose: Any,
    pose_cov: np.ndarray,
    twist: np.ndarray,
    twist_cov: np.ndarray,
) -> Any:
    types = typestore(2).types
    vector3 = types["geometry_msgs/msg/Vector3"]
    return types["nav_msgs/msg/Odometry"](
        header=header(stamp_ns, frame),
        child_frame_id="base_link",
        pose=types["geometry_msgs/msg/PoseWithCovariance"](
            pose=pose, covariance=np.asarray(pose_cov, dtype=float).reshape(36)
        ),
        twist=types["geometry_msgs/msg/TwistWithCovariance"](
            twist=types["geometry_msgs/msg/Twist"](
                linear=vector3(*map(float, twist[:3])), angular=vector3(*map(float, twist[3:]))
            ),
            covariance=np.asarray(twist_cov, dtype=float).reshape(36),
        ),
    )


def _imu(
    stamp_ns: int,
    orientation: Any,
    attitude_var: np.ndarray,
    rates: np.ndarray,
    rate_var: np.ndarray,
) -> Any:
    types = typestore(2).types
    no_acceleration = np.zeros(9)
    no_acceleration[0] = -1.0
    return types["sensor_msgs/msg/Imu"](
        header=header(stamp_ns, "base_link"),
        orientation=orientation,
        orientation_covariance=np.diag(attitude_var).reshape(9),
        angular_velocity=types["geometry_msgs/msg/Vector3"](*map(float, rates)),
        angular_velocity_covariance=np.diag(rate_var).reshape(9),
        linear_acceleration=types["geometry_msgs/msg/Vector3"](0.0, 0.0, 0.0),
        linear_acceleration_covariance=no_acceleration,
    )


def _depth(stamp_ns: int, z_m: float, variance: float) -> Any:
    types = typestore(2).types
    variances = np.full(6, UNMEASURED_VARIANCE)
    variances[2] = variance
    return types["geometry_msgs/msg/PoseWithCovarianceStamped"](
        header=header(stamp_ns, "map"),
        pose=types["geometry_msgs/msg/PoseWithCovariance"](
            pose=_pose(np.array([0.0, 0.0, z_m]), np.array([0.0, 0.0, 0.0, 1.0])),
            covariance=np.diag(variances).reshape(36),
        ),
    )


def _altitude(stamp_ns: int, altitude_m: float, max_range_m: float) -> Any:
    return typestore(2).types["sensor_msgs/msg/Range"](
        header=header(stamp_ns, "base_link"),
        radiation_type=0,  # ULTRASOUND: the only acoustic choice Range has
        field_of_view=0.0,
        min_range=0.0,
        max_range=max_range_m,
        range=altitude_m,
    )


NAVIGATION_TYPES = {
    "odometry": "nav_msgs/msg/Odometry",
    "ground_truth": "nav_msgs/msg/Odometry",
    "imu": "sensor_msgs/msg/Imu",
    "depth": "geometry_msgs/msg/PoseWithCovarianceStamped",
    "altitude": "sensor_msgs/msg/Range",
}


def connections(topics: TopicsConfig) -> list[tuple[str, str]]:
    """(topic, msgtype) of every navigation stream with a non-empty topic name."""
    return [
        (getattr(topics, key), msgtype)
        for key, msgtype in NAVIGATION_TYPES.items()
        if getattr(topics, key)
    ]


def messages(nav: Navigation, topics: TopicsConfig) -> Iterator[tuple[int, str, Any]]:
    """(stamp_ns, topic, message) of every navigation message, in time order."""
    dr = nav.dead_reckoning
    dr_quats, true_quats = dr.quaternions_xyzw(), nav.truth.quaternions_xyzw()
    for k, stamp in enumerate(nav.stamps_ns.tolist()):
        dr_pose = _pose(dr.positions[k], dr_quats[k])
        if topics.odometry:
            yield (
                stamp,
                topics.odometry,
                _odometry(
                    stamp,
                    "odom",
                    dr_pose,
                    nav.pose_covariances[k],
                    nav.twist_body[k],
                    nav.twist_covariances[k],
                ),
            )
        if topics.ground_truth:
            true_pose = _pose(nav.truth.positions[k], true_quats[k])
            yield (
                stamp,
                topics.ground_truth,
                _odometry(
                    stamp, "map", true_pose, np.zeros((6, 6)), nav.truth_twist[k], np.zeros((6, 6))
                ),
            )
        if topics.imu:
            yield (
                stamp,
                topics.imu,
                _imu(
                    stamp,
                    dr_pose.orientation,
                    nav.attitude_variances,
                    nav.imu_rates[k],
                    nav.imu_rate_variances,
                ),
            )
        if topics.depth:
            yield stamp, topics.depth, _depth(stamp, float(nav.depths_m[k]), nav.depth_variance)
        if topics.altitude and nav.altitudes_m is not None:
            altitude = float(nav.altitudes_m[k])
            yield stamp, topics.altitude, _altitude(stamp, altitude, DVL_MAX_RANGE_M)
