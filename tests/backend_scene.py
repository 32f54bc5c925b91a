"""A small synthetic scene for backend tests (tests only; the real simulator lives in ``sim``).

A vehicle flies two loops of a rectangle 3 m above a pipe with two elbows and a valve, with
dead reckoning that drifts in heading. Observations are in ``base_link``, seeded.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import gtsam
import numpy as np

from eval.trajectory import Trajectory
from frontends.observations import (
    DepthMeasurement,
    Odometry,
    PipeEnd,
    PipeObservation,
    PointKind,
    PointObservation,
)

POINT_SIGMA_M = 0.02
RANGE_M = 4.0


@dataclass
class Scene:
    """Ground truth, the DR increments and the observations of a short mission."""

    truth: Trajectory
    odometry: list[Odometry]
    depths: list[DepthMeasurement]
    observations: list[PointObservation | PipeObservation]
    points: dict[str, tuple[PointKind, np.ndarray]]
    run: tuple[np.ndarray, np.ndarray]  # the pipe between the two elbows


def _pose(x: float, y: float, z: float, yaw: float) -> np.ndarray:
    return gtsam.Pose3(gtsam.Rot3.Yaw(yaw), np.array([x, y, z])).matrix()


def make_scene(seed: int = 0, loops: int = 2, rate_hz: float = 5.0, speed: float = 0.5) -> Scene:
    """The scene: truth at ``rate_hz``, DR with a heading bias, observations every frame."""
    rng = np.random.default_rng(seed)
    corners = np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 6.0], [0.0, 6.0]])
    elbow0, elbow1 = np.array([2.0, 1.5, -3.0]), np.array([8.0, 1.5, -3.0])
    points = {
        "elbow-0": (PointKind.ELBOW, elbow0),
        "elbow-1": (PointKind.ELBOW, elbow1),
        "valve-0": (PointKind.VALVE, np.array([5.0, 1.5, -3.0])),
        "valve-1": (PointKind.VALVE, np.array([8.5, 5.0, -3.0])),
        "valve-2": (PointKind.VALVE, np.array([1.0, 5.5, -3.0])),
    }
    waypoints = np.vstack([np.tile(corners, (loops, 1)), corners[:1]])
    stamps, poses = [], []
    t = 0.0
    for a, b in itertools.pairwise(waypoints):
        yaw = float(np.arctan2(*(b - a)[::-1]))
        steps = int(np.linalg.norm(b - a) / speed * rate_hz)
        for k in range(steps):
            xy = a + (b - a) * k / steps
            stamps.append(int(t * 1e9))
            poses.append(_pose(xy[0], xy[1], 0.0, yaw))
            t += 1.0 / rate_hz
    truth = Trajectory(np.array(stamps), np.array(poses))

    odometry, depths, observations = [], [], []
    sigma_t, sigma_r = 0.01, 0.002
    for i in range(1, len(truth)):
        delta = np.linalg.inv(truth.poses[i - 1]) @ truth.poses[i]
        noise = np.concatenate([rng.normal(0, sigma_r, 3), rng.normal(0, sigma_t, 3)])
        noise[2] += 0.0003  # heading bias: the drift SLAM must remove
        noisy = delta @ gtsam.Pose3.Expmap(noise).matrix()
        cov = np.diag([sigma_r**2] * 3 + [sigma_t**2] * 3)
        cov[2, 2] = 0.003**2
        odometry.append(Odometry(int(truth.stamps_ns[i - 1]), int(truth.stamps_ns[i]), noisy, cov))
        depths.append(DepthMeasurement(int(truth.stamps_ns[i]), truth.poses[i][2, 3], 0.01))
    for stamp, world_T_body in zip(truth.stamps_ns, truth.poses, strict=True):
        body_T_world = np.linalg.inv(world_T_body)
        for kind, p_world in points.values():
            p_body = body_T_world[:3, :3] @ p_world + body_T_world[:3, 3]
            if np.linalg.norm(p_body) < RANGE_M:
                observations.append(
                    PointObservation(
                        int(stamp),
                        "base_link",
                        kind,
                        p_body + rng.normal(0, POINT_SIGMA_M, 3),
                        np.eye(3) * POINT_SIGMA_M**2,
                    )
                )
        pipe = _visible_pipe(int(stamp), elbow0, elbow1, world_T_body, rng)
        if pipe is not None:
            observations.append(pipe)
    return Scene(truth, odometry, depths, observations, points, (elbow0, elbow1))


def _visible_pipe(
    stamp: int, p0: np.ndarray, p1: np.ndarray, world_T_body: np.ndarray, rng: np.random.Generator
) -> PipeObservation | None:
    """The part of the pipe within range, sampled every 0.25 m, ends real where seen."""
    s = np.linspace(0.0, 1.0, 25)
    samples = p0 + np.outer(s, p1 - p0)
    in_range = np.linalg.norm(samples - world_T_body[:3, 3], axis=1) < RANGE_M
    if in_range.sum() < 3:
        return None
    index = np.flatnonzero(in_range)
    visible = samples[index]
    ends = (
        PipeEnd.ELBOW if index[0] == 0 else PipeEnd.CUT,
        PipeEnd.ELBOW if index[-1] == len(s) - 1 else PipeEnd.CUT,
    )
    body_T_world = np.linalg.inv(world_T_body)
    body = visible @ body_T_world[:3, :3].T + body_T_world[:3, 3]
    body += rng.normal(0, POINT_SIGMA_M, body.shape)
    covs = np.tile(np.eye(3) * POINT_SIGMA_M**2, (len(body), 1, 1))
    return PipeObservation(stamp, "base_link", body, covs, 0.2, ends)
