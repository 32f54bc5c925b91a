"""Oracle observations: what each sensor's detector would report, made from ground truth.

At each detector frame (``config.sim.oracle.<sensor>.rate_hz``) the landmarks inside the
sensor's field of view become observations in the SENSOR frame (``world_T_sensor =
world_T_body @ config.rig.base_T(sensor)``), with noise drawn from exactly the covariance
reported (so a chi-square test on the true landmark passes), misses, false positives and,
with the clutter fault, random clutter and persistent spurious objects.

- points (valves, elbows, tees, pipe ends, holes, defects): ``PointObservation``;
- pipe runs: the axis clipped to the FOV (longest visible piece), sampled every
  ``pipe_sample_spacing_m``; an end is the run's real end kind when the visible piece reaches
  it, ``cut`` where the FOV clips it;
- net panels: ``PlaneObservation`` when enough of the panel is in view.

FOV models: ``pinhole`` (optical frame, z forward, frustum), ``sonar`` (FLU wedge: azimuth
about z, elevation from the xy-plane; elevation unknown inside the aperture, which the
covariance says), ``lidar`` (FLU band, 360 degrees; it sees only the bore it is inside: in-pipe
features and the pipe's own axis). Occlusion is not modelled otherwise.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import gtsam
import numpy as np

from frontends.observations import (
    LandmarkObservation,
    PipeEnd,
    PipeObservation,
    PlaneObservation,
    PointKind,
    PointObservation,
)
from landmarks.types import MapPoint, NetPanel
from sim.config import OracleConfig, OracleSensorConfig
from sim.layout import World, inside_bores, inside_pipe, stack_bores

ORACLE_SENSORS = ("stereo", "sonar", "camera", "lidar")
_VISIBILITY_STEP_M = 0.02


@dataclass(frozen=True)
class LabelledObservation:
    """An oracle observation and the ground-truth id behind it (None: false positive)."""

    observation: LandmarkObservation
    label: str | None


def _fov_mask(cfg: OracleSensorConfig, p_sensor: np.ndarray) -> np.ndarray:
    p = np.atleast_2d(p_sensor)
    distance = np.linalg.norm(p, axis=1)
    low, high = cfg.range_m
    inside = (distance >= low) & (distance <= high)
    if cfg.model == "pinhole":
        forward = p[:, 2]
        return (
            inside
            & (forward > 0)
            & (np.abs(np.arctan2(p[:, 0], forward)) <= cfg.fov_h_rad / 2)
            & (np.abs(np.arctan2(p[:, 1], forward)) <= cfg.fov_v_rad / 2)
        )
    elevation = np.arctan2(p[:, 2], np.hypot(p[:, 0], p[:, 1]))
    inside &= np.abs(elevation) <= cfg.fov_v_rad / 2
    if cfg.model == "sonar":
        inside &= np.abs(np.arctan2(p[:, 1], p[:, 0])) <= cfg.fov_h_rad / 2
    return inside


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    # np.cross costs ~50 us a call in axis juggling; this is the hot path of the oracle.
    a = np.broadcast_to(a, b.shape)
    return np.column_stack(
        [
            a[:, 1] * b[:, 2] - a[:, 2] * b[:, 1],
            a[:, 2] * b[:, 0] - a[:, 0] * b[:, 2],
            a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0],
        ]
    )


def point_covariances(cfg: OracleSensorConfig, p_sensor: np.ndarray) -> np.ndarray:
    """The (N, 3, 3) covariances of detections at ``p_sensor`` (N, 3) (see OracleSensorConfig)."""
    p = np.atleast_2d(np.asarray(p_sensor, dtype=float))
    distance = np.linalg.norm(p, axis=1, keepdims=True)
    sight = p / np.maximum(distance, 1e-9)
    up = np.array([0.0, -1.0, 0.0]) if cfg.model == "pinhole" else np.array([0.0, 0.0, 1.0])
    across = _cross(up, sight)
    # Looking straight along "up": any perpendicular will do.
    degenerate = np.linalg.norm(across, axis=1) < 1e-6
    across[degenerate] = _cross(np.array([1.0, 0.0, 0.0]), sight[degenerate])
    across /= np.linalg.norm(across, axis=1, keepdims=True)
    elevation_dir = _cross(sight, across)
    r = distance[:, 0]
    var_range = (
        cfg.sigma0_m**2 + (r * cfg.range_sigma_per_m) ** 2 + (r**2 * cfg.range_sigma_per_m2) ** 2
    )
    var_across = cfg.sigma0_m**2 + (r * cfg.angular_sigma_rad) ** 2
    var_elevation = var_across + (r * cfg.elevation_sigma_rad) ** 2

    def outer(v: np.ndarray) -> np.ndarray:
        return v[:, :, None] * v[:, None, :]

    return (
        var_range[:, None, None] * outer(sight)
        + var_across[:, None, None] * outer(across)
        + var_elevation[:, None, None] * outer(elevation_dir)
    )


def _noisy(rng: np.random.Generator, points: np.ndarray, covariances: np.ndarray) -> np.ndarray:
    """Points (N, 3) plus noise drawn from their covariances (N, 3, 3)."""
    factors = np.linalg.cholesky(covariances)
    return points + np.einsum("nij,nj->ni", factors, rng.standard_normal(points.shape))


def _rotate_small(rng: np.random.Generator, vector: np.ndarray, sigma_rad: float) -> np.ndarray:
    unit = gtsam.Unit3(np.asarray(vector, dtype=float))
    return unit.retract(rng.normal(0.0, sigma_rad, 2)).point3()


class Oracle:
    """Makes the oracle observations of every sensor from the ground-truth world."""

    def __init__(
        self,
        world: World,
        cfg: OracleConfig,
        clutter_objects: list[MapPoint],
        rng: np.random.Generator,
    ) -> None:
        self.world = world
        self.cfg = cfg
        self.rng = rng
        self.points = [*world.map.points, *clutter_objects]
        self.points_world = np.array([p.p_world for p in self.points]).reshape(-1, 3)
        self.runs = list(world.map.pipe_runs)
        # Every run sampled densely once, all in one array, so a frame tests them in one go.
        counts = [max(math.ceil(run.length_m / _VISIBILITY_STEP_M) + 1, 2) for run in self.runs]
        self._run_t = [np.linspace(0.0, 1.0, count) for count in counts]
        self._run_bounds = np.concatenate([[0], np.cumsum(counts)]).astype(int)
        self._run_samples = np.concatenate(
            [np.zeros((0, 3))]  # a world may have no pipe runs
            + [
                run.p0_world + np.outer(t, run.p1_world - run.p0_world)
                for run, t in zip(self.runs, self._run_t, strict=True)
            ]
        )
        # Every bore, to tell in one go which runs the sensor is inside.
        self._bores = stack_bores(self.runs)

    def sensor_config(self, sensor: str) -> OracleSensorConfig:
        """The oracle config of one sensor."""
        if sensor not in ORACLE_SENSORS:
            raise ValueError(f"oracle: unknown sensor {sensor!r}, expected one of {ORACLE_SENSORS}")
        return getattr(self.cfg, sensor)

    def observe(
        self, sensor: str, world_T_sensor: np.ndarray, stamp_ns: int, clutter: int = 0
    ) -> list[LabelledObservation]:
        """The observations of one frame of ``sensor`` at pose ``world_T_sensor``; ``clutter``
        extra random false detections (the clutter fault)."""
        cfg = self.sensor_config(sensor)
        sensor_T_world = np.linalg.inv(world_T_sensor)
        origin = world_T_sensor[:3, 3]
        found = (
            self._points(cfg, sensor, sensor_T_world, origin, stamp_ns)
            + self._pipes(cfg, sensor, sensor_T_world, origin, stamp_ns)
            + self._planes(cfg, sensor, world_T_sensor, stamp_ns)
        )
        kept = [item for item in found if self.rng.random() >= self.cfg.miss_probability]
        false_count = int(self.rng.poisson(self.cfg.false_positive_rate * len(found))) + clutter
        for _ in range(false_count):
            item = self._false_positive(cfg, sensor, world_T_sensor, stamp_ns)
            if item is not None:
                kept.append(item)
        return kept

    # ------------------------------------------------------------------ true landmarks

    def _points(
        self,
        cfg: OracleSensorConfig,
        sensor: str,
        sensor_T_world: np.ndarray,
        origin: np.ndarray,
        stamp_ns: int,
    ) -> list[LabelledObservation]:
        kinds = {PointKind(kind) for kind in cfg.point_kinds}
        if not kinds or not len(self.points):
            return []
        p_sensor = self.points_world @ sensor_T_world[:3, :3].T + sensor_T_world[:3, 3]
        visible = _fov_mask(cfg, p_sensor)
        out = []
        for index in np.flatnonzero(visible):
            point = self.points[index]
            if point.kind not in kinds or not self._reachable(cfg, point, origin):
                continue
            covariance = point_covariances(cfg, p_sensor[index])
            observation = PointObservation(
                stamp_ns,
                sensor,
                point.kind,
                _noisy(self.rng, p_sensor[index][None], covariance)[0],
                covariance[0],
                attributes=self._attributes(point, sensor_T_world),
                score=float(self.rng.uniform(0.6, 1.0)),
            )
            out.append(
                LabelledObservation(
                    observation, None if point.id.startswith("spurious") else point.id
                )
            )
        return out

    def _reachable(self, cfg: OracleSensorConfig, point: MapPoint, origin: np.ndarray) -> bool:
        # Defects are on the inside of a pipe: seen only from inside that bore (and only the
        # LiDAR works in there).
        pipe_id = point.attributes.get("pipe")
        if point.kind != PointKind.DEFECT or pipe_id is None:
            return cfg.model != "lidar"
        return cfg.model == "lidar" and bool(inside_pipe(self.world.run(pipe_id), origin)[0])

    def _attributes(self, point: MapPoint, sensor_T_world: np.ndarray) -> dict:
        attributes = point.attributes
        if point.kind == PointKind.VALVE and "valve_type" in attributes:
            valve_type = attributes["valve_type"]
            if self.rng.random() < self.cfg.valve_type_error:
                valve_type = "3way" if valve_type == "2way" else "2way"
            axis = _rotate_small(
                self.rng,
                sensor_T_world[:3, :3] @ np.asarray(attributes["axis_world"]),
                self.cfg.axis_sigma_rad,
            )
            return {"valve_type": valve_type, "axis": axis.tolist()}
        if point.kind == PointKind.HOLE:
            return {
                "diameter_m": float(attributes["diameter_m"] * (1.0 + self.rng.normal(0.0, 0.1)))
            }
        if point.kind == PointKind.DEFECT:
            return {"defect_type": attributes["defect_type"]}
        return {}

    def _pipes(
        self,
        cfg: OracleSensorConfig,
        sensor: str,
        sensor_T_world: np.ndarray,
        origin: np.ndarray,
        stamp_ns: int,
    ) -> list[LabelledObservation]:
        if not cfg.pipes or not self.runs:
            return []
        out = []
        visible = _fov_mask(
            cfg, self._run_samples @ sensor_T_world[:3, :3].T + sensor_T_world[:3, 3]
        )
        # A LiDAR sees only the bore it is in, the other sensors only pipes they are outside.
        in_view = np.logical_or.reduceat(visible, self._run_bounds[:-1]) & (
            inside_bores(*self._bores, origin) == (cfg.model == "lidar")
        )
        for index in np.flatnonzero(in_view):
            run, t = self.runs[index], self._run_t[index]
            mask = visible[self._run_bounds[index] : self._run_bounds[index + 1]]
            first, last = _longest_true_run(mask)
            t0, t1 = t[first], t[last]
            length = (t1 - t0) * run.length_m
            if length < cfg.pipe_min_length_m:
                continue
            ends = (
                run.end0 if first == 0 else PipeEnd.CUT,
                run.end1 if last == t.size - 1 else PipeEnd.CUT,
            )
            out.append(
                LabelledObservation(
                    self._pipe_observation(
                        cfg,
                        sensor,
                        stamp_ns,
                        sensor_T_world,
                        run.p0_world + t0 * (run.p1_world - run.p0_world),
                        run.p0_world + t1 * (run.p1_world - run.p0_world),
                        run.diameter_m,
                        ends,
                    ),
                    run.id,
                )
            )
        return out

    def _pipe_observation(
        self,
        cfg: OracleSensorConfig,
        sensor: str,
        stamp_ns: int,
        sensor_T_world: np.ndarray,
        a_world: np.ndarray,
        b_world: np.ndarray,
        diameter_m: float,
        ends: tuple[PipeEnd, PipeEnd],
        score: float | None = None,
    ) -> PipeObservation:
        length = float(np.linalg.norm(b_world - a_world))
        count = max(round(length / cfg.pipe_sample_spacing_m) + 1, 2)
        axis_world = a_world + np.outer(np.linspace(0.0, 1.0, count), b_world - a_world)
        axis_sensor = axis_world @ sensor_T_world[:3, :3].T + sensor_T_world[:3, 3]
        covariances = point_covariances(cfg, axis_sensor)
        noisy = _noisy(self.rng, axis_sensor, covariances)
        diameter = diameter_m * max(1.0 + self.rng.normal(0.0, cfg.diameter_sigma), 0.2)
        return PipeObservation(
            stamp_ns,
            sensor,
            noisy,
            covariances,
            diameter,
            ends,
            score=float(self.rng.uniform(0.6, 1.0)) if score is None else score,
        )

    def _planes(
        self,
        cfg: OracleSensorConfig,
        sensor: str,
        world_T_sensor: np.ndarray,
        stamp_ns: int,
    ) -> list[LabelledObservation]:
        if not cfg.planes:
            return []
        out = []
        # A grid of rays over the FOV: the panel is detected when it fills enough of the view.
        azimuth, elevation = np.meshgrid(
            np.linspace(-0.45, 0.45, 7) * cfg.fov_h_rad, np.linspace(-0.45, 0.45, 5) * cfg.fov_v_rad
        )
        directions_world = (
            _fov_directions(cfg, azimuth.ravel(), elevation.ravel()) @ world_T_sensor[:3, :3].T
        )
        origin = world_T_sensor[:3, 3]
        low, high = cfg.range_m
        for panel in self.world.map.planes:
            hits = _panel_hits(panel, origin, directions_world)
            if np.mean((hits >= low) & (hits <= high)) < cfg.plane_min_fraction:
                continue
            normal_sensor = world_T_sensor[:3, :3].T @ panel.normal_world
            distance = float(panel.distance_m - panel.normal_world @ origin)
            covariance = np.diag(
                [
                    cfg.plane_normal_sigma_rad**2,
                    cfg.plane_normal_sigma_rad**2,
                    cfg.plane_distance_sigma_m**2,
                ]
            )
            noisy_normal = _rotate_small(self.rng, normal_sensor, cfg.plane_normal_sigma_rad)
            observation = PlaneObservation(
                stamp_ns,
                sensor,
                noisy_normal / np.linalg.norm(noisy_normal),
                distance + self.rng.normal(0.0, cfg.plane_distance_sigma_m),
                covariance,
            )
            out.append(LabelledObservation(observation, panel.id))
        return out

    # ----------------------------------------------------------------- false positives

    def _random_ray_point(self, cfg: OracleSensorConfig, world_T_sensor: np.ndarray) -> np.ndarray:
        """A point in the FOV on the first surface (seabed or net) along a random ray, else
        at a random range; sensor frame."""
        low, high = cfg.range_m
        direction = _fov_directions(
            cfg,
            self.rng.uniform(-cfg.fov_h_rad / 2, cfg.fov_h_rad / 2, 1),
            self.rng.uniform(-cfg.fov_v_rad / 2, cfg.fov_v_rad / 2, 1),
        )[0]
        origin_world = world_T_sensor[:3, 3]
        direction_world = world_T_sensor[:3, :3] @ direction
        hits = [
            _panel_hits(panel, origin_world, direction_world[None])[0]
            for panel in self.world.map.planes
        ]
        if direction_world[2] < -1e-6:
            ground = float(self.world.seabed.height(origin_world[0], origin_world[1]))
            hits.append((ground - origin_world[2]) / direction_world[2])
        hits = [h for h in hits if low <= h <= high]
        return direction * (min(hits) if hits else self.rng.uniform(low, high))

    def _false_positive(
        self, cfg: OracleSensorConfig, sensor: str, world_T_sensor: np.ndarray, stamp_ns: int
    ) -> LabelledObservation | None:
        kinds = [PointKind(kind) for kind in cfg.point_kinds]
        sensor_T_world = np.linalg.inv(world_T_sensor)
        if kinds and (not cfg.pipes or self.rng.random() < 0.7):
            p_sensor = self._random_ray_point(cfg, world_T_sensor)
            covariance = point_covariances(cfg, p_sensor)
            kind = kinds[int(self.rng.integers(len(kinds)))]
            attributes = {}
            if kind == PointKind.VALVE:
                axis = sensor_T_world[:3, :3] @ np.array([*self.rng.normal(size=2), 0.0])
                attributes = {
                    "valve_type": str(self.rng.choice(["2way", "3way"])),
                    "axis": (axis / np.linalg.norm(axis)).tolist(),
                }
            elif kind == PointKind.HOLE:
                attributes = {"diameter_m": float(self.rng.uniform(0.03, 0.2))}
            elif kind == PointKind.DEFECT:
                attributes = {"defect_type": "crack"}
            observation = PointObservation(
                stamp_ns,
                sensor,
                kind,
                _noisy(self.rng, p_sensor[None], covariance)[0],
                covariance[0],
                attributes=attributes,
                score=float(self.rng.uniform(0.3, 0.9)),
            )
            return LabelledObservation(observation, None)
        if not cfg.pipes:
            return None
        # A spurious straight piece (a cable, a trench edge) on the first surface, in view.
        start_sensor = self._random_ray_point(cfg, world_T_sensor)
        start_world = world_T_sensor[:3, :3] @ start_sensor + world_T_sensor[:3, 3]
        heading = self.rng.uniform(0.0, 2 * math.pi)
        end_world = start_world + self.rng.uniform(0.5, 1.5) * np.array(
            [math.cos(heading), math.sin(heading), 0.0]
        )
        end_sensor = sensor_T_world[:3, :3] @ end_world + sensor_T_world[:3, 3]
        if not _fov_mask(cfg, end_sensor)[0]:
            return None
        observation = self._pipe_observation(
            cfg,
            sensor,
            stamp_ns,
            sensor_T_world,
            start_world,
            end_world,
            float(self.rng.uniform(0.1, 0.3)),
            (PipeEnd.CUT, PipeEnd.CUT),
            score=float(self.rng.uniform(0.3, 0.9)),
        )
        return LabelledObservation(observation, None)


def _fov_directions(
    cfg: OracleSensorConfig, azimuth: np.ndarray, elevation: np.ndarray
) -> np.ndarray:
    """Unit ray directions (N, 3) in the sensor frame at FOV angles (the _fov_mask convention)."""
    if cfg.model == "pinhole":
        directions = np.column_stack([np.tan(azimuth), np.tan(elevation), np.ones_like(azimuth)])
    else:
        directions = np.column_stack(
            [
                np.cos(elevation) * np.cos(azimuth),
                np.cos(elevation) * np.sin(azimuth),
                np.sin(elevation),
            ]
        )
    return directions / np.linalg.norm(directions, axis=1, keepdims=True)


def _panel_hits(panel: NetPanel, origin: np.ndarray, directions: np.ndarray) -> np.ndarray:
    """Distance along each ray (N, 3) to the panel inside its extent; inf where it misses."""
    along = directions @ panel.normal_world
    with np.errstate(divide="ignore", invalid="ignore"):
        distance = (panel.distance_m - panel.normal_world @ origin) / along
    distance = np.where(np.abs(along) > 1e-9, distance, np.inf)
    hit = origin + np.where(np.isfinite(distance), distance, 0.0)[:, None] * directions
    u, v = panel.axes_world()
    offset = hit - panel.center_world
    width, height = panel.size_m
    inside = (np.abs(offset @ u) <= width / 2) & (np.abs(offset @ v) <= height / 2) & (distance > 0)
    return np.where(inside, distance, np.inf)


def _longest_true_run(mask: np.ndarray) -> tuple[int, int] | None:
    """(first, last) index of the longest stretch of True, or None."""
    if not mask.any():
        return None
    padded = np.concatenate([[False], mask, [False]]).astype(np.int8)
    changes = np.flatnonzero(np.diff(padded))
    starts, stops = changes[::2], changes[1::2]
    best = int(np.argmax(stops - starts))
    return int(starts[best]), int(stops[best] - 1)


def frame_stamps(cfg: OracleSensorConfig, start_ns: int, end_ns: int) -> np.ndarray:
    """The detector frame stamps of one sensor over the mission."""
    step = round(1e9 / cfg.rate_hz)
    return np.arange(start_ns, end_ns + 1, step, dtype=np.int64)
