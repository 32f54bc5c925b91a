"""Ground-truth vehicle trajectory: the mission plan flown smoothly.

The plan (from ``config.sim.trajectory`` and the world) is a list of straight segments, each
with a speed and a heading mode (along track, or facing a fixed direction, for the net pass):

1. survey: lawnmower lines along x over the pipe field at constant depth (the survey altitude
   over the mean seabed), then cross lines along y over the same structures (revisits);
2. net: approach the panel head-on, then sway along it at the standoff, facing it;
3. inpipe: descend to the sewer mouth, line up with its axis and crawl inside.

The piecewise-linear plan is sampled in time and smoothed with a Gaussian kernel (positions
and unwrapped heading), which rounds the corners and makes velocity and heading continuous.
A slow roll/pitch oscillation (swell) is added. Body frame ``base_link`` is FLU.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np
from scipy.ndimage import gaussian_filter1d
from scipy.spatial.transform import Rotation, Slerp

from eval.trajectory import NS_PER_S, Trajectory
from sim.config import SimConfig
from sim.layout import World


@dataclass(frozen=True)
class Leg:
    """A named part of the mission between two stamps."""

    name: str
    start_ns: int
    end_ns: int


@dataclass(frozen=True)
class _Segment:
    end_world: np.ndarray
    speed_m_s: float
    leg: str
    facing_yaw_rad: float | None = None


@dataclass(frozen=True)
class GroundTruth:
    """The true trajectory sampled at the plan rate, with world velocities and legs."""

    trajectory: Trajectory
    velocities_world: np.ndarray  # (N, 3) m/s
    legs: tuple[Leg, ...]

    @property
    def start_ns(self) -> int:
        """First stamp."""
        return int(self.trajectory.stamps_ns[0])

    @property
    def end_ns(self) -> int:
        """Last stamp."""
        return int(self.trajectory.stamps_ns[-1])

    def poses_at(self, stamps_ns: np.ndarray) -> np.ndarray:
        """``world_T_body`` (M, 4, 4) at stamps inside the trajectory (linear + slerp)."""
        stamps = np.asarray(stamps_ns, dtype=np.int64).reshape(-1)
        known = self.trajectory.stamps_ns
        if stamps.size and (stamps.min() < known[0] or stamps.max() > known[-1]):
            raise ValueError(
                f"poses_at: stamps outside the trajectory [{known[0]}, {known[-1]}] ns"
            )
        seconds = (known - known[0]) / NS_PER_S
        query = (stamps - known[0]) / NS_PER_S
        poses = np.tile(np.eye(4), (stamps.size, 1, 1))
        rotations = Rotation.from_matrix(self.trajectory.poses[:, :3, :3])
        poses[:, :3, :3] = Slerp(seconds, rotations)(query).as_matrix()
        for axis in range(3):
            poses[:, axis, 3] = np.interp(query, seconds, self.trajectory.positions[:, axis])
        return poses

    def velocities_at(self, stamps_ns: np.ndarray) -> np.ndarray:
        """World-frame velocities (M, 3) at stamps (linear interpolation)."""
        known = self.trajectory.stamps_ns
        query = (np.asarray(stamps_ns, dtype=np.int64) - known[0]) / NS_PER_S
        seconds = (known - known[0]) / NS_PER_S
        return np.column_stack(
            [np.interp(query, seconds, self.velocities_world[:, i]) for i in range(3)]
        )


def _plan(cfg: SimConfig, world: World) -> tuple[np.ndarray, list[_Segment]]:
    traj = cfg.trajectory
    seabed_z = cfg.world.seabed.z_m
    survey_z = seabed_z + traj.survey_altitude_m
    x_low, x_high = traj.line_x_m
    start = np.array([x_low - 1.0, traj.line_y_m[0], survey_z])
    segments: list[_Segment] = []

    def go(
        x: float, y: float, z: float, speed: float, leg: str, facing: float | None = None
    ) -> None:
        segments.append(_Segment(np.array([x, y, z]), speed, leg, facing))

    x_here = start[0]
    for index, y in enumerate(traj.line_y_m):
        x_to = x_high if index % 2 == 0 else x_low
        go(x_here, y, survey_z, traj.survey_speed_m_s, "survey")
        go(x_to, y, survey_z, traj.survey_speed_m_s, "survey")
        x_here = x_to
    y_here = traj.line_y_m[-1]
    y_low, y_high = traj.cross_y_m
    for x in traj.cross_x_m:
        # Enter each cross line from its nearer end.
        y_from, y_to = (
            (y_high, y_low) if abs(y_here - y_high) < abs(y_here - y_low) else (y_low, y_high)
        )
        go(x, y_from, survey_z, traj.survey_speed_m_s, "survey")
        go(x, y_to, survey_z, traj.survey_speed_m_s, "survey")
        y_here = y_to

    panel = world.map.planes[0]
    facing = math.atan2(-panel.normal_world[1], -panel.normal_world[0])
    half_width = panel.size_m[0] / 2 - 0.5
    along = np.array([-math.sin(facing), math.cos(facing), 0.0])  # to the vehicle's left
    towards = -np.asarray(panel.normal_world)
    net_z = float(panel.center_world[2])
    sweep_start = panel.center_world + half_width * along
    sweep_end = panel.center_world - half_width * along
    approach = sweep_start - towards * traj.net_approach_m
    standoff = sweep_start - towards * traj.net_standoff_m
    go(approach[0], approach[1], net_z, traj.transit_speed_m_s, "transit")
    go(standoff[0], standoff[1], net_z, traj.net_speed_m_s, "net", facing)
    end = sweep_end - towards * traj.net_standoff_m
    go(end[0], end[1], net_z, traj.net_speed_m_s, "net", facing)

    sewer = world.run("sewer-0")
    axis = sewer.direction_world
    crawl_z = sewer.p0_world[2] - traj.inpipe_below_axis_m
    line_up = sewer.p0_world - 2.0 * axis
    go(line_up[0], line_up[1], crawl_z, traj.transit_speed_m_s, "transit")
    go(sewer.p0_world[0], sewer.p0_world[1], crawl_z, traj.inpipe_speed_m_s, "inpipe")
    inside = sewer.p0_world + traj.inpipe_length_m * axis
    go(inside[0], inside[1], crawl_z, traj.inpipe_speed_m_s, "inpipe")
    return start, segments


def _segment_yaws(start: np.ndarray, segments: list[_Segment]) -> np.ndarray:
    yaws = []
    previous = start
    last = 0.0
    for segment in segments:
        delta = segment.end_world - previous
        if segment.facing_yaw_rad is not None:
            last = segment.facing_yaw_rad
        elif np.linalg.norm(delta[:2]) > 1e-6:
            last = math.atan2(delta[1], delta[0])
        yaws.append(last)
        previous = segment.end_world
    return np.unwrap(np.array(yaws))


def fly(cfg: SimConfig, world: World) -> GroundTruth:
    """The ground-truth trajectory of the mission plan (starts at stamp 0)."""
    traj = cfg.trajectory
    start, segments = _plan(cfg, world)
    knots = [start] + [s.end_world for s in segments]
    lengths = [float(np.linalg.norm(b - a)) for a, b in itertools.pairwise(knots)]
    durations = [
        max(length / s.speed_m_s, 1e-3) for length, s in zip(lengths, segments, strict=True)
    ]
    knot_times = np.concatenate([[0.0], np.cumsum(durations)])
    total_s = min(float(knot_times[-1]), cfg.duration_s)
    dt = 1.0 / traj.sample_rate_hz
    times = np.arange(0.0, total_s + 0.5 * dt, dt)
    knot_array = np.array(knots)
    positions = np.column_stack([np.interp(times, knot_times, knot_array[:, i]) for i in range(3)])
    segment_index = np.clip(
        np.searchsorted(knot_times, times, side="right") - 1, 0, len(segments) - 1
    )
    yaw = _segment_yaws(start, segments)[segment_index]
    sigma = traj.smoothing_s * traj.sample_rate_hz
    positions = gaussian_filter1d(positions, sigma, axis=0, mode="nearest")
    yaw = gaussian_filter1d(yaw, sigma, mode="nearest")
    # Swell: slow incommensurate roll and pitch oscillations.
    amplitude = traj.roll_pitch_amplitude_rad
    roll = amplitude * np.sin(2 * math.pi * times / 7.3)
    pitch = 0.7 * amplitude * np.sin(2 * math.pi * times / 9.1 + 1.0)
    poses = np.tile(np.eye(4), (times.size, 1, 1))
    poses[:, :3, :3] = Rotation.from_euler("ZYX", np.column_stack([yaw, pitch, roll])).as_matrix()
    poses[:, :3, 3] = positions
    stamps = np.round(times * NS_PER_S).astype(np.int64)
    velocities = np.gradient(positions, dt, axis=0)
    legs: list[Leg] = []
    for index, segment in enumerate(segments):
        if knot_times[index] > total_s:
            break
        leg_start = round(float(knot_times[index]) * NS_PER_S)
        leg_end = round(min(float(knot_times[index + 1]), total_s) * NS_PER_S)
        if legs and legs[-1].name == segment.leg:
            legs[-1] = Leg(segment.leg, legs[-1].start_ns, leg_end)
        else:
            legs.append(Leg(segment.leg, leg_start, leg_end))
    return GroundTruth(Trajectory(stamps, poses), velocities, tuple(legs))
