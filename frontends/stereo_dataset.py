"""Labelled stereo clouds from the simulator, with domain randomisation (training and the
held-out test set of ``benchmarks/stereo.py``).

Each world is a simulator layout (``sim.layout.build_world``) with its own pipe diameters,
run lengths, seabed relief and rocks, meshed into the simulator's ray-cast scene and seen by
its stereo rig (``sim.sensors.stereo.StereoSensor``, public API) from poses over valves,
fittings, runs and bare seabed, at 0.9-2.4 m. Randomised per world (simulator config): pipe
diameters, relief, rock count and size, disparity noise, pixel stride (density), matching
failure on weakly textured surfaces (gaps), exposure, water colour. Randomised per cloud (on
the points): background appearance (sand as simulated; rock fields; a flat plastic sheet of one
colour as in seed 000's pool), a colour gain and desaturation of the whole cloud, now and then
a repainted pipe, range jitter, holes and speckle. The test split draws its worlds from other
seeds and its appearance from shifted ranges (noisier, other sheet colours), as seed 000's
T_EXTRA is unseen layouts, backgrounds and conditions.

Training worlds also hold the hard negatives of a pipe detector that real seabeds are full of
and the round rocks are not: elongated rocks and ridges (2-6 times longer than wide, some as
narrow as a pipe, any heading), sand ripples, rocks of the pipe's colour; half of their clouds
have their ranges averaged over a block matcher's window (rounded profiles, fattened edges);
and their cameras look at bare seabed more often. The test split has none of these: it is the
benchmark, drawn as before.

Labels are seed 000's classes (0 background, 1 pipe with its fittings, 2 valve).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation
from tqdm import tqdm

BACKGROUND, PIPE, VALVE = 0, 1, 2
TRAIN_SEED_BASE = 1000  # world seeds: training 1000 + 100 * seed + k, test 9000 + 100 * seed + k
TEST_SEED_BASE = 9000


@dataclass
class StereoSample:
    """One simulated cloud (stereo optical frame) with its labels and ground truth."""

    xyz: np.ndarray  # (N, 3) float32, m
    rgb: np.ndarray  # (N, 3) float32, 0-1
    labels: np.ndarray  # (N,) uint8, seed 000's classes
    true_runs: list[tuple[np.ndarray, np.ndarray, np.ndarray]]  # visible (p0, p1, direction)
    true_valves: list[tuple[np.ndarray, np.ndarray, str]]  # (centre, axis, valve type)


def seed000_classes(sim_class: np.ndarray) -> np.ndarray:
    """Simulator label codes to seed 000's classes: fittings (elbows, tees, end caps) are pipe,
    as in seed 000's labelling."""
    from sim.sensors.labels import LabelClass

    classes = np.zeros(len(sim_class), np.uint8)
    classes[np.isin(sim_class, [LabelClass.PIPE, LabelClass.ELBOW, LabelClass.TEE,
                                LabelClass.PIPE_END])] = PIPE
    classes[sim_class == LabelClass.VALVE] = VALVE
    return classes


def visible_runs(sim_class, instance, xyz, gt_map, sensor_T_world, min_points: int) -> list:
    """The true pipe runs seen in a cloud as (p0, p1, direction) in the sensor frame: each
    run's axis over the extent of its labelled points and of the fittings at its ends (elbow,
    tee, end cap: pipe in seed 000's labels, and a straight portion of its chains runs up to
    the bend), within the run's node-to-node length. What seed 000's annotators drew."""
    from sim.sensors.labels import LabelClass

    out = []
    pipe = sim_class == LabelClass.PIPE
    fitting = np.isin(sim_class, [LabelClass.ELBOW, LabelClass.TEE, LabelClass.PIPE_END])
    index = {p.id: k + 1 for k, p in enumerate(gt_map.points)}  # point id -> label instance
    for run_instance in np.unique(instance[pipe]):
        mask = pipe & (instance == run_instance)
        if mask.sum() < min_points:
            continue
        run = gt_map.pipe_runs[int(run_instance) - 1]
        nodes = [index[n] for n in (run.node0, run.node1) if n in index]
        mask |= fitting & np.isin(instance, nodes)
        a = sensor_T_world[:3, :3] @ run.p0_world + sensor_T_world[:3, 3]
        d = sensor_T_world[:3, :3] @ run.direction_world
        t = np.clip((xyz[mask] - a) @ d, 0.0, run.length_m)
        out.append((a + t.min() * d, a + t.max() * d, d))
    return out


def visible_valves(sim_class, instance, gt_map, sensor_T_world, min_points: int) -> list:
    """The true valves seen in a cloud: (centre, axis, type) in the sensor frame."""
    from sim.sensors.labels import LabelClass

    out = []
    valve = sim_class == LabelClass.VALVE
    for valve_instance in np.unique(instance[valve]):
        if np.sum(valve & (instance == valve_instance)) < min_points:
            continue
        point = gt_map.points[int(valve_instance) - 1]
        axis = sensor_T_world[:3, :3] @ np.asarray(point.attributes["axis_world"], float)
        out.append((sensor_T_world[:3, :3] @ point.p_world + sensor_T_world[:3, 3], axis,
                    point.attributes["valve_type"]))
    return out


def _rotation_z(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _world_config(rng: np.random.Generator, test: bool):
    """The simulator config of one world: layout, seabed and rig drawn at random."""
    from slam.config import load_config

    cfg = load_config(None)
    world, sensors = cfg.sim.world, cfg.sim.sensors
    # Pipes of 6 cm (seed 000's pool PVC) to 22 cm (a pipeline).
    trunk = float(rng.uniform(0.06, 0.22))
    world.pipes.trunk_diameter_m = trunk
    world.pipes.branch_diameter_m = float(rng.uniform(0.05, trunk))
    world.pipes.spur_diameter_m = float(rng.uniform(0.05, trunk))
    world.pipes.length_jitter = 0.3
    flat = rng.random() < 0.25  # a pool floor: flat, no rocks (the plastic sheet)
    world.seabed.relief_amplitude_m = 0.0 if flat else float(rng.uniform(0.02, 0.2))
    world.seabed.rock_count = 0 if flat else int(rng.integers(10, 120))
    world.seabed.rock_radius_m = (0.04, float(rng.uniform(0.15, 0.45)))
    world.seabed.rock_clearance_m = float(rng.uniform(0.0, 0.4))
    stereo = sensors.stereo
    # Training spans a wider noise range than any split is tested on (randomisation); the
    # test split stays shifted towards the noisy end.
    stereo.disparity_noise_px = float(rng.uniform(0.2, 0.45) if test else rng.uniform(0.05, 0.5))
    stereo.pixel_stride = int(rng.integers(3, 6))
    stereo.low_texture_failure = float(rng.uniform(0.1, 0.6))
    stereo.failure_blob_m = float(rng.uniform(0.03, 0.1))
    stereo.exposure = float(rng.uniform(0.12, 0.35))
    stereo.min_points = 2000
    sensors.water.attenuation_rgb_per_m = tuple(float(a) for a in rng.uniform(0.03, 0.35, 3))
    sensors.water.backscatter_rgb = tuple(float(b) for b in rng.uniform(0.0, 0.18, 3))
    if not test and not flat:
        # Hard negatives of a pipe detector, common on real seabeds and absent from the round
        # rocks: elongated rocks and ridges (some as wide as a pipe) and sand ripples. Training
        # only: the test split's worlds stay as they were.
        seabed = world.seabed
        seabed.ridge_count = int(rng.integers(10, 100)) if rng.random() < 0.8 else 0
        seabed.ridge_width_m = (0.05, float(rng.uniform(0.25, 0.6)))
        if rng.random() < 0.35:
            seabed.ripple_amplitude_m = float(rng.uniform(0.005, 0.03))
            seabed.ripple_wavelength_m = float(rng.uniform(0.2, 0.8))
            # Six mesh cells a ripple wavelength, so the ray caster sees them.
            sensors.world.seabed_cell_m = min(sensors.world.seabed_cell_m,
                                              seabed.ripple_wavelength_m / 6.0)
    return cfg, flat


# Where the cameras look, as cumulative shares of valves, fittings and ends, runs (the rest:
# anywhere over the field). Training looks at bare seabed more often than the test split does:
# real dives see long stretches of it, and a network that rarely sees a frame without a pipe
# learns to find one in every frame.
TEST_VIEWS = (0.4, 0.6, 0.9)
TRAIN_VIEWS = (0.35, 0.5, 0.75)


def _poses(gt_map, seabed, rng: np.random.Generator, count: int,
           views: tuple[float, float, float]) -> list[np.ndarray]:
    """world_T_sensor (optical frame, looking down) over valves, fittings and ends, along runs
    and anywhere over the field, in the cumulative shares ``views``."""
    from frontends.observations import PointKind

    runs = [r for r in gt_map.pipe_runs if not r.id.startswith("sewer")]
    nodes = {n for r in runs for n in (r.node0, r.node1)}
    valves = [p.p_world for p in gt_map.points if p.kind == PointKind.VALVE]
    fittings = [p.p_world for p in gt_map.points if p.id in nodes
                and p.kind in (PointKind.ELBOW, PointKind.TEE, PointKind.PIPE_END)]
    ends = np.array([r.p0_world for r in runs] + [r.p1_world for r in runs])
    low, high = ends[:, :2].min(0) - 1.0, ends[:, :2].max(0) + 1.0
    poses = []
    for _ in range(count):
        pick = rng.random()
        if pick < views[0]:
            target = valves[int(rng.integers(len(valves)))]
        elif pick < views[1]:
            target = fittings[int(rng.integers(len(fittings)))]
        elif pick < views[2]:
            run = runs[int(rng.integers(len(runs)))]
            target = run.p0_world + rng.uniform(0, 1) * (run.p1_world - run.p0_world)
        else:
            xy = rng.uniform(low, high)
            target = np.array([xy[0], xy[1], float(seabed.height(*xy))])
        target = np.asarray(target, float) + np.r_[rng.normal(0.0, 0.3, 2), 0.0]
        # Optical frame looking down (z to the seabed), any heading, a few degrees of tilt.
        down = np.diag([1.0, -1.0, -1.0]) @ _rotation_z(rng.uniform(0, 2 * np.pi))
        tilt = rng.normal(0.0, np.radians(5.0), 2)
        rotation = Rotation.from_rotvec([tilt[0], tilt[1], 0.0]).as_matrix() @ down
        pose = np.eye(4)
        pose[:3, :3] = rotation
        pose[:3, 3] = target - rotation[:, 2] * rng.uniform(0.9, 2.4)
        poses.append(pose)
    return poses


def _matching_window(xyz: np.ndarray, k: int) -> np.ndarray:
    """Every point's range averaged over its ``k`` nearest in the image, as a block matcher's
    window does (the rig model matches per pixel): edges fattened into the background, a pipe's
    profile and small relief rounded off, as in real stereo clouds."""
    image = xyz[:, :2] / xyz[:, 2:3]
    _, idx = cKDTree(image).query(image, k)
    return xyz * (xyz[idx, 2].mean(axis=1) / xyz[:, 2])[:, None]


def _appearance(xyz, rgb, labels, rock, flat: bool, rng: np.random.Generator, test: bool):
    """Cloud-level randomisation of colour, background, range noise, holes and speckle; returns
    the new (xyz, rgb, labels). ``rock``: each point's rock instance (0: not a rock)."""
    rgb = rgb.copy()
    background = labels == BACKGROUND
    if flat or rng.random() < 0.1:
        # A plastic sheet: one colour, a little shading. The test split's colours are others.
        colour = rng.uniform(0.0, 1.0, 3) if not test else rng.permutation([0.9, 0.3, 0.05])
        shade = rng.uniform(0.7, 1.0) + 0.05 * rng.normal(size=(int(background.sum()), 1))
        rgb[background] = np.clip(colour * shade, 0.0, 1.0)
    pipe = labels == PIPE
    if rng.random() < 0.25:
        # A pipe of another paint: its hue rotated.
        rgb[pipe] = np.roll(rgb[pipe], int(rng.integers(1, 3)), axis=1)
    if not test and rock.any() and rng.random() < 0.3:
        # Rocks of the pipe's colour (growth, stains, a painted pipe's twin): colour alone does
        # not tell a pipe. Training only, as every change of the test split's draws.
        target = np.median(rgb[pipe], axis=0) if pipe.sum() > 20 else rng.uniform(0.0, 1.0, 3)
        ids = np.unique(rock[rock > 0])
        painted = np.isin(rock, ids[rng.random(len(ids)) < 0.6])
        painted |= rock == ids[0]  # at least one
        brightness = rgb[painted].mean(1, keepdims=True)
        scale = brightness / max(float(np.median(brightness)), 1e-3)
        rgb[painted] = np.clip(target * scale * rng.uniform(0.8, 1.2, 3), 0.0, 1.0)
    gain = rng.uniform(0.6, 1.5, 3) * rng.uniform(0.5, 1.6)
    rgb = rgb * gain
    grey = rng.uniform(0.0, 0.7)
    rgb = np.clip((1 - grey) * rgb + grey * rgb.mean(1, keepdims=True), 0.0, 1.0)
    # Range jitter along the ray (matching noise beyond the rig model).
    sigma = rng.uniform(0.0, 0.012 if not test else 0.01)
    xyz = xyz * (1.0 + sigma * rng.normal(size=(len(xyz), 1)) / np.maximum(xyz[:, 2:3], 0.3))
    if not test and rng.random() < 0.5:
        xyz = _matching_window(xyz, int(rng.integers(4, 30)))
    keep = np.ones(len(xyz), bool)
    for _ in range(int(rng.integers(0, 6))):
        centre = xyz[int(rng.integers(len(xyz)))]
        keep &= np.linalg.norm(xyz - centre, axis=1) > rng.uniform(0.02, 0.12)
    xyz, rgb, labels = xyz[keep], rgb[keep], labels[keep]
    speckle = int(len(xyz) * rng.uniform(0.0, 0.01))
    if speckle:
        pick = rng.integers(0, len(xyz), speckle)
        xyz = np.concatenate([xyz, xyz[pick] * rng.uniform(0.6, 0.98, (speckle, 1))])
        rgb = np.concatenate([rgb, rng.uniform(0.0, 1.0, (speckle, 3))])
        labels = np.concatenate([labels, np.zeros(speckle, np.uint8)])
    return xyz.astype(np.float32), rgb.astype(np.float32), labels


def generate(seed: int, worlds: int, per_world: int, test: bool = False, first_world: int = 0,
             min_points: tuple[int, int] = (50, 30)) -> list[StereoSample]:
    """``worlds`` x ``per_world`` labelled clouds (fewer where a pose sees nothing) of worlds
    ``first_world``... ; the training split from world seeds 1000 + 100 seed + k, the test
    split (shifted appearance) from 9000 + 100 seed + k. ``min_points`` (pipe, valve):
    smallest ground-truth run / valve listed in ``true_runs`` / ``true_valves``."""
    from frontends.pointcloud_io import cloud_from_pointcloud2
    from sim.layout import build_world as build_layout
    from sim.sensors.labels import LabelClass
    from sim.sensors.stereo import StereoSensor
    from sim.sensors.world import build_world as build_scene
    from slam.mission import pointcloud2_to_array

    base = TEST_SEED_BASE if test else TRAIN_SEED_BASE
    samples: list[StereoSample] = []
    progress = tqdm(total=worlds * per_world, desc="stereo clouds", leave=False)
    for k in range(first_world, first_world + worlds):
        world_seed = base + 100 * seed + k
        rng = np.random.default_rng(world_seed)
        cfg, flat = _world_config(rng, test)
        world = build_layout(cfg.sim.world, world_seed)
        scene = build_scene(world.map, world.seabed, cfg.sim.world, cfg.sim.sensors.world,
                            np.random.default_rng(world_seed), 1)
        sensor = StereoSensor(scene, cfg.sim.sensors.stereo, cfg.sim.sensors.water,
                              "/stereo/points", np.random.default_rng(world_seed + 1))
        for index, world_T_sensor in enumerate(_poses(world.map, world.seabed, rng, per_world,
                                                      TEST_VIEWS if test else TRAIN_VIEWS)):
            progress.update()
            sensor.begin_frame(index)
            rendered = sensor.render(world_T_sensor, index)
            if rendered is None:
                continue
            cloud = cloud_from_pointcloud2(rendered.messages[0][2])
            label = pointcloud2_to_array(rendered.messages[1][2])
            sim_class, instance = np.asarray(label["class"]), np.asarray(label["instance"])
            sensor_T_world = np.linalg.inv(world_T_sensor)
            true_runs = visible_runs(sim_class, instance, cloud.xyz, world.map, sensor_T_world,
                                     min_points[0])
            true_valves = visible_valves(sim_class, instance, world.map, sensor_T_world,
                                         min_points[1])
            rock = np.where(sim_class == LabelClass.ROCK, instance, 0)
            xyz, rgb, labels = _appearance(cloud.xyz, cloud.rgb, seed000_classes(sim_class),
                                           rock, flat, rng, test)
            samples.append(StereoSample(xyz, rgb, labels, true_runs, true_valves))
    progress.close()
    return samples
