"""Labelled sonar pings from the simulator, for training the U-Net and for the benchmark.

Each split draws its own worlds (``sim.layout`` seeds: other pipe layouts, seabed relief of
other heights and wavelengths, rocks), sonar settings (gain, speckle, noise, TVG slope) and
vehicle poses (altitude, heading, offset to the pipe), so a held-out split shares nothing with
the training split but the sonar model. A share of the pings is taken where no pipe, net or
sewer is in the fan, for the false-positive rate.

Labels are the simulator's own (``sim.sensors.sonar``): the class whose echo energy dominates
each bin where it stands out of the noise. The simulator integrates the echo over the vertical
beam with fixed rays, so image and label come from the same energies, a function of the scene
and the pose, and the label shares none of the ping's random draws (speckle and noise).

The simulator is imported inside the functions: the frontend itself never depends on it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation
from tqdm import tqdm

from slam.mission import SonarFan

STRUCTURE_CLASSES = (3, 4, 5, 6, 7, 8, 9, 10)  # sim.sensors.labels: pipe ... sewer joint
PIPE_CLASSES = (3, 4, 5, 6, 7)  # pipe, valve, elbow, tee, pipe end: what the U-Net learns
FAN_RANGE_M = 10.5  # the fan's reach on the seabed (10 m slant range), with a margin
FAN_HALF_ANGLE_RAD = np.radians(70.0)
MATCH_M = 0.5  # a trace farther than this (median) from every run is a false detection


@dataclass(frozen=True)
class SonarSample:
    """One simulated ping: ``intensity`` and ``labels`` are ``[range_bin, beam]`` uint8;
    ``runs_sonar`` the pipe-field runs as (p0, p1, diameter) in the FLU sonar frame;
    ``altitude_m`` the true altitude of ``base_link`` over the seabed beneath it."""

    intensity: np.ndarray
    labels: np.ndarray
    ranges_m: np.ndarray
    azimuths_rad: np.ndarray
    elevation_aperture_rad: float
    altitude_m: float
    roll_rad: float
    pitch_rad: float
    runs_sonar: tuple[tuple[np.ndarray, np.ndarray, float], ...]

    @property
    def pipe_mask(self) -> np.ndarray:
        """Pixels labelled as pipe or pipe fitting."""
        return np.isin(self.labels, PIPE_CLASSES)

    @property
    def has_structure(self) -> bool:
        """Whether anything built (pipe, fitting, net, sewer) is labelled in this ping."""
        return bool(np.isin(self.labels, STRUCTURE_CLASSES).any())

    @property
    def has_pipe(self) -> bool:
        """Whether any pipe or fitting is labelled in this ping."""
        return bool(self.pipe_mask.any())

    def fan(self) -> SonarFan:
        """The ping as the sonar frontend's input (float32 intensity, 0..255)."""
        return SonarFan(
            self.intensity.astype(np.float32),
            self.ranges_m,
            self.azimuths_rad,
            self.elevation_aperture_rad,
        )

    def runs_level(self, level_R_sonar: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
        """The runs as segments of the levelled plane (``trace_errors``' ground truth)."""
        rotation = level_R_sonar
        return [((rotation @ p0)[:2], (rotation @ p1)[:2]) for p0, p1, _ in self.runs_sonar]


def generate(
    seed: int,
    count: int,
    pipe_free_fraction: float = 0.2,
    pings_per_world: int = 10,
    progress: str | None = None,
) -> list[SonarSample]:
    """``count`` pings of split ``seed`` (worlds, settings and poses all drawn from it)."""
    from slam.config import InfraslamConfig

    cfg = InfraslamConfig()
    rng = np.random.default_rng([seed, 77])
    samples: list[SonarSample] = []
    bar = tqdm(total=count, desc=progress, disable=progress is None, leave=False)
    world_index = 0
    while len(samples) < count:
        world, seabed, sonar_factory = _random_world(cfg, seed, world_index, rng)
        world_index += 1
        for _ in range(pings_per_world):
            if len(samples) == count:
                break
            pipe_free = rng.random() < pipe_free_fraction
            sample = _ping(cfg, world, seabed, sonar_factory, pipe_free, rng)
            if sample is not None:
                samples.append(sample)
                bar.update(1)
    bar.close()
    return samples


def _random_world(cfg, seed: int, index: int, rng: np.random.Generator):
    """A world of this split with randomised relief and rocks, its seabed, and a sonar maker
    with randomised acoustics."""
    from sim.layout import build_world as build_layout
    from sim.sensors.sonar import SonarSensor
    from sim.sensors.world import build_world as build_scene

    layout_cfg = cfg.sim.world.model_copy(deep=True)
    layout_cfg.seabed.relief_amplitude_m = float(rng.uniform(0.03, 0.15))
    layout_cfg.seabed.relief_wavelength_m = float(rng.uniform(4.0, 16.0))
    layout_cfg.seabed.rock_count = int(rng.integers(10, 60))
    layout = build_layout(layout_cfg, seed * 1000 + index)
    world = build_scene(
        layout.map, layout.seabed, layout_cfg, cfg.sim.sensors.world, rng, threads=1
    )

    def sonar_factory():
        default = cfg.sim.sensors.sonar
        sonar_cfg = default.model_copy(
            update={
                # Log-uniform from a quarter to twice the simulator's default gain.
                "gain": float(default.gain * np.exp(rng.uniform(np.log(0.25), np.log(2.0)))),
                "speckle_looks": float(rng.uniform(0.8, 2.0)),
                "noise_floor": float(rng.uniform(0.012, 0.035)),
                "tvg_residual_db_per_m": float(rng.uniform(-1.2, 0.0)),
            }
        )
        return SonarSensor(world, sonar_cfg, cfg.mission.topics.sonar_image, rng)

    return world, layout.seabed, sonar_factory


def _field_runs(world) -> list:
    return [r for i, r in enumerate(world.gt_map.pipe_runs) if i not in world.sewer_runs]


def _structure_xy(world) -> np.ndarray:
    """Points every 0.1 m along every run (sewer too), the point features and the net."""
    points = []
    for run in world.gt_map.pipe_runs:
        s = np.arange(0.0, run.length_m + 0.1, 0.1)
        points.append(run.p0_world[:2] + s[:, None] * run.direction_world[:2])
    points.append(np.array([p.p_world[:2] for p in world.gt_map.points]))
    for panel in world.gt_map.planes:
        points.append(np.asarray(panel.center_world)[None, :2])
    return np.concatenate(points)


def _pipe_free_pose(
    structure: np.ndarray, rng: np.random.Generator, attempts: int = 200
) -> tuple[np.ndarray, float] | None:
    """A position and heading whose fan holds none of the ``structure`` points (seabed and
    rocks only), drawn around the layout; None when no draw succeeds."""
    low, high = structure.min(axis=0) - 6.0, structure.max(axis=0) + 6.0
    for _ in range(attempts):
        position = rng.uniform(low, high)
        heading = float(rng.uniform(-np.pi, np.pi))
        offset = structure - position
        bearing = np.arctan2(offset[:, 1], offset[:, 0]) - heading
        bearing = (bearing + np.pi) % (2 * np.pi) - np.pi
        in_fan = (np.linalg.norm(offset, axis=1) < FAN_RANGE_M) & (
            np.abs(bearing) < FAN_HALF_ANGLE_RAD
        )
        if not in_fan.any():
            return position, heading
    return None


def _ping(cfg, world, seabed, sonar_factory, pipe_free: bool, rng: np.random.Generator):
    """One ping from a random pose: looking at a pipe, or (``pipe_free``) at seabed and rocks
    with no structure in the fan. None when the draw did not give what was asked."""
    base_T_sonar = cfg.rig.base_T("sonar")
    structure = _structure_xy(world)
    if pipe_free:
        pose = _pipe_free_pose(structure, rng)
        if pose is None:
            return None
        position, heading = pose
    else:
        runs = _field_runs(world)
        run = runs[int(rng.integers(len(runs)))]
        target = run.p0_world[:2] + rng.uniform(0.2, 0.8) * run.length_m * run.direction_world[:2]
        along = np.arctan2(run.direction_world[1], run.direction_world[0])
        heading = along + rng.choice([0.0, np.pi]) + rng.uniform(-1.2, 1.2)
        ahead = rng.uniform(2.5, 6.5)
        position = target - ahead * np.array([np.cos(heading), np.sin(heading)])
        position += rng.uniform(-1.0, 1.0) * np.array([-np.sin(heading), np.cos(heading)])
    altitude = float(rng.uniform(1.0, 2.5))
    roll, pitch = rng.uniform(-0.035, 0.035, 2)
    world_T_base = np.eye(4)
    world_T_base[:3, :3] = Rotation.from_euler("xyz", [roll, pitch, heading]).as_matrix()
    ground = float(seabed.height(*position))
    world_T_base[:3, 3] = [position[0], position[1], ground + altitude]
    world_T_sonar = world_T_base @ base_T_sonar
    sonar = sonar_factory()
    rendered = sonar.render(world_T_sonar, 0)
    if rendered is None:
        return None
    labels = rendered.preview["labels"]
    labelled_structure = np.isin(labels, STRUCTURE_CLASSES).any()
    if pipe_free == bool(labelled_structure):
        return None
    sonar_T_world = np.linalg.inv(world_T_sonar)
    runs_sonar = tuple(
        (
            sonar_T_world[:3, :3] @ run.p0_world + sonar_T_world[:3, 3],
            sonar_T_world[:3, :3] @ run.p1_world + sonar_T_world[:3, 3],
            float(run.diameter_m),
        )
        for run in _field_runs(world)
    )
    sensor = cfg.sim.sensors.sonar
    from sim.sensors.sonar import SONAR_MODELS

    return SonarSample(
        intensity=np.ascontiguousarray(rendered.preview["intensity"]),
        labels=np.ascontiguousarray(labels),
        ranges_m=np.asarray(rendered.preview["ranges"], float),
        azimuths_rad=np.asarray(rendered.preview["azimuths"], float),
        elevation_aperture_rad=float(SONAR_MODELS[sensor.model].vertical_rad),
        altitude_m=altitude,
        roll_rad=float(roll),
        pitch_rad=float(pitch),
        runs_sonar=runs_sonar,
    )


def _segment_distances(xy: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    ab = b - a
    t = np.clip(((xy - a) @ ab) / max(float(ab @ ab), 1e-12), 0.0, 1.0)
    return np.linalg.norm(xy - (a + t[:, None] * ab), axis=1)


def trace_errors(
    trace_xy: np.ndarray, runs_level: list[tuple[np.ndarray, np.ndarray]]
) -> tuple[float | None, float | None, bool]:
    """(direction error deg, lateral error at 3 m or None, matched) of one trace against the
    ground-truth runs (levelled-plane segments): the run nearest to most samples."""
    distances = np.stack([_segment_distances(trace_xy, a, b) for a, b in runs_level])
    votes = np.bincount(np.argmin(distances, axis=0), minlength=len(runs_level))
    run = int(np.argmax(votes))
    if np.median(distances[run]) > MATCH_M:
        return None, None, False
    a, b = runs_level[run]
    axis = (b - a) / np.linalg.norm(b - a)
    centred = trace_xy - trace_xy.mean(axis=0)
    direction = np.linalg.svd(centred, full_matrices=False)[2][0]
    error_deg = float(np.degrees(np.arccos(min(1.0, abs(float(direction @ axis))))))
    ground = np.linalg.norm(trace_xy, axis=1)
    lateral = None
    if ground.min() <= 3.5 and ground.max() >= 2.5:
        # The trace point at 3 m ground range, interpolated along the samples.
        dense = np.linspace(0.0, 1.0, 200)
        s = np.linspace(0.0, 1.0, len(trace_xy))
        path = np.column_stack([np.interp(dense, s, trace_xy[:, k]) for k in range(2)])
        at = path[np.argmin(np.abs(np.linalg.norm(path, axis=1) - 3.0))]
        offset = at - a
        lateral = float(abs(offset[0] * axis[1] - offset[1] * axis[0]))
    return error_deg, lateral, True
