"""Information Extraction Algorithm (IEA) of seed 000, on a labelled point cloud.

Steps (defaults from the authors' public code, see ``StereoConfig``):

1. instances: region growing of pipe and valve points (grow radius 0.04 m; pipes > 50
   points, valves > 30);
2. every valve takes the pipe points within 0.1 m of its centre (its body often looks like a
   pipe);
3. valve type and orientation: registration against the 2-way / 3-way valve models (scaled
   to the widest pipe the valve touches, as the larger of its cylinder's and its silhouette's
   widths) from 32 yaw starts (ICP threshold 0.015 m for a 6 cm pipe, fitness >= 0.4), on the
   cloud within the models' reach whatever its labels; a valve that registers worse is dropped
   and its points go back to their pipes, as do the points it took beyond its body along the
   pipe; a valve kept takes the points on its registered model short of the joined pipes;
4. pipe skeletons: each pipe instance voxelised (0.008 m for a 6 cm pipe, coarser in
   proportion on wider ones) and flattened into its plane, closed (6x6) and opened (2x2),
   thinned; chains of >= 8 voxels between ends and junctions; junctions are connections
   (tees);
5. elbows where a chain bends more than 60 degrees over 10 voxels either side, and where a
   piece strays from its chord by more than the pipe's width with its two sides more than the
   union angle apart (a 45-degree elbow); the chain is cut there into straight runs, each along
   the principal axis of its points; an instance too short for a chain is one run;
6. runs of one pipe (across instances too) whose ends are within 0.15 m and directions within
   15 degrees are one run (a piece too short to have a direction joins a run whose axis runs
   through it), lengthened over clusters too small for instances that lie in line (and united
   again where they now meet), and joined across a longer stretch the labels missed where the
   cloud shows the pipe all along it (no hole, no valve); then cut again at valves and at tees
   (junctions where runs of two directions meet, and runs ending on another's side; none at a
   valve, nor elbows: a valve labelled pipe makes skeleton junctions and bends); elbows and
   tees moved to where the runs' axes meet (an elbow no two runs of two directions reach is
   dropped); run ends at an elbow or tee taken to it, free ends to where the pipe's points
   along the axis stop; before the cut, valves the segmentation missed (a run drawn through
   them): where the cloud around a run bulges to a valve body's width (measured on the pipe as
   the cloud shows it, any labels; on one flank, with the stem over the axis, where the other
   is unseen), the valve models registered there as to a labelled valve (step 3), and a
   labelled valve on a run the cloud shows plain there (no body beside it) dropped; run ends at
   a valve seen whole taken back to where its points begin; free ends of two instances' runs
   meeting where their axes cross are an elbow;
7. each straight run: its axis (the segmentation's cylinder, else a circle as wide as the
   points' silhouette fitted to them, short of the wider fittings at its ends and of the
   other pipes at a junction; an instance without a cylinder whose points lie along one line
   is one run along their principal axis), length, grip point;
8. valve direction refined from the pipes near it (one pipe: its direction; two or three with
   two parallel: theirs); three pipes make a 3-way valve, else the type is read from the cloud:
   a pipe leaving the valve square to its refined axis makes it 3-way; a centre registered
   more than a quarter diameter off its pipe's axis is taken onto it.
"""

from __future__ import annotations

import contextlib
import itertools
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np
from scipy import ndimage
from scipy.spatial import cKDTree

from frontends.config import StereoConfig
from frontends.segmentation import (
    PIPE,
    VALVE,
    Cylinder,
    _basis,
    _cross,
    downsample,
    principal_axis,
    radius_components,
    shell_tolerance,
)
from frontends.skeleton import bends, flatten, prune, skeleton_chains, thin
from frontends.valve_models import VALVE_TYPES, load_valve_model, valve_model_points

REFERENCE_DIAMETER_M = 0.06  # pipe diameter the seed's 0.015 m ICP threshold was set for
VALVE_HALF_LENGTH = 1.0  # a valve body's reach along its flow axis, in pipe diameters (models)
# Points within a diameter of a gap's axis in each slice a diameter long for the cloud to show
# the pipe there (as many as a profile strip needs, :func:`_raised_profile`).
GAP_MIN_SLICE_POINTS = 5
# A registered valve centre farther off its pipe's axis (in pipe diameters) is taken onto it.
VALVE_MAX_AXIS_OFFSET = 0.25
# The valve models' body radius and a 3-way valve's port reach from the axis, in pipe
# diameters (``sim.sensors.world_pipes._valve``); and the farthest model point from the
# centroid of its points (the lever's tip and the body's ends: 1.6 diameters).
BODY_RADIUS = 0.75
PORT_REACH = 1.0
MODEL_REACH = 1.6
# A valve body across a run, in pipe diameters: the models' body is 1.5 diameters wide, a
# pipe's silhouette one. The pipe's top is the points within TOP_HALF_WIDTH of its axis (its
# flanks fall away towards half a diameter); a body's flanks are the points between
# FLANK_INNER (past a pipe's flank and its noise) and BODY_HALF_WIDTH (the body's 0.75 and
# a margin) out, FLANK_MIN_HEIGHT above the axis (the seabed beside a pipe lies below it).
TOP_HALF_WIDTH = 0.4
FLANK_INNER = 0.58
BODY_HALF_WIDTH = 0.8
FLANK_MIN_HEIGHT = 0.15
# A stem and handle stand over a valve's axis higher than its body's top (0.75 diameters).
STEM_MIN_HEIGHT = 0.9
# The cloud's profile across a run (``_raised_profile``): strips a twelfth of the run's
# diameter wide (a 6 cm pipe's 5 mm: finer than its edge noise gains nothing, coarser blurs
# the edges), 1.5 diameters either side of the axis (a body's width and the seabed beside it).
PROFILE_STRIPS_PER_DIAMETER = 12
PROFILE_HALF_SPAN = 1.5
# Points spread evenly across a pipe's silhouette (a downward rig samples the image evenly)
# lie on average pi/4 of its radius above its axis, towards the sensor.
CENTROID_DEPTH = np.pi / 4.0


@dataclass
class PipeRun3D:
    """A straight pipe run found in one cloud (sensor frame)."""

    p0: np.ndarray  # (3,) axis point at end 0
    p1: np.ndarray  # (3,) axis point at end 1
    diameter_m: float
    instance: int
    ends: list[str] = field(default_factory=lambda: ["cut", "cut"])  # PipeEnd values

    @property
    def length_m(self) -> float:
        """Distance between the ends."""
        return float(np.linalg.norm(self.p1 - self.p0))

    @property
    def direction(self) -> np.ndarray:
        """Unit vector from end 0 to end 1."""
        return (self.p1 - self.p0) / max(self.length_m, 1e-12)

    def grip_point(self, fraction: float) -> np.ndarray:
        """The point at ``fraction`` of the run's length from end 0."""
        return self.p0 + fraction * (self.p1 - self.p0)


@dataclass
class Valve3D:
    """A registered valve: centre, flow axis (unit), type and registration fitness."""

    centre: np.ndarray
    axis: np.ndarray
    valve_type: str
    fitness: float
    rmse_m: float
    points: np.ndarray  # indices into the cloud
    instance: int = -1  # its instance id in ``Extraction.instances``
    diameter_m: float = 0.0  # of the pipe it sits on (its model's scale)


@dataclass
class Extraction:
    """Everything the IEA found in one cloud (sensor frame)."""

    runs: list[PipeRun3D]
    valves: list[Valve3D]
    elbows: list[np.ndarray]
    tees: list[np.ndarray]
    pipe_ends: list[np.ndarray]
    instances: np.ndarray  # (N,) instance id per point, -1 none; pipes and valves
    instance_class: dict[int, int]  # instance id -> PIPE | VALVE

    def point_labels(self) -> np.ndarray:
        """Per-point class after the IEA (0 background, PIPE, VALVE): the segmentation's
        labels with too-small clusters dropped and valve bodies taken from the pipes."""
        classes = np.zeros(max(self.instance_class, default=-1) + 2, np.uint8)
        for k, cls in self.instance_class.items():
            classes[k] = cls
        return classes[self.instances]  # instance -1 reads the trailing 0


# ------------------------------------------------------------------------------ instances


def region_grow(xyz: np.ndarray, idx: np.ndarray, cfg: StereoConfig, min_points: int):
    """Instances of the points ``idx``: connected within the grow radius, on a voxel grid of
    a quarter of it (for speed), each with at least ``min_points`` points."""
    if len(idx) == 0:
        return []
    voxel = cfg.grow_radius_m / 4.0
    reps, inverse = downsample(xyz[idx], voxel, return_inverse=True)
    point_label = radius_components(xyz[idx][reps], cfg.grow_radius_m)[inverse]
    counts = np.bincount(point_label)
    return [idx[point_label == k] for k in np.flatnonzero(counts >= min_points)]


# ------------------------------------------------------------------------------ valves


def _rotation_about(axis: np.ndarray, angle: float) -> np.ndarray:
    axis = axis / np.linalg.norm(axis)
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * k @ k


def threshold_voxel(diameter: float, cfg: StereoConfig) -> float:
    """Voxel the valve points are thinned to before registration: a third of the ICP threshold
    (finer adds cost, not accuracy)."""
    return cfg.valve_icp_threshold_m * max(1.0, diameter / REFERENCE_DIAMETER_M) / 3.0


@contextlib.contextmanager
def _one_open3d_thread():
    """open3d's CPU work runs on TBB threads (``OMP_NUM_THREADS`` does not limit them), whose
    partial sums are added in a varying order: ICP's result then differs in its last bits
    from one call to the next, and a valve near a decision threshold flips between runs. One
    thread for the registration makes it reproducible; the setting is restored after it."""
    import open3d as o3d

    threads = o3d.utility.get_max_threads()
    o3d.utility.set_max_threads(1)
    try:
        yield
    finally:
        o3d.utility.set_max_threads(threads)


def register_valve(
    points: np.ndarray, up: np.ndarray, diameter: float, cfg: StereoConfig,
    labelled: np.ndarray | None = None, support: np.ndarray | None = None,
) -> tuple[str, np.ndarray, float, float]:
    """Best (valve type, 4x4 sensor_T_model, fitness, rmse) of the models against ``points``;
    ``labelled`` (default: all of them) are the ones the segmentation called valve, which the
    model must explain (pipe points taken near a valve run on past its ports), and ``support``
    (a mask of ``points``, default all) those that must explain the model (the seabed and
    clutter the registration sees around a valve explain a model on a pipe's top as well as
    a body).

    Every model, scaled to ``diameter``, starts at the points' centroid with its stem along
    ``up`` at each of the yaw steps; all starts are scored by their fraction of model points
    within the threshold, and ICP refines each model's best (scoring every start by ICP as the seed
    does costs 64 ICP runs a valve for the same answer).
    """
    import open3d as o3d

    labelled = points if labelled is None else labelled
    keep = downsample(points, threshold_voxel(diameter, cfg))
    support_tree = None if support is None else cKDTree(points[keep[support[keep]]])
    points = points[keep]
    threshold = cfg.valve_icp_threshold_m * max(1.0, diameter / REFERENCE_DIAMETER_M)
    tree = cKDTree(points)
    centroid = points.mean(0)
    x0, _ = _basis(up)
    # A model frame with z along `up` and x along a reference direction square to it.
    base = np.column_stack([x0, _cross(up, x0), up])
    starts = []
    angles = 2.0 * np.pi * np.arange(cfg.valve_yaw_steps) / cfg.valve_yaw_steps
    rotations = np.stack([_rotation_about(up, a) @ base for a in angles])  # (S, 3, 3)
    for valve_type in VALVE_TYPES:
        model = load_valve_model(valve_type)[::8] * diameter  # an eighth scores the starts
        moved = np.einsum("sij,nj->sni", rotations, model)
        translations = centroid - moved.mean(1)
        dist, _ = tree.query((moved + translations[:, None]).reshape(-1, 3),
                             distance_upper_bound=threshold)
        scores = np.isfinite(dist).reshape(len(angles), -1).mean(1)
        for rotation, translation, score in zip(rotations, translations, scores, strict=True):
            transform = np.eye(4)
            transform[:3, :3], transform[:3, 3] = rotation, translation
            starts.append((float(score), valve_type, transform))
    # The best start of each model: the models differ only in the 3-way port, so the best two
    # starts overall are often one model at two yaws and the other model never gets refined.
    starts = [max((s for s in starts if s[1] == t), key=lambda s: s[0]) for t in VALVE_TYPES]
    target = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    best = ("2way", np.eye(4), 0.0, np.inf)
    with _one_open3d_thread():
        for _, valve_type, transform in starts:
            source = o3d.geometry.PointCloud(  # half the model: the same fit at half the cost
                o3d.utility.Vector3dVector(load_valve_model(valve_type)[::2] * diameter)
            )
            result = o3d.pipelines.registration.registration_icp(
                source, target, threshold, transform,
                o3d.pipelines.registration.TransformationEstimationPointToPoint(),
                o3d.pipelines.registration.ICPConvergenceCriteria(max_iteration=40),
            )
            # Two-sided fitness: the model must explain the valve-labelled points as well as they
            # the model, or any blob larger than a valve (a rock by a pipe) would score high.
            moved = np.asarray(source.transform(result.transformation).points)
            back, _ = cKDTree(moved).query(labelled, distance_upper_bound=threshold)
            forth = result.fitness if support_tree is None else np.isfinite(
                support_tree.query(moved, distance_upper_bound=threshold)[0]).mean()
            fitness = min(float(forth), float(np.isfinite(back).mean()))
            if fitness > best[2]:
                best = (valve_type, np.asarray(result.transformation), fitness,
                        float(result.inlier_rmse))
    return best


# ------------------------------------------------------------------------------ pipe runs


def _silhouette_radius(points: np.ndarray, direction: np.ndarray, cfg: StereoConfig) -> float:
    """Half the visible width of a straight run's points across ``direction`` (square to the
    sensor's ray), within the pipe radius range: a downward rig samples the image evenly, so
    the points spread evenly across the silhouette (one diameter wide), whose 5-95 % span is
    0.9 of the diameter."""
    centroid = points.mean(0)
    across = _cross(direction, centroid / np.linalg.norm(centroid))
    across /= max(np.linalg.norm(across), 1e-12)
    spread = np.percentile((points - centroid) @ across, [5.0, 95.0])
    return float(np.clip((spread[1] - spread[0]) / 1.8, *cfg.pipe_radius_range_m))


def _fit_centre(q: np.ndarray, radius: float, init: np.ndarray) -> np.ndarray:
    """Centre of the circle of the given ``radius`` through 2-D points ``q``: Gauss-Newton
    from ``init`` on the centre alone (a joint step of centre and radius with the radius then
    clamped moves the centre as if the radius were free: to a narrow noisy arc's too small
    circle, whose centre lies too near the points)."""
    centre = np.asarray(init, float)
    for _ in range(10):
        towards = centre - q
        dist = np.maximum(np.sqrt(np.einsum("ij,ij->i", towards, towards)), 1e-9)
        jac = towards / dist[:, None]
        step = np.linalg.solve(jac.T @ jac + 1e-12 * np.eye(2), jac.T @ (radius - dist))
        centre = centre + step
        if abs(step[0]) + abs(step[1]) < 1e-7:
            break
    return centre


def _axis_of(points: np.ndarray, direction: np.ndarray, cfg: StereoConfig,
             radius: float | None = None):
    """Axis line (point, direction) and diameter of a straight run's points: a circle of the
    given radius, else of the run's visible width, fitted in the plane square to ``direction``
    (the visible points lie on the top of the pipe, a narrow noisy arc: a free circle fit reads
    its radius 15 % off, the silhouette's width 4 %)."""
    centroid = points.mean(0)
    ray = centroid / np.linalg.norm(centroid)
    if radius is None:
        radius = _silhouette_radius(points, direction, cfg)
    # Towards the sensor square to the pipe (an oblique ray's part along the axis moves the
    # point along the pipe, not off it).
    across = ray - (ray @ direction) * direction
    norm = np.linalg.norm(across)
    below = CENTROID_DEPTH * radius * (across / norm if norm > 1e-6 else ray)
    if len(points) < 6:
        return centroid + below, direction, 2.0 * radius
    u, v = _basis(direction)
    q = np.c_[(points - centroid) @ u, (points - centroid) @ v]
    centre = _fit_centre(q, radius, np.array([below @ u, below @ v]))
    if np.linalg.norm(centre) > radius:
        # The centroid of any arc lies inside its circle: the fit ran off (a flat arc).
        return centroid + below, direction, 2.0 * radius
    # The axis lies on the far side of the visible surface from the sensor.
    point = centroid + centre[0] * u + centre[1] * v
    if (point - centroid) @ centroid < 0.0:
        point = centroid - centre[0] * u - centre[1] * v
    return point, direction, 2.0 * radius


def _principal_direction(points: np.ndarray, chain_direction: np.ndarray,
                         width: float) -> np.ndarray:
    """The run's direction: the principal axis of its points when it is well longer than wide
    (the ends of a skeleton chain curl, so the chord between them is off by degrees on a
    short run), else the chain's."""
    centred = points - points.mean(0)
    _, spread, axes = np.linalg.svd(centred, full_matrices=False)
    length = np.sqrt(12.0) * spread[0] / np.sqrt(len(points))  # extent of a uniform run
    if length < 2.0 * width:
        return chain_direction
    return axes[0] if axes[0] @ chain_direction >= 0.0 else -axes[0]


def pipe_runs(xyz: np.ndarray, members: np.ndarray, instance: int, cfg: StereoConfig,
              cylinder: Cylinder | None = None):
    """Straight runs, elbows and connection points of one pipe instance; a run along the
    instance's segmentation ``cylinder`` (if any) takes that cylinder's axis and radius."""
    pts = xyz[members]
    # The seed's voxel, closing and chain lengths are set for its 6 cm pipes: on a wider pipe
    # the same pixel counts need a coarser voxel (else a wide strip thins into many branches).
    voxel = cfg.skeleton_voxel_m * max(
        1.0, _instance_diameter(pts, cfg, cylinder) / REFERENCE_DIAMETER_M)
    flat = flatten(pts, cfg, voxel)
    # Holes smaller than the pipe is wide are matching gaps (they would make skeleton loops);
    # spurs shorter than that are thinning artefacts of the outline.
    width_px = 2.0 * ndimage.distance_transform_edt(flat.image).max()
    holes, n_holes = ndimage.label(ndimage.binary_fill_holes(flat.image) & ~flat.image)
    small = np.flatnonzero(np.bincount(holes.ravel(), minlength=n_holes + 1)[1:]
                           < 4.0 * width_px**2) + 1
    image = flat.image | np.isin(holes, small)
    min_leg = max(cfg.min_chain_voxels, int(np.ceil(width_px)))
    chains, junctions = skeleton_chains(prune(thin(image), min_leg), cfg.min_chain_voxels)
    runs, elbows = [], []
    tree = cKDTree(flat.cell_rc)
    junction_tree = cKDTree(junctions) if len(junctions) else None

    def at_junction(pixel: np.ndarray) -> bool:
        # A chain ending at a junction ends next to one of its pixels.
        return junction_tree is not None and junction_tree.query(pixel)[0] < 1.5
    for chain in chains:
        chain3d = flat.pixel_points(chain)
        # A bend with a leg shorter than the pipe is wide is the chain curling at its end.
        # The skeleton rounds an elbow over about a pipe width: look at least that far.
        lookahead = max(cfg.elbow_lookahead, int(np.ceil(width_px)))
        sharp = [b for b in bends(chain3d, lookahead, cfg.elbow_angle_deg)
                 if min_leg <= b < len(chain) - min_leg]
        # A straight run strays from its chord by less than its width.
        cuts = _straight_cuts(chain3d, [0, *sharp, len(chain) - 1], width_px * voxel,
                              max(min_leg, int(1.5 * width_px)),
                              np.cos(np.radians(cfg.union_angle_deg)))
        elbows += [chain3d[c] for c in cuts[1:-1]]
        for a, b in itertools.pairwise(cuts):
            if b - a + 1 < cfg.min_chain_voxels:
                continue
            direction = chain3d[b] - chain3d[a]
            if np.linalg.norm(direction) < 1e-6:
                continue
            direction /= np.linalg.norm(direction)
            # The run's points: those under its pixels (its width around the chain), short of
            # an elbow cut or a junction (the pixels there reach round the corner into the
            # next run, or into the other pipes).
            near = tree.query_ball_point(chain[a:b + 1], r=cfg.closing_size, return_sorted=False)
            idx = np.unique(np.fromiter(itertools.chain.from_iterable(near), int))
            along = (pts[idx] - chain3d[a]) @ direction
            inside = np.ones(len(idx), bool)
            if a > 0 or at_junction(chain[0]):
                inside &= along >= 0.0
            if b < len(chain) - 1 or at_junction(chain[-1]):
                inside &= along <= (chain3d[b] - chain3d[a]) @ direction
            if inside.sum() < 6:
                continue
            idx = idx[inside]
            # Its direction and axis from its straight pipe alone (a socket or an end cap is
            # wider); its extent from all its points.
            body = idx[_trim_fittings(pts[idx], direction)]
            direction = _principal_direction(pts[body], direction, width_px * voxel)
            parallel = cylinder is not None and abs(cylinder.direction @ direction) > np.cos(
                np.radians(cfg.union_angle_deg))
            if parallel:
                point, direction, diameter = cylinder.point, cylinder.direction, 2 * cylinder.radius
            else:
                radius = None if cylinder is None else cylinder.radius
                point, direction, diameter = _axis_of(pts[body], direction, cfg, radius)
            t = (pts[idx] - point) @ direction
            runs.append(PipeRun3D(point + t.min() * direction, point + t.max() * direction,
                                  diameter, instance))
    tees = list(flat.pixel_points(junctions)) if len(junctions) else []
    return runs, elbows, _merge_points(tees, cfg.grow_radius_m)


def _trim_fittings(points: np.ndarray, direction: np.ndarray, wider: float = 1.25
                   ) -> np.ndarray:
    """Mask of a straight run's points short of the fittings at its ends: slices a quarter of
    its visible width long (across ``direction``, square to the sensor's ray), and at either
    end those wider than ``wider`` times the median slice dropped up to the first plain one
    (a slice too sparse to tell is plain; a run with half its slices so is kept whole): a
    tee's or an elbow's socket and an end cap are pipe in seed 000's labels and wider than
    the pipe (they widen its diameter and tilt its axis)."""
    centroid = points.mean(0)
    across = _cross(direction, centroid / np.linalg.norm(centroid))
    across /= max(np.linalg.norm(across), 1e-12)
    t, lat = (points - centroid) @ direction, (points - centroid) @ across
    step = 0.25 * (np.percentile(lat, 95.0) - np.percentile(lat, 5.0))
    if step <= 0.0 or np.ptp(t) < 8.0 * step:
        return np.ones(len(points), bool)  # too short a run to tell a fitting from its pipe
    slice_of = np.minimum(((t - t.min()) / step).astype(int), int(np.ptp(t) / step))
    count = np.bincount(slice_of)
    # Each slice's 5-95 % width from its points sorted by slice, then across (nearest ranks).
    ordered = lat[np.lexsort((lat, slice_of))]
    start = np.cumsum(count) - count
    widths = np.full(len(count), np.nan)
    dense = count >= 6
    widths[dense] = (ordered[start[dense] + np.round(0.95 * (count[dense] - 1)).astype(int)]
                     - ordered[start[dense] + np.round(0.05 * (count[dense] - 1)).astype(int)])
    if dense.sum() < 0.5 * len(count):
        return np.ones(len(points), bool)  # too sparse a run to tell
    wide = widths > wider * np.nanmedian(widths)
    # The body from the first to the last dense plain slice; the sparse slices past it kept
    # unless a wide one lies beyond them (a sliver of a slice, or a stray point past a socket,
    # must not keep the socket).
    first, last = np.flatnonzero(dense & ~wide)[[0, -1]]
    first = first if wide[:first].any() else 0
    last = last if wide[last + 1:].any() else len(count) - 1
    keep = (slice_of >= first) & (slice_of <= last)
    return keep if keep.sum() >= 6 else np.ones(len(points), bool)


def _straight_cuts(chain3d: np.ndarray, cuts: list[int], tolerance: float, min_leg: int,
                   cos_parallel: float) -> list[int]:
    """``cuts`` with every piece between two cuts split further (Douglas-Peucker) where the
    chain strays more than ``tolerance`` from the piece's chord and the two sides differ in
    direction by more than the union angle: a bend gentler than the elbow angle (a 45-degree
    elbow) still ends a straight run, and the runs either side would never be united."""
    out = [cuts[0]]
    for a, b in itertools.pairwise(cuts):
        stack, done = [(a, b)], []
        while stack:
            lo, hi = stack.pop()
            chord = chain3d[hi] - chain3d[lo]
            rel = chain3d[lo + min_leg:hi - min_leg + 1] - chain3d[lo]
            if len(rel) == 0 or np.linalg.norm(chord) < 1e-9:
                done.append(hi)
                continue
            unit = chord / np.linalg.norm(chord)
            off = np.linalg.norm(rel - np.outer(rel @ unit, unit), axis=1)
            k = lo + min_leg + int(np.argmax(off))
            before, after = chain3d[k] - chain3d[lo], chain3d[hi] - chain3d[k]
            bent = before @ after < cos_parallel * np.linalg.norm(before) * np.linalg.norm(after)
            if off.max() > tolerance and bent:
                stack += [(k, hi), (lo, k)]  # the first half pops first
            else:
                done.append(hi)
        out += done
    return out


def _valve_type_from_ports(tree: cKDTree, centre: np.ndarray, axis: np.ndarray,
                           diameter: float) -> tuple[str, float]:
    """3-way when a pipe leaves the valve at ``centre`` square to its flow ``axis`` (either
    side: the surface of a pipe's top, half a diameter above the axis towards the sensor,
    1.1-1.5 diameters out), else 2-way; and the side of that pipe: +1 along the valve frame's
    y (up x axis), else -1. The models differ only in a short port stub, too small to tell them
    apart by registration alone; the pipe on the third port is not."""
    up = -centre - (-centre @ axis) * axis
    up /= np.linalg.norm(up)
    side = _cross(up, axis)
    side /= np.linalg.norm(side)
    for sign in (1.0, -1.0):
        probes = centre + np.outer(np.array([1.1, 1.3, 1.5]) * diameter, sign * side) \
            + 0.5 * diameter * up
        dist, _ = tree.query(probes, distance_upper_bound=0.3 * diameter)
        if np.isfinite(dist).sum() >= 2:
            return "3way", sign
    return "2way", 1.0


def _on_model(xyz: np.ndarray, from_centre: np.ndarray, transform: np.ndarray, valve_type: str,
              port_side: float, diameter: float, cfg: StereoConfig) -> np.ndarray:
    """Indices of the points (within two diameters of the valve centre, ``from_centre`` their
    distances) on the registered valve model ``transform`` (three registration voxels), short of
    the joined pipes: below the body's top, a point past the body's faces along the flow axis
    or the 3-way port's end across it is on a pipe (the tolerance reaches a few centimetres
    into the pipes, which their runs would then miss); only the stem and the lever, above the
    body's top, reach out over them."""
    model = valve_model_points(valve_type, port_side) * diameter @ transform[:3, :3].T \
        + transform[:3, 3]
    near_centre = np.flatnonzero(from_centre < 2.0 * diameter)
    gap, _ = cKDTree(model).query(xyz[near_centre],
                                  distance_upper_bound=threshold_voxel(diameter, cfg) * 3.0)
    on = near_centre[np.isfinite(gap)]
    # The points in the valve frame (x flow axis, y across, z stem), in pipe diameters.
    x, y, z = ((xyz[on] - transform[:3, 3]) @ transform[:3, :3] / diameter).T
    body = (np.abs(x) <= VALVE_HALF_LENGTH) & (np.abs(y) <= PORT_REACH)
    return on[body | (z >= BODY_RADIUS)]


def _new_valve(xyz: np.ndarray, from_centre: np.ndarray,
               registration: tuple[np.ndarray, float, float], diameter: float, own: np.ndarray,
               tree: cKDTree, instances: np.ndarray, instance_class: dict[int, int],
               cfg: StereoConfig) -> Valve3D:
    """The valve a registration ``(sensor_T_model, fitness, rmse)`` (:func:`register_valve`,
    on a pipe ``diameter`` wide) found: its type read from the cloud (``tree``: see
    :func:`_valve_type_from_ports`); its points ``own`` and those on its registered model
    (:func:`_on_model`; its body's flanks often fall outside the steal radius or sit under the
    pipe label) made a new valve instance (in place)."""
    transform, fitness, rmse = registration
    axis = transform[:3, 0] / np.linalg.norm(transform[:3, 0])
    valve_type, port_side = _valve_type_from_ports(tree, transform[:3, 3], axis, diameter)
    points = np.union1d(own, _on_model(xyz, from_centre, transform, valve_type, port_side,
                                       diameter, cfg))
    vid = max(instance_class, default=-1) + 1
    instances[points] = vid
    instance_class[vid] = VALVE
    # The model's origin is the valve centre on the pipe axis; the mean of the points (the
    # seed's centre) sits on the visible top instead.
    return Valve3D(transform[:3, 3].copy(), axis, valve_type, fitness, rmse, points, vid,
                   diameter)


def _merge_close(xyz: np.ndarray, sets: list[np.ndarray], radius: float) -> list[np.ndarray]:
    """Point sets whose centroids are closer than ``radius`` joined (a valve's body and handle
    can come apart in the segmentation; two valves are never that close)."""
    if len(sets) < 2:
        return sets
    centres = [xyz[m].mean(0) for m in sets]
    groups = _merge_points(centres, radius, return_labels=True)
    return [np.concatenate([m for m, g in zip(sets, groups, strict=True) if g == k])
            for k in range(groups.max() + 1)]


def _merge_points(points: list[np.ndarray], radius: float, return_labels: bool = False):
    """Points closer than ``radius`` (transitively) averaged into one (a junction is several
    pixels); with ``return_labels`` the group of every point instead."""
    if not points:
        return []
    array = np.asarray(points)
    label = radius_components(array, radius)
    if return_labels:
        return label
    return [array[label == k].mean(0) for k in range(label.max() + 1)]


def _across(line: PipeRun3D, other: PipeRun3D) -> float:
    """Distance of ``other``'s end nearest ``line``'s middle from ``line``'s axis line."""
    ends = np.array([other.p0, other.p1])
    near = ends[np.argmin(np.linalg.norm(ends - 0.5 * (line.p0 + line.p1), axis=1))]
    offset = near - line.p0
    return float(np.linalg.norm(offset - (offset @ line.direction) * line.direction))


def _overlap(a: PipeRun3D, b: PipeRun3D) -> bool:
    """Whether the shorter of two runs overlaps the longer along the longer's axis."""
    longer, shorter = (a, b) if a.length_m >= b.length_m else (b, a)
    t = (np.array([shorter.p0, shorter.p1]) - longer.p0) @ longer.direction
    return bool(t.max() > 0.0 and t.min() < longer.length_m)


def _united(a: PipeRun3D, b: PipeRun3D) -> PipeRun3D:
    """One run over two collinear ones: the line through their four ends (their span fixes
    the direction far better than either piece alone), over both extents."""
    ends = np.array([a.p0, a.p1, b.p0, b.p1])
    point = ends.mean(0)
    direction = np.linalg.svd(ends - point)[2][0]
    if direction @ a.direction < 0.0:
        direction = -direction
    t = (ends - point) @ direction
    return PipeRun3D(point + t.min() * direction, point + t.max() * direction,
                     max(a.diameter_m, b.diameter_m), a.instance)


def _along(line: PipeRun3D, stub: PipeRun3D) -> PipeRun3D:
    """``line`` lengthened along its own axis over ``stub``'s ends."""
    t = (np.array([line.p0, line.p1, stub.p0, stub.p1]) - line.p0) @ line.direction
    return PipeRun3D(line.p0 + t.min() * line.direction, line.p0 + t.max() * line.direction,
                     line.diameter_m, line.instance)


def _lengthened(runs: list[PipeRun3D], crumbs: list[np.ndarray], cfg: StereoConfig
                ) -> list[PipeRun3D]:
    """Runs lengthened over the point clusters ``crumbs`` that lie on their axis (within a
    diameter) beyond an end by at most the union distance, repeatedly (a run of crumbs)."""
    pending = list(crumbs)
    grown = True
    while grown and pending:
        grown = False
        for k, points in enumerate(pending):
            for i, run in enumerate(runs):
                rel = points - run.p0
                t = rel @ run.direction
                off = np.linalg.norm(rel - np.outer(t, run.direction), axis=1)
                gap = max(t.min() - run.length_m, -t.max(), 0.0)
                if np.median(off) < run.diameter_m and gap <= cfg.union_distance_m:
                    lo, hi = min(0.0, t.min()), max(run.length_m, t.max())
                    runs[i] = PipeRun3D(run.p0 + lo * run.direction, run.p0 + hi * run.direction,
                                        run.diameter_m, run.instance)
                    del pending[k]
                    grown = True
                    break
            if grown:
                break
    return runs


def _shows_pipe(gap: PipeRun3D, xyz: np.ndarray) -> bool:
    """Whether the cloud (any labels) shows the pipe all along ``gap`` (a run between two
    pieces of one): at least ``GAP_MIN_SLICE_POINTS`` points within a diameter of its axis in
    each slice a diameter long, and in each piece three diameters long (enough points for each
    strip of the profile) a raised strip (:func:`_raised_profile`) half to one and a half times
    as wide as the pipe (not a valve body, nor a rock), its middle and axis within half a
    diameter of ``gap``'s."""
    d = gap.diameter_m
    t, lat, h = _run_frame(gap, xyz)
    near = (np.abs(lat) < 2.0 * d) & (t > 0.0) & (t < gap.length_m)
    t, lat, h = t[near], lat[near], h[near]
    # A hole in the cloud (a rock's shadow) shows nothing: the pieces' median profiles would
    # read the pipe on either side of it.
    on_pipe = t[np.hypot(lat, h) < d]
    slices = max(1, int(gap.length_m / d))
    if np.bincount(np.minimum((on_pipe / gap.length_m * slices).astype(int), slices - 1),
                   minlength=slices).min() < GAP_MIN_SLICE_POINTS:
        return False
    pieces = max(1, int(gap.length_m / (3.0 * d)))
    for k in range(pieces):
        lo, hi = k * gap.length_m / pieces, (k + 1) * gap.length_m / pieces
        on = (t >= lo) & (t < hi)
        piece = PipeRun3D(gap.p0 + lo * gap.direction, gap.p0 + hi * gap.direction, d, -1)
        profile = _raised_profile(piece, t[on] - lo, lat[on], h[on])
        if profile is None:
            return False
        width, middle, axis_height = profile
        if not (0.5 * d <= width <= 1.5 * d and abs(middle) < 0.5 * d
                and abs(axis_height) < 0.5 * d):
            return False
    return True


def _bridged(runs: list[PipeRun3D], xyz: np.ndarray, valve_points: np.ndarray,
             cfg: StereoConfig) -> list[PipeRun3D]:
    """Pieces of one straight pipe farther apart than the union distance (the segmentation
    missed a stretch of it) united where the cloud shows the pipe all along the gap
    (:func:`_shows_pipe`) and no valve's points (mask ``valve_points``) lie in it: parallel
    within the union angle, each one's near end on the other's axis line (within a
    diameter)."""
    runs = list(runs)
    cos_max = np.cos(np.radians(cfg.union_angle_deg))
    valve_xyz = xyz[valve_points]
    merged = True
    while merged:
        merged = False
        for i, j in itertools.combinations(range(len(runs)), 2):
            a, b = runs[i], runs[j]
            if abs(a.direction @ b.direction) < cos_max:
                continue
            p, q = min(((p, q) for p in (a.p0, a.p1) for q in (b.p0, b.p1)),
                       key=lambda e: np.linalg.norm(e[0] - e[1]))
            d = max(a.diameter_m, b.diameter_m)
            if (np.linalg.norm(p - q) <= cfg.union_distance_m or _across(a, b) > d
                    or _across(b, a) > d or _overlap(a, b)):
                continue  # near enough for the union, off each other's line, or overlapping
            gap = PipeRun3D(p, q, d, a.instance)
            t, lat, h = _run_frame(gap, valve_xyz)
            if np.any((t > 0.0) & (t < gap.length_m) & (np.hypot(lat, h) < d)) \
                    or not _shows_pipe(gap, xyz):
                continue
            runs[i] = _united(a, b)
            del runs[j]
            merged = True
            break
    return runs


def unite_runs(runs: list[PipeRun3D], cfg: StereoConfig) -> list[PipeRun3D]:
    """Runs with ends within the union distance and parallel directions merged (repeatedly)."""
    runs = list(runs)
    cos_max = np.cos(np.radians(cfg.union_angle_deg))
    merged = True
    while merged:
        merged = False
        for i in range(len(runs)):
            for j in range(i + 1, len(runs)):
                a, b = runs[i], runs[j]
                longer, shorter = (a, b) if a.length_m >= b.length_m else (b, a)
                # A piece not much longer than wide (a pipe cut short by matching gaps) has no
                # direction to speak of: it joins a run whose axis runs through it.
                stub = shorter.length_m < cfg.min_length_diameters * longer.diameter_m
                if not stub and abs(a.direction @ b.direction) < cos_max:
                    continue
                gap = min(np.linalg.norm(p - q) for p in (a.p0, a.p1) for q in (b.p0, b.p1))
                # Pieces that overlap along the axis (two skeleton chains of one pipe meeting
                # a branch's junction each run on past it) are no gap apart.
                if _overlap(a, b):
                    gap = 0.0
                if gap > cfg.union_distance_m:
                    continue
                # Also collinear: where they meet, the shorter one's end lies on the longer
                # one's axis (within a diameter, or half the union distance for thin pipes).
                if _across(longer, shorter) > max(a.diameter_m, b.diameter_m,
                                                  0.5 * cfg.union_distance_m):
                    continue
                runs[i] = _along(longer, shorter) if stub else _united(a, b)
                del runs[j]
                merged = True
                break
            if merged:
                break
    return runs


# ------------------------------------------------------------------------------ the algorithm


def _near_runs(centre: np.ndarray, runs: list[PipeRun3D], radius: float) -> list[PipeRun3D]:
    out = []
    for run in runs:
        t = np.clip((centre - run.p0) @ run.direction, 0.0, run.length_m)
        if np.linalg.norm(run.p0 + t * run.direction - centre) < radius + run.diameter_m / 2:
            out.append(run)
    return out


def _foot_on_axis(run: PipeRun3D, point: np.ndarray, margin: float,
                  reach: float | None = None) -> float | None:
    """Position along ``run`` (from end 0) of the foot of ``point`` on its axis line when the
    point lies within ``reach`` (default: the run's diameter) of the line and the foot more
    than ``margin`` inside both ends (a negative margin: up to that far past them); else
    None."""
    t = (point - run.p0) @ run.direction
    off = np.linalg.norm(run.p0 + t * run.direction - point)
    reach = run.diameter_m if reach is None else reach
    return t if off < reach and margin < t < run.length_m - margin else None


def _on_a_pipe(valve: Valve3D, runs: list[PipeRun3D], cfg: StereoConfig) -> bool:
    """Whether the valve's centre lies on some run's axis line (within one diameter)
    and by its extent (past an end by up to two diameters, or the steal radius and one: the run
    stops at the valve body, and short of the pipe points the valve took)."""
    for run in runs:
        reach = max(2.0, 1.0 + cfg.steal_radius_m / run.diameter_m) * run.diameter_m
        if _foot_on_axis(run, valve.centre, -reach) is not None:
            return True
    return False


def refine_valve(valve: Valve3D, runs: list[PipeRun3D], tree: cKDTree,
                 cfg: StereoConfig) -> None:
    """Seed 000's valve refinement from the pipes near its centre (in place), then its type:
    3-way with three pipes near, else by the pipe on a third port (``tree``: see
    :func:`_valve_type_from_ports`) square to the refined axis (the registered one can be a
    quarter turn off, pulled by a closed valve's lever); then its centre taken onto the pipe's
    axis when the registration left it more than ``VALVE_MAX_AXIS_OFFSET`` off."""
    near = _near_runs(valve.centre, runs, cfg.valve_pipe_search_m)
    cos_parallel = np.cos(np.radians(cfg.union_angle_deg))
    pipe = None
    if len(near) == 1:
        pipe = near[0]
    else:
        for i in range(len(near)):
            for j in range(i + 1, len(near)):
                if abs(near[i].direction @ near[j].direction) > cos_parallel:
                    # The longer of the two fixes the direction better.
                    pipe = max(near[i], near[j], key=lambda r: r.length_m)
    if pipe is not None:
        valve.axis = pipe.direction if pipe.direction @ valve.axis >= 0 else -pipe.direction
    valve.valve_type = "3way" if len(near) >= 3 else _valve_type_from_ports(
        tree, valve.centre, valve.axis, valve.diameter_m)[0]
    if pipe is not None:
        # Its centre is on that pipe's axis: the models registered to a body whose flanks the
        # cloud lacks slide off it, deeper along the ray. Closer in, the registration (to the
        # whole body) places it better than one run's axis fit does.
        foot = pipe.p0 + ((valve.centre - pipe.p0) @ pipe.direction) * pipe.direction
        if np.linalg.norm(valve.centre - foot) > VALVE_MAX_AXIS_OFFSET * valve.diameter_m:
            valve.centre = foot


def _branches(centre: np.ndarray, runs: list[PipeRun3D], cfg: StereoConfig,
              cos_parallel: float) -> bool:
    """Whether runs of two directions (more than the union angle apart) pass or end at
    ``centre``."""
    near = _near_runs(centre, runs, cfg.union_distance_m)
    return any(abs(a.direction @ b.direction) < cos_parallel
               for a, b in itertools.combinations(near, 2))


def _on_axes(point: np.ndarray, runs: list[PipeRun3D], cfg: StereoConfig,
             cos_parallel: float) -> np.ndarray:
    """Where the axes of non-parallel runs near ``point`` meet (the middle of each pair's
    common perpendicular, when the axes pass within a diameter of each other; the mean over the
    pairs: at a tee the through pipe's two halves each meet the branch, and each half's axis
    is fitted apart): a fitting's centre is on the pipe axes, a skeleton point on the visible
    surface. ``point`` itself when no two runs meet near it."""
    meets = []
    for a, b in itertools.combinations(_near_runs(point, runs, cfg.union_distance_m), 2):
        if abs(a.direction @ b.direction) >= cos_parallel:
            continue
        ta, tb = _axes_meet(a, b)
        on_a, on_b = a.p0 + ta * a.direction, b.p0 + tb * b.direction
        meet = 0.5 * (on_a + on_b)
        reach = max(a.diameter_m, b.diameter_m)
        if np.linalg.norm(on_a - on_b) < reach and np.linalg.norm(meet - point) < 2.0 * reach:
            meets.append(meet)
    return np.mean(meets, axis=0) if meets else point


def _axes_meet(a: PipeRun3D, b: PipeRun3D) -> tuple[float, float]:
    """Positions along ``a`` and ``b`` (from their end 0) of the closest points of their
    (non-parallel) axis lines."""
    c = a.direction @ b.direction
    w = a.p0 - b.p0
    d, e = a.direction @ w, b.direction @ w
    return (c * e - d) / (1.0 - c * c), (e - c * d) / (1.0 - c * c)


def _corner_elbows(runs: list[PipeRun3D], joints: list[np.ndarray], cfg: StereoConfig
                   ) -> list[np.ndarray]:
    """Elbows between runs of two instances (the segmentation fitted each leg a cylinder of
    its own, so no skeleton bends there): two runs of two directions whose free ends (a real
    end or cut by the view) lie within the union distance or two diameters of where their axes
    meet (within a diameter); not at a joint found already (``joints``). Each such end is
    moved to the meeting point on its axis and becomes an elbow end (in place); returns the
    elbows."""
    cos_parallel = np.cos(np.radians(cfg.union_angle_deg))
    corners: list[np.ndarray] = []
    for a, b in itertools.combinations(runs, 2):
        if a.instance == b.instance or abs(a.direction @ b.direction) >= cos_parallel:
            continue
        ta, tb = _axes_meet(a, b)
        on = [a.p0 + ta * a.direction, b.p0 + tb * b.direction]
        meet = 0.5 * (on[0] + on[1])
        if np.linalg.norm(on[0] - on[1]) > max(a.diameter_m, b.diameter_m) or any(
                np.linalg.norm(meet - j) < cfg.union_distance_m for j in joints + corners):
            continue
        ends = [int(t > 0.5 * run.length_m) for t, run in ((ta, a), (tb, b))]
        near = [np.linalg.norm((run.p1 if k else run.p0) - point)
                <= max(cfg.union_distance_m, 2.0 * run.diameter_m)
                for run, k, point in zip((a, b), ends, on, strict=True)]
        if not all(near) or any(run.ends[k] not in ("end", "cut")
                                for run, k in zip((a, b), ends, strict=True)):
            continue
        for run, k, point in zip((a, b), ends, on, strict=True):
            if k:
                run.p1 = point
            else:
                run.p0 = point
            run.ends[k] = "elbow"
        corners.append(meet)
    return corners


def _side_contacts(runs: list[PipeRun3D], cfg: StereoConfig,
                   cos_parallel: float) -> list[np.ndarray]:
    """Points on a run's axis where another, non-parallel run ends against its side (within
    the union distance of its surface, away from its ends)."""
    contacts = []
    for a, b in itertools.permutations(runs, 2):
        if abs(a.direction @ b.direction) >= cos_parallel:
            continue
        for end in (b.p0, b.p1):
            t = _foot_on_axis(a, end, a.diameter_m, cfg.union_distance_m + a.diameter_m / 2)
            if t is not None:
                contacts.append(a.p0 + t * a.direction)
    return contacts


def _cut_at_joints(runs: list[PipeRun3D], joints: list[tuple[np.ndarray, float]]
                   ) -> list[PipeRun3D]:
    """A run through a valve or a tee is two pipes joined by it (the union may have merged
    them): cut it at each joint ``(centre, half-width in m)``, leaving out the joint's body."""
    for centre, half in joints:
        cut = []
        for run in runs:
            t = _foot_on_axis(run, centre, run.diameter_m)
            if t is None:
                cut.append(run)
                continue
            for a, b in ((0.0, t - half), (t + half, run.length_m)):
                if b - a > run.diameter_m:
                    cut.append(PipeRun3D(run.p0 + a * run.direction, run.p0 + b * run.direction,
                                         run.diameter_m, run.instance))
        runs = cut
    return runs


def _seen(tree: cKDTree, probe: np.ndarray, cfg: StereoConfig) -> bool:
    """Whether the cloud (``tree`` of a grid of the grow radius: it answers this as well as
    every point, at a fraction of the cost) holds something along the sensor's ray through
    ``probe``, from half to one and a half times its range: the view reaches there."""
    ray = probe / np.linalg.norm(probe)
    depths = np.linspace(0.5, 1.5, 11) * np.linalg.norm(probe)
    dist, _ = tree.query(ray[None] * depths[:, None])
    return bool(np.min(dist) < 2.0 * cfg.grow_radius_m)


def _whole_valve(valve: Valve3D, tree: cKDTree, cfg: StereoConfig) -> bool:
    """Whether the view reaches past both ends of the valve's body (:func:`_seen`): a valve
    cut by the view's edge is registered on what is seen of it, its points short of its body."""
    reach = 2.0 * valve.diameter_m * valve.axis
    return _seen(tree, valve.centre + reach, cfg) and _seen(tree, valve.centre - reach, cfg)


def _stop_at_body(run: PipeRun3D, k: int, valve_xyz: np.ndarray) -> None:
    """Run end ``k`` at a valve taken back (in place) to where the valve's points
    ``valve_xyz`` begin along the run (their 5th percentile from that end) when it reaches a
    quarter of a diameter or more past there: a pipe ends at the valve's body, and runs reach
    into it where the segmentation labelled the body pipe."""
    t = (valve_xyz - run.p0) @ run.direction
    slack = 0.25 * run.diameter_m  # less far inside: the labels' ragged edge
    if k:
        face = np.percentile(t, 5.0)
        if 0.0 < face < run.length_m - slack:
            run.p1 = run.p0 + face * run.direction
    else:
        face = np.percentile(t, 95.0)
        if slack < face < run.length_m:
            run.p0 = run.p0 + face * run.direction


def _classify_ends(runs, valves, valve_xyz, elbows, tees, pipe_xyz, tree, cfg) -> None:
    """Label each run end (elbow, tee, valve, a real end, or cut by the view) in place, take
    an elbow or tee end to the joint, a valve end to the body of a valve seen whole (its
    points ``valve_xyz``, one array a valve) and a free end to where the pipe points
    ``pipe_xyz`` stop along the axis. ``tree``: see :func:`_seen` (None only without
    runs)."""
    joints = [(e, "elbow") for e in elbows] + [(t, "tee") for t in tees]
    # A fitting's sockets (pipe in seed 000's labels) reach 0.9 of the widest joined pipe's
    # diameter along each run: a narrow branch's own points stop that far short of the joint.
    widest = [max((r.diameter_m for r in _near_runs(point, runs, cfg.union_distance_m)),
                  default=0.0) for point, _ in joints]
    for run in runs:
        for k in (0, 1):
            end = run.p1 if k else run.p0
            near = max(cfg.union_distance_m, run.diameter_m)
            at = [j for j, v in enumerate(valves)
                  if np.linalg.norm(end - v.centre) < near + run.diameter_m]
            if at:
                run.ends[k] = "valve"
                j = min(at, key=lambda j: np.linalg.norm(end - valves[j].centre))
                if _whole_valve(valves[j], tree, cfg):
                    _stop_at_body(run, k, valve_xyz[j])
                continue
            snapped = _joint_end(run, k, joints, widest, near)
            if snapped is not None:
                # The run's straight portion goes on up to the joint (its socket is pipe).
                run.ends[k], end = snapped[1], snapped[0]
            else:
                end = _free_end(run, k, pipe_xyz, cfg)
                # The cloud goes on beyond the end (seabed seen there): the pipe really ends.
                # Nothing beyond: the view cut it.
                outward = run.direction if k else -run.direction
                if _seen(tree, end + outward * 2.0 * run.diameter_m, cfg):
                    run.ends[k] = "end"
            if k:
                run.p1 = end
            else:
                run.p0 = end


def _free_end(run: PipeRun3D, k: int, pipe_xyz: np.ndarray, cfg: StereoConfig) -> np.ndarray:
    """Run end ``k`` moved to where the pipe points on its axis (within three quarters of a
    diameter) stop: from the last of them inside the run, on over those beyond with no gap
    wider than the union distance (the gap the union bridges). A skeleton chain stops short of
    an end by the thinning, and points smeared off the pipe at the view's edge stretch a
    chain's points past it."""
    rel = pipe_xyz - run.p0
    t = rel @ run.direction
    on = np.einsum("ij,ij->i", rel, rel) - t * t < (0.75 * run.diameter_m) ** 2
    t = t[on] if k else run.length_m - t[on]  # distance from the other end, along the run
    inside = t[(t >= 0.5 * run.length_m) & (t <= run.length_m)]
    if len(inside) == 0:
        return (run.p1 if k else run.p0).copy()
    beyond = np.sort(t[t > inside.max()])
    steps = np.diff(np.r_[inside.max(), beyond])
    gaps = steps > cfg.union_distance_m
    reach = beyond[: int(np.argmax(gaps))] if gaps.any() else beyond
    stop = reach[-1] if len(reach) else inside.max()
    return run.p0 + stop * run.direction if k else run.p1 - stop * run.direction


def _joint_end(run: PipeRun3D, k: int, joints: list[tuple[np.ndarray, str]],
               widest: list[float], near: float) -> tuple[np.ndarray, str] | None:
    """The point on ``run``'s axis at the joint (elbow or tee) its end ``k`` meets, and the
    joint's kind: the nearest joint within ``near`` (plus half the widest pipe there) of the
    end, on the run's axis line (within a diameter), not inside the run and on end ``k``'s
    half of it (a short run's other end may be at that joint: both ends would snap to it)."""
    end = run.p1 if k else run.p0
    best, best_dist = None, np.inf
    for (point, kind), width in zip(joints, widest, strict=True):
        dist = np.linalg.norm(end - point)
        t = (point - run.p0) @ run.direction
        foot = run.p0 + t * run.direction
        inside = run.diameter_m < t < run.length_m - run.diameter_m
        own_half = t > 0.5 * run.length_m if k else t < 0.5 * run.length_m
        if (dist < min(best_dist, near + 0.5 * width) and not inside and own_half
                and np.linalg.norm(point - foot) < max(run.diameter_m, 0.5 * width)):
            best, best_dist = (foot, kind), dist
    return best


def _instance_runs(xyz: np.ndarray, instances: np.ndarray, fitted: list[Cylinder | None],
                   crumbs: list[np.ndarray], cfg: StereoConfig
                   ) -> tuple[list[PipeRun3D], list[np.ndarray], list[np.ndarray]]:
    """Runs, elbows and tees of the pipe instances (ids 0 .. len(``fitted``) - 1, each with
    its segmentation cylinder or None) as ``instances`` holds them now (after the valves took
    their points), united and lengthened over the point clusters ``crumbs``, and joined across
    stretches the labels missed where the cloud shows the pipe (:func:`_bridged`)."""
    runs, elbows, tees = [], [], []
    for k, cylinder in enumerate(fitted):
        members = np.flatnonzero(instances == k)
        if len(members) < cfg.min_pipe_points:
            continue
        r, e, t = pipe_runs(xyz, members, k, cfg, cylinder)
        if not r:
            # Too short a piece for a skeleton chain (a pipe cut by matching gaps): its
            # principal axis, for the union to join to the rest of its pipe.
            r = [_principal_run(xyz[members], k, cfg, cylinder)]
        if cylinder is not None:
            r = _check_runs(r, cylinder, xyz[members], k, cfg)
            if len(r) == 1:
                e, t = [], []  # one straight pipe: its skeleton's bends and forks were noise
        elif len(r) > 1 and _straight(xyz[members], max(run.diameter_m for run in r)):
            # One straight pipe without a cylinder (true labels, a network's): the skeleton of
            # a sparse or ragged strip forks and zig-zags, and its short chains' directions
            # are degrees off; the principal axis of all its points is not.
            r, e, t = [_principal_run(xyz[members], k, cfg, None)], [], []
        runs += r
        elbows += e
        tees += t
    # Lengthened runs of one sparse pipe (crumbs between its pieces) may now meet: unite
    # again. Pieces shorter than a pipe run may be (the segmentation's bound) left after
    # the union are skeleton loops and spurs at elbows and junctions.
    runs = unite_runs(_lengthened(unite_runs(runs, cfg), crumbs, cfg), cfg)
    runs = _bridged(runs, xyz, instances >= len(fitted), cfg)
    return ([r for r in runs if r.length_m >= cfg.min_length_diameters * r.diameter_m],
            elbows, tees)


def _off_valves(point: np.ndarray, valves: list[Valve3D]) -> bool:
    """Whether ``point`` lies outside every valve's body (its reach along the flow axis, as a
    distance from the centre)."""
    return all(np.linalg.norm(point - v.centre) > VALVE_HALF_LENGTH * v.diameter_m
               for v in valves)


def _instance_cylinder(points: np.ndarray, cylinders: Sequence[Cylinder], cfg) -> Cylinder | None:
    """The segmentation cylinder holding most (over half) of an instance's points, if any."""
    best, found = 0, None
    tol = shell_tolerance(points, cfg)
    for cyl in cylinders:
        dist, _ = cyl.axis_distance(points)
        count = int(np.sum(np.abs(dist - cyl.radius) < tol))
        if count > max(best, len(points) // 2):
            best, found = count, cyl
    return found


def extract(
    xyz: np.ndarray, labels: np.ndarray, cfg: StereoConfig, cylinders: Sequence[Cylinder] = ()
) -> Extraction:
    """Run the IEA on a cloud ``xyz`` (N, 3) with per-point ``labels`` (0 / PIPE / VALVE);
    ``cylinders`` of a geometric segmentation give the pipe radii when present."""
    instances = np.full(len(xyz), -1)
    clusters = region_grow(xyz, np.flatnonzero(labels == PIPE), cfg, 1)
    pipes = [m for m in clusters if len(m) >= cfg.min_pipe_points]
    # Clusters too small for an instance (a far pipe broken up by matching gaps) can still
    # lengthen a run they lie in line with.
    crumbs = [m for m in clusters if cfg.min_pipe_points > len(m) >= cfg.min_pipe_points // 5]
    fitted = [_instance_cylinder(xyz[m], cylinders, cfg) for m in pipes]
    # Pieces of one segmentation cylinder (split by an occlusion or a matching gap) are one pipe.
    merged: dict[int, int] = {}
    for k, cyl in enumerate(fitted):
        if cyl is not None and id(cyl) in merged:
            first = merged[id(cyl)]
            pipes[first] = np.concatenate([pipes[first], pipes[k]])
            pipes[k] = pipes[k][:0]
        elif cyl is not None:
            merged[id(cyl)] = k
    keep = [k for k in range(len(pipes)) if len(pipes[k])]
    pipes, fitted = [pipes[k] for k in keep], [fitted[k] for k in keep]
    for k, members in enumerate(pipes):
        instances[members] = k
    instance_class = {k: PIPE for k in range(len(pipes))}
    pipe_instances = instances.copy()  # before the valves take points
    pipe_tree = [cKDTree(xyz[m]) for m in pipes]
    pipe_diameter: dict[int, float] = {}  # per pipe instance, fitted once

    def diameter_at(members: np.ndarray) -> float:
        # The pipes a valve sits on: within the search radius of its points (from the centre,
        # the body of a valve on a wide pipe hides the pipe beyond the radius). Its body is
        # sized for the widest of them (a 3-way valve's branch may be narrower).
        points = xyz[members[:: max(1, len(members) // 200)]]
        near = [k for k, tree in enumerate(pipe_tree) if np.isfinite(
            tree.query(points, distance_upper_bound=cfg.valve_pipe_search_m)[0]).any()]
        if not near:
            return cfg.default_pipe_diameter_m
        for k in near:
            if k not in pipe_diameter:
                pipe_diameter[k] = _valve_pipe_diameter(xyz[pipes[k]], cfg, fitted[k])
        return max(pipe_diameter[k] for k in near)

    clusters = region_grow(xyz, np.flatnonzero(labels == VALVE), cfg, cfg.min_valve_points)
    # A third port's pipe is labelled pipe: probing the labelled points alone, a rock or the
    # seabed rising beside a 2-way valve is no port.
    labelled = xyz[labels > 0]
    cloud_tree = cKDTree(labelled[downsample(labelled, cfg.grow_radius_m / 2.0)]) \
        if len(labelled) else None
    largest = max((diameter_at(m) for m in clusters), default=0.0)
    # A valve's body and handle can come apart in the segmentation; two valves are never
    # closer than a valve's length (1.5 pipe diameters from the centre either way).
    valves = []
    for members in _merge_close(xyz, clusters, 1.5 * largest):
        centre = xyz[members].mean(0)
        diameter = diameter_at(members)
        # The seed's 0.1 m steal radius fits its 6 cm pipes; a valve body reaches one pipe
        # diameter either side of its centre.
        steal = max(cfg.steal_radius_m, diameter)
        from_centre = np.linalg.norm(xyz - centre, axis=1)
        stolen = np.flatnonzero((instances >= 0) & (from_centre < steal))
        up = -centre / np.linalg.norm(centre)  # towards the downward-looking sensor
        # The models are registered to the cloud within their reach of the labelled points,
        # whatever its labels: the segmentation often labels the handle and the body's top
        # valve and the body's flanks pipe or nothing, and a model fitted to the labelled
        # top alone sits too high; the labelled points must explain it (``support``). The
        # type is read from the cloud below: the models differ only in a short port stub.
        near = np.flatnonzero(from_centre < max(cfg.steal_radius_m, MODEL_REACH * diameter))
        if not len(near):
            continue  # a ring-shaped cluster with nothing near its centroid: no valve body
        _, transform, fitness, rmse = register_valve(xyz[near], up, diameter, cfg, xyz[members],
                                                     labels[near] > 0)
        if fitness < cfg.valve_min_fitness:
            continue  # dropped: its stolen points stay with their pipes
        # Pipe points taken beyond its body along the flow axis (a steal radius longer than
        # the body, on a narrow pipe) go back to their pipes.
        axis = transform[:3, 0] / np.linalg.norm(transform[:3, 0])
        body = np.abs((xyz[stolen] - transform[:3, 3]) @ axis) <= VALVE_HALF_LENGTH * diameter
        valves.append(_new_valve(xyz, from_centre, (transform, fitness, rmse), diameter,
                                 np.union1d(members, stolen[body]), cloud_tree, instances,
                                 instance_class, cfg))
    crumb_xyz = [xyz[m] for m in crumbs]
    runs, elbows, tees = _instance_runs(xyz, instances, fitted, crumb_xyz, cfg)
    # A valve sits on a pipe: one registered off every run's axis is clutter by a pipe (a
    # rock), one on a pipe the cloud shows plain there is a stretch of its top; their points
    # go back to their pipes, which are drawn again with them. Then the valves the
    # segmentation missed.
    if runs:
        memo: dict = {}  # the body bands of each run (:func:`_body_bands`)
        on_pipe = [_on_a_pipe(v, runs, cfg) and not _no_body(v, runs, xyz, cfg, memo)
                   for v in valves]
        for valve in itertools.compress(valves, [not on for on in on_pipe]):
            taken = valve.points[instances[valve.points] == valve.instance]
            instances[taken] = pipe_instances[taken]
            del instance_class[valve.instance]
        valves = list(itertools.compress(valves, on_pipe))
        if not all(on_pipe):
            runs, elbows, tees = _instance_runs(xyz, instances, fitted, crumb_xyz, cfg)
        valves += _bulge_valves(xyz, runs, valves, instances, instance_class, cloud_tree, cfg,
                                memo)
    for valve in valves:
        refine_valve(valve, runs, cloud_tree, cfg)
    # A skeleton junction on a straight pipe (a ragged outline) is no tee: only one that
    # runs of two directions meet at is; so is a run ending on another's side (the branch is
    # often an instance of its own, apart from the socket).
    cos_parallel = np.cos(np.radians(cfg.union_angle_deg))
    tees = _merge_points([t for t in tees if _branches(t, runs, cfg, cos_parallel)]
                         + _side_contacts(runs, cfg, cos_parallel), cfg.grow_radius_m)
    # Moved onto the axes, tees found apart (a skeleton junction and a side contact) meet; an
    # elbow there is that tee; an elbow no two runs of two directions reach is a bend of a
    # skeleton chain along one straight pipe (sparse points, a ragged outline).
    tees = _merge_points([_on_axes(t, runs, cfg, cos_parallel) for t in tees], cfg.grow_radius_m)
    # Runs meeting at a valve meet there at no fitting (a valve labelled pipe makes a skeleton
    # junction or bend).
    tees = [t for t in tees if _off_valves(t, valves)]
    elbows = [e for e in (_on_axes(e, runs, cfg, cos_parallel) for e in elbows)
              if _branches(e, runs, cfg, cos_parallel) and _off_valves(e, valves)
              and all(np.linalg.norm(e - t) > cfg.union_distance_m for t in tees)]
    # A valve's body is no pipe (one diameter of the valve's pipe either side of its centre: a
    # run's own diameter may read narrower); a tee's socket is, up to the centre, as the
    # fittings are in seed 000's labels.
    runs = _cut_at_joints(runs, [(v.centre, VALVE_HALF_LENGTH * v.diameter_m) for v in valves]
                          + [(t, 0.0) for t in tees])
    # The grid's tree only when some run end may need it (none: a frame of seabed only).
    # The pipe's points there: pipe labels the valves did not take (with the clusters too
    # small for instances: a far pipe's points are sparse).
    valve_taken = np.isin(instances, [v.instance for v in valves])
    _classify_ends(runs, valves, [xyz[v.points] for v in valves], elbows, tees,
                   xyz[(labels == PIPE) & ~valve_taken],
                   cKDTree(xyz[downsample(xyz, cfg.grow_radius_m)]) if runs else None, cfg)
    elbows += _corner_elbows(runs, elbows + tees + [v.centre for v in valves], cfg)
    # The real pipe ends: those the corner elbows left free.
    pipe_ends = [(run.p1 if k else run.p0).copy() for run in runs for k in (0, 1)
                 if run.ends[k] == "end"]
    return Extraction(runs, valves, elbows, tees, pipe_ends, instances, instance_class)


def _run_basis(run: PipeRun3D) -> tuple[np.ndarray, np.ndarray]:
    """Unit vectors square to a run: across it (square to the sensor's ray through its
    middle) and up (towards the sensor)."""
    middle = 0.5 * (run.p0 + run.p1)
    across = _cross(run.direction, middle)
    across /= max(np.linalg.norm(across), 1e-12)
    up = _cross(across, run.direction)
    return across, -up if up @ middle > 0.0 else up


def _run_frame(run: PipeRun3D, xyz: np.ndarray,
               basis: tuple[np.ndarray, np.ndarray] | None = None
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Points in a run's frame: (along the axis from end 0, across, up), ``basis`` the run's
    (across, up) when the caller has it (default: :func:`_run_basis`)."""
    across, up = _run_basis(run) if basis is None else basis
    rel = xyz - run.p0
    return rel @ run.direction, rel @ across, rel @ up


def _raised_profile(run: PipeRun3D, t: np.ndarray, lat: np.ndarray, h: np.ndarray
                    ) -> tuple[float, float, float] | None:
    """The pipe under ``run`` measured on the cloud itself, whatever its labels, from points
    in the run's frame (:func:`_run_frame`): (width, offset of its middle across the axis,
    height of its axis), from the median height of the points over the run in strips across
    it (``PROFILE_HALF_SPAN`` of the run's diameter either side): the pipe is the strips
    raised above half-way from the seabed to the pipe's top (a circle on the seabed is its full
    diameter wide at its axis' height). None without a raised strip."""
    d = run.diameter_m
    on = (t > 0.0) & (t < run.length_m) & (np.abs(lat) < PROFILE_HALF_SPAN * d)
    width = d / PROFILE_STRIPS_PER_DIAMETER
    strip = np.floor((lat[on] + PROFILE_HALF_SPAN * d) / width).astype(int)
    strips = int(2 * PROFILE_HALF_SPAN * PROFILE_STRIPS_PER_DIAMETER)
    valid = (strip >= 0) & (strip < strips)
    strip, heights = strip[valid], h[on][valid]
    counts = np.bincount(strip, minlength=strips)
    order = np.lexsort((heights, strip))
    starts = np.r_[0, np.cumsum(counts)[:-1]]
    seen = counts >= 5
    if not seen.any():
        return None
    median = np.full(strips, np.nan)
    median[seen] = heights[order][starts[seen] + counts[seen] // 2]
    top, floor = np.nanmax(median), np.nanpercentile(median, 10)
    if top <= floor:
        return None
    labels, _ = ndimage.label(np.nan_to_num(median, nan=floor) > 0.5 * (top + floor))
    pipe = labels == labels[int(np.nanargmax(median))]
    if pipe.sum() < 3:
        return None
    middle = (np.flatnonzero(pipe).mean() + 0.5) * width - PROFILE_HALF_SPAN * d
    # The two edge strips straddle the silhouette (each about half pipe): one strip less.
    across = (pipe.sum() - 1.0) * width
    return across, middle, top - 0.5 * across


class _BodyBands(NamedTuple):
    """The cloud around a run in the frame of the pipe as the cloud shows it
    (:func:`_body_bands`)."""

    diameter: float  # the pipe's as the cloud shows it
    middle: float  # its axis from the run's: across
    axis_height: float  # and up
    basis: tuple[np.ndarray, np.ndarray]  # the run's (across, up): :func:`_run_basis`
    along: np.ndarray  # position along the run of each point near it
    top: np.ndarray  # masks of those points: on the pipe's top
    left: np.ndarray  # on a valve body's flank left of the axis
    right: np.ndarray  # and right of it
    raised: np.ndarray  # over the axis above any pipe's or body's top: a stem or a handle


def _body_bands(run: PipeRun3D, xyz: np.ndarray, memo: dict | None = None
                ) -> _BodyBands | None:
    """The cloud around ``run`` in the frame of the pipe as the cloud shows it
    (:func:`_raised_profile`), with the masks of the points on the pipe's top and on a valve
    body's flanks left and right of it (``TOP_HALF_WIDTH``, ``FLANK_INNER`` to
    ``BODY_HALF_WIDTH`` out, ``FLANK_MIN_HEIGHT`` up); None where no pipe stands out. ``memo``
    (one cloud's) keeps each run's answer: the plain-pipe and the bulge tests ask for the
    same runs."""
    key = (run.p0.tobytes(), run.p1.tobytes(), run.diameter_m)
    if memo is not None and key in memo:
        return memo[key]
    bands = _bands(run, xyz)
    if memo is not None:
        memo[key] = bands
    return bands


def _bands(run: PipeRun3D, xyz: np.ndarray) -> _BodyBands | None:
    """:func:`_body_bands` computed."""
    basis = _run_basis(run)
    t, lat, h = _run_frame(run, xyz, basis)
    # Nothing farther counts (the profile's widest reading is three diameters; its flank bands
    # reach 0.8 of that past an offset of up to 1.5 diameters): the rest is seabed.
    d = run.diameter_m
    near = (np.abs(lat) < 4.0 * d) & (t > -1.5 * d) & (t < run.length_m + 1.5 * d)
    t, lat, h = t[near], lat[near], h[near]
    profile = _raised_profile(run, t, lat, h)
    if profile is None:
        return None
    d, middle, axis_height = profile
    lat, h = lat - middle, h - axis_height
    flank = ((np.abs(lat) > FLANK_INNER * d) & (np.abs(lat) < BODY_HALF_WIDTH * d)
             & (h > FLANK_MIN_HEIGHT * d))
    top = np.abs(lat) < TOP_HALF_WIDTH * d
    return _BodyBands(d, middle, axis_height, basis, t, top, flank & (lat < 0), flank & (lat > 0),
                      top & (h > STEM_MIN_HEIGHT * d))


def _body_bulges(run: PipeRun3D, xyz: np.ndarray, cfg: StereoConfig, memo: dict | None = None
                 ) -> list[tuple[float, np.ndarray, float]]:
    """(position along ``run`` from end 0, point on the axis, pipe diameter) where a valve
    body may sit: a stretch two diameters long (a body's length) with points (any label) on
    the body's flanks (:func:`_body_bands`) on both sides of the axis, on each at least
    ``cfg.bulge_min_flank_ratio`` of the points on the pipe's top there (of which at least
    ``cfg.bulge_min_top_points``) and four times that flank's typical ratio along the run (a
    pipe whose diameter is read too small, or its middle off, shows its own flank all along
    it); or on one flank so, with a stem and handle standing over the axis there (as many
    points as the top needs, the same ratios). The diameter and axis are
    the pipe's as the cloud shows it: a segmentation's shell wider than the pipe hides the
    body."""
    bands = _body_bands(run, xyz, memo)
    if bands is None:
        return []
    d = bands.diameter
    step = 0.5 * d
    edges = np.arange(-step, run.length_m + 2 * step, step)
    bins = len(edges) - 1
    inside = (bands.along > -step) & (bands.along < run.length_m + step)
    k = np.clip(np.searchsorted(edges, bands.along[inside]) - 1, 0, bins - 1)
    window = np.ones(4)  # two diameters
    core, left, right, raised = (
        np.convolve(np.bincount(k[m[inside]], minlength=bins), window, "same")
        for m in (bands.top, bands.left, bands.right, bands.raised))
    seen = core >= cfg.bulge_min_top_points

    def stands_out(count: np.ndarray) -> np.ndarray:
        # Against its own typical ratio along the run: a pipe whose profile reads it narrow
        # or off its middle shows its own flank on one side all along it.
        ratio = count / np.maximum(core, 1.0)
        typical = np.median(ratio[seen]) if seen.any() else 0.0
        return ratio >= max(cfg.bulge_min_flank_ratio, 4.0 * typical)

    flanks = [stands_out(side) for side in (left, right)]
    # A stereo rig looking past a pipe's side sees one flank of the body only; then the stem
    # and handle standing over the axis must show.
    stem = (raised >= cfg.bulge_min_top_points) & stands_out(raised)
    both_flanks = flanks[0] & flanks[1]
    bulge = seen & (both_flanks | ((flanks[0] | flanks[1]) & stem))
    # The body's middle: where both flanks stand out most, or the one flank and the stem (the
    # other flank's few points there are noise).
    score = np.where(both_flanks, np.minimum(left, right),
                     np.maximum(left, right) + raised) / np.maximum(core, 1.0)
    labels, count = ndimage.label(bulge)
    found = []
    across, up = bands.basis
    for j in range(1, count + 1):
        members = np.flatnonzero(labels == j)
        # The window of bin k (np.convolve "same" with 4 taps: bins k-2..k+1) is centred on
        # its lower edge.
        along = float(edges[members[np.argmax(score[members])]])
        point = (run.p0 + along * run.direction + bands.middle * across
                 + bands.axis_height * up)
        found.append((along, point, d))
    return found


def _no_body(valve: Valve3D, runs: list[PipeRun3D], xyz: np.ndarray, cfg: StereoConfig,
             memo: dict | None = None) -> bool:
    """Whether the cloud shows a plain pipe where a valve was registered: a run's axis goes
    through it (or past an end by up to two diameters: the valve took the pipe's points there,
    which cut the run) and one of a valve body's two flanks
    (:func:`_body_bands`) holds not one point within a body's length of it, with at least
    ``cfg.plain_pipe_min_top_points`` points on the pipe's top there (the segmentation called a
    stretch of pipe top valve, and the models, whose body top is a pipe's, registered on it)
    and fewer than ``cfg.min_valve_points`` standing a stem's height over it (a valve whose
    body stereo left full of holes still shows its stem and handle)."""
    plain = []
    for run in runs:
        t = _foot_on_axis(run, valve.centre, -2.0 * run.diameter_m)
        if t is None:
            continue
        bands = _body_bands(run, xyz, memo)
        if bands is None:
            continue
        at = np.abs(bands.along - t) < VALVE_HALF_LENGTH * bands.diameter
        if np.sum(bands.top & at) >= cfg.plain_pipe_min_top_points:
            plain.append(np.sum(bands.raised & at) < cfg.min_valve_points
                         and not ((bands.left & at).any() and (bands.right & at).any()))
    return bool(plain) and all(plain)


def _bulge_valves(xyz: np.ndarray, runs: list[PipeRun3D], valves: list[Valve3D],
                  instances: np.ndarray, instance_class: dict[int, int], tree: cKDTree,
                  cfg: StereoConfig, memo: dict | None = None) -> list[Valve3D]:
    """Valves the segmentation missed (labelled pipe or background; the run goes through
    them): at each body bulge of a run (:func:`_body_bulges`) away from its ends and from other
    runs' ends (end caps and fittings' sockets are wider than the pipe too) and from the valves
    found, the valve models registered to the points there as to a labelled valve (the bulge's
    points for the labelled ones, the same fitness bar, its centre within a diameter of the
    bulge's). Each one's points (on its registered model) become its instance (in place)."""
    new: list[Valve3D] = []
    for run in runs:
        for along, centre, d in _body_bulges(run, xyz, cfg, memo):
            if not 2.0 * d < along < run.length_m - 2.0 * d or any(
                    min(np.linalg.norm(centre - o.p0), np.linalg.norm(centre - o.p1)) < 2.0 * d
                    for o in runs if o is not run) or any(
                    np.linalg.norm(centre - v.centre) < 2.0 * d for v in valves + new):
                continue
            from_centre = np.linalg.norm(xyz - centre, axis=1)
            near = np.flatnonzero(from_centre < max(cfg.steal_radius_m, d))
            t, lat, h = _run_frame(run, xyz[near])
            body = near[(np.abs(t - along) < VALVE_HALF_LENGTH * d)
                        & (np.abs(lat) < BODY_HALF_WIDTH * d)
                        & (h > -0.1 * d)]
            if len(body) < cfg.min_valve_points:
                continue
            _, transform, fitness, rmse = register_valve(
                xyz[near], -centre / np.linalg.norm(centre), d, cfg, xyz[body])
            if fitness < cfg.valve_min_fitness or np.linalg.norm(transform[:3, 3] - centre) > d:
                continue
            new.append(_new_valve(xyz, from_centre, (transform, fitness, rmse), d, body, tree,
                                  instances, instance_class, cfg))
    return new


def _check_runs(runs: list[PipeRun3D], cyl: Cylinder, points: np.ndarray, instance: int,
                cfg: StereoConfig) -> list[PipeRun3D]:
    """Runs of an instance the segmentation explained by the cylinder ``cyl``: a run across it
    shorter than a pipe run may be (``min_length_diameters``) is a skeleton branch off a ragged
    outline; with no run across left, the instance is one straight pipe and its run is the
    cylinder over the instance's extent."""
    cos_parallel = np.cos(np.radians(cfg.union_angle_deg))
    across = [run for run in runs if abs(run.direction @ cyl.direction) <= cos_parallel
              and run.length_m >= cfg.min_length_diameters * run.diameter_m]
    along = [run for run in runs if abs(run.direction @ cyl.direction) > cos_parallel]
    if across:
        return along + across
    # A straight pipe: one run, the cylinder over the instance's extent.
    _, t = cyl.axis_distance(points)
    lo, hi = max(t.min(), cyl.t_range[0]), min(t.max(), cyl.t_range[1])
    if hi - lo <= 0.0:
        return []
    return [PipeRun3D(cyl.point + lo * cyl.direction, cyl.point + hi * cyl.direction,
                      2.0 * cyl.radius, instance)]


def _straight(points: np.ndarray, diameter: float) -> bool:
    """Whether an instance's points lie along one line: all but the farthest 2 % within
    ``diameter`` of their principal axis (a pipe's visible top lies within half a diameter
    of it; an elbow's or a tee's other leg strays farther)."""
    centred = points - points.mean(0)
    axis = principal_axis(points)
    off = np.linalg.norm(centred - np.outer(centred @ axis, axis), axis=1)
    return bool(np.percentile(off, 98.0) < diameter)


def _principal_run(points: np.ndarray, instance: int, cfg: StereoConfig,
                   cyl: Cylinder | None) -> PipeRun3D:
    """One run along an instance's principal axis (its cylinder's radius when it has one),
    over its points' extent."""
    direction = principal_axis(points)
    point, direction, diameter = _axis_of(points, direction, cfg,
                                          None if cyl is None else cyl.radius)
    t = (points - point) @ direction
    return PipeRun3D(point + t.min() * direction, point + t.max() * direction, diameter,
                     instance)


def _valve_pipe_diameter(points: np.ndarray, cfg: StereoConfig, cyl: Cylinder | None) -> float:
    """The diameter of a pipe instance a valve sits on (its model's scale): the larger of its
    cylinder's and of the silhouette width (:func:`_instance_diameter`) of its points near the
    cylinder's axis (within one and a half radii: this pipe, not a branch of the instance);
    both read a pipe narrow (the cylinder is fitted to a narrow noisy arc of its top, the
    labels miss flanks), seldom wide. Without a cylinder, the silhouette's."""
    if cyl is None:
        return _instance_diameter(points, cfg, None)
    near = points[cyl.axis_distance(points)[0] < 1.5 * cyl.radius]
    if len(near) < cfg.min_pipe_points:
        return 2.0 * cyl.radius
    return max(2.0 * cyl.radius, _instance_diameter(near, cfg, None))


def _instance_diameter(points: np.ndarray, cfg: StereoConfig, cyl: Cylinder | None,
                       piece_m: float = 0.3) -> float:
    """An instance's pipe diameter: its cylinder's, else the median silhouette width
    (:func:`_silhouette_radius`, across each piece's principal axis) of pieces ``piece_m``
    long along the instance's principal axis (one width of a bent instance, an elbow's two
    legs, reads the bend as width)."""
    if cyl is not None:
        return 2.0 * cyl.radius

    def width(members: np.ndarray) -> float:
        return 2.0 * _silhouette_radius(members, principal_axis(members), cfg)

    t = (points - points.mean(0)) @ principal_axis(points)
    pieces = max(1, int(np.ptp(t) / piece_m))
    piece = np.minimum(((t - t.min()) / (np.ptp(t) + 1e-12) * pieces).astype(int), pieces - 1)
    fits = [width(points[piece == k]) for k in range(pieces) if np.sum(piece == k) >= 6]
    return float(np.median(fits)) if fits else width(points)
