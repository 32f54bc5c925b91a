"""Information Extraction Algorithm (IEA) of seed 000, on a labelled point cloud.

Steps (defaults from the authors' public code, see ``StereoConfig``):

1. instances: region growing of pipe and valve points (grow radius 0.04 m; pipes > 50
   points, valves > 30);
2. every valve takes the pipe points within 0.1 m of its centre (its body often looks like a
   pipe);
3. valve type and orientation: registration against the 2-way / 3-way valve models from 32 yaw
   starts (ICP threshold 0.015 m for a 6 cm pipe, fitness >= 0.4); a valve that registers worse
   is dropped and its points go back to their pipes;
4. pipe skeletons: each pipe instance voxelised (0.008 m) and flattened into its plane, closed
   (6x6) and opened (2x2), thinned; chains of >= 8 voxels between ends and junctions;
   junctions are connections (tees);
5. elbows where a chain bends more than 60 degrees over 10 voxels either side; the chain is cut
   there into straight runs;
6. runs of one pipe (across instances too) whose ends are within 0.15 m and directions within
   15 degrees are one run;
7. each straight run: its axis (a cylinder fit to its points), length, grip point;
8. valve direction refined from the pipes near it (one pipe: its direction; two or three with
   two parallel: theirs; three pipes: a 3-way valve).
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from scipy import ndimage
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from frontends.config import StereoConfig
from frontends.segmentation import (
    PIPE,
    VALVE,
    Cylinder,
    _basis,
    _cross,
    _fit_circle,
    downsample,
    shell_tolerance,
)
from frontends.skeleton import bends, flatten, prune, skeleton_chains, thin
from frontends.valve_models import VALVE_TYPES, load_valve_model

REFERENCE_DIAMETER_M = 0.06  # pipe diameter the seed's 0.015 m ICP threshold was set for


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
    centres = xyz[idx][reps]
    pairs = cKDTree(centres).query_pairs(cfg.grow_radius_m, output_type="ndarray")
    n = len(centres)
    graph = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(n, n))
    _, label = connected_components(graph, directed=False)
    point_label = label[inverse]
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


def register_valve(
    points: np.ndarray, up: np.ndarray, diameter: float, cfg: StereoConfig
) -> tuple[str, np.ndarray, float, float]:
    """Best (valve type, 4x4 sensor_T_model, fitness, rmse) of the models against ``points``.

    Every model, scaled to ``diameter``, starts at the points' centroid with its stem along
    ``up`` at each of the yaw steps; all starts are scored by their fraction of model points
    within the threshold, and ICP refines the best few (scoring every start by ICP as the seed
    does costs 64 ICP runs a valve for the same answer).
    """
    import open3d as o3d

    points = points[downsample(points, threshold_voxel(diameter, cfg))]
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
    starts.sort(key=lambda s: -s[0])
    target = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    best = ("2way", np.eye(4), 0.0, np.inf)
    for _, valve_type, transform in starts[:2]:
        source = o3d.geometry.PointCloud(  # half the model: the same fit at half the cost
            o3d.utility.Vector3dVector(load_valve_model(valve_type)[::2] * diameter)
        )
        result = o3d.pipelines.registration.registration_icp(
            source, target, threshold, transform,
            o3d.pipelines.registration.TransformationEstimationPointToPoint(),
            o3d.pipelines.registration.ICPConvergenceCriteria(max_iteration=15),
        )
        # Two-sided fitness: the model must explain the instance as well as the instance the
        # model, or any blob larger than a valve (a rock by a pipe) would score high.
        moved = np.asarray(source.transform(result.transformation).points)
        back, _ = cKDTree(moved).query(points, distance_upper_bound=threshold)
        fitness = min(float(result.fitness), float(np.isfinite(back).mean()))
        if fitness > best[2]:
            best = (valve_type, np.asarray(result.transformation), fitness,
                    float(result.inlier_rmse))
    return best


# ------------------------------------------------------------------------------ pipe runs


def _axis_of(points: np.ndarray, direction: np.ndarray, cfg: StereoConfig,
             radius: float | None = None):
    """Axis line (point, direction) and diameter of a straight run's points: a circle fit in
    the plane square to ``direction`` (the visible points lie on the top of the pipe), with
    the radius fixed when one is known (a narrow visible arc fixes it poorly)."""
    centroid = points.mean(0)
    u, v = _basis(direction)
    q = np.c_[(points - centroid) @ u, (points - centroid) @ v]
    r_min, r_max = (radius, radius) if radius else cfg.pipe_radius_range_m
    if len(q) < 6:
        return centroid, direction, 2.0 * r_min
    centre, radius = _fit_circle(q, r_min, r_max)
    # The axis lies on the far side of the visible surface from the sensor.
    point = centroid + centre[0] * u + centre[1] * v
    if (point - centroid) @ centroid < 0.0:
        point = centroid - centre[0] * u - centre[1] * v
    return point, direction, 2.0 * radius


def pipe_runs(xyz: np.ndarray, members: np.ndarray, instance: int, cfg: StereoConfig,
              cylinder: Cylinder | None = None):
    """Straight runs, elbows and connection points of one pipe instance; a run along the
    instance's segmentation ``cylinder`` (if any) takes that cylinder's axis and radius."""
    pts = xyz[members]
    flat = flatten(pts, cfg)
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
    for chain in chains:
        chain3d = flat.pixel_points(chain)
        # A bend with a leg shorter than the pipe is wide is the chain curling at its end.
        # The skeleton rounds an elbow over about a pipe width: look at least that far.
        lookahead = max(cfg.elbow_lookahead, int(np.ceil(width_px)))
        sharp = [b for b in bends(chain3d, lookahead, cfg.elbow_angle_deg)
                 if min_leg <= b < len(chain) - min_leg]
        cuts = [0, *sharp, len(chain) - 1]
        elbows += [chain3d[c] for c in cuts[1:-1]]
        for a, b in itertools.pairwise(cuts):
            if b - a + 1 < cfg.min_chain_voxels:
                continue
            direction = chain3d[b] - chain3d[a]
            if np.linalg.norm(direction) < 1e-6:
                continue
            direction /= np.linalg.norm(direction)
            # The run's points: those under its pixels (its width around the chain).
            near = tree.query_ball_point(chain[a:b + 1], r=cfg.closing_size, return_sorted=False)
            idx = np.unique(np.concatenate([np.asarray(n, int) for n in near]))
            parallel = cylinder is not None and abs(cylinder.direction @ direction) > np.cos(
                np.radians(cfg.union_angle_deg))
            if parallel:
                point, direction, diameter = cylinder.point, cylinder.direction, 2 * cylinder.radius
            else:
                radius = None if cylinder is None else cylinder.radius
                point, direction, diameter = _axis_of(pts[idx], direction, cfg, radius)
            t = (pts[idx] - point) @ direction
            runs.append(PipeRun3D(point + t.min() * direction, point + t.max() * direction,
                                  diameter, instance))
    tees = list(flat.pixel_points(junctions)) if len(junctions) else []
    return runs, elbows, _merge_points(tees, cfg.grow_radius_m)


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
    pairs = cKDTree(array).query_pairs(radius, output_type="ndarray")
    n = len(array)
    graph = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(n, n))
    _, label = connected_components(graph, directed=False)
    if return_labels:
        return label
    return [array[label == k].mean(0) for k in range(label.max() + 1)]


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
                if abs(a.direction @ b.direction) < cos_max:
                    continue
                gap = min(np.linalg.norm(p - q) for p in (a.p0, a.p1) for q in (b.p0, b.p1))
                if gap > cfg.union_distance_m:
                    continue
                # Also collinear: the gap between them must lie along the pipe, not across it.
                offset = b.p0 - a.p0
                across = np.linalg.norm(offset - (offset @ a.direction) * a.direction)
                if across > max(a.diameter_m, b.diameter_m):
                    continue
                ends = np.array([a.p0, a.p1, b.p0, b.p1])
                t = (ends - a.p0) @ a.direction
                runs[i] = PipeRun3D(a.p0 + t.min() * a.direction, a.p0 + t.max() * a.direction,
                                    max(a.diameter_m, b.diameter_m), a.instance)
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


def refine_valve(valve: Valve3D, runs: list[PipeRun3D], cfg: StereoConfig) -> None:
    """Seed 000's valve refinement from the pipes near its centre (in place)."""
    near = _near_runs(valve.centre, runs, cfg.valve_pipe_search_m)
    if not near:
        return
    cos_parallel = np.cos(np.radians(cfg.union_angle_deg))
    axis = None
    if len(near) == 1:
        axis = near[0].direction
    else:
        for i in range(len(near)):
            for j in range(i + 1, len(near)):
                if abs(near[i].direction @ near[j].direction) > cos_parallel:
                    axis = near[i].direction
    if len(near) >= 3:
        valve.valve_type = "3way"
    if axis is not None:
        valve.axis = axis if axis @ valve.axis >= 0 else -axis


def _cut_at_valves(runs: list[PipeRun3D], valves: list[Valve3D]) -> list[PipeRun3D]:
    """A run through a valve is two pipes joined by it: cut it over the valve body (one pipe
    diameter either side of the centre)."""
    for valve in valves:
        cut = []
        for run in runs:
            t = (valve.centre - run.p0) @ run.direction
            off = np.linalg.norm(run.p0 + t * run.direction - valve.centre)
            half = run.diameter_m
            if off > run.diameter_m or not (half < t < run.length_m - half):
                cut.append(run)
                continue
            for a, b in ((0.0, t - half), (t + half, run.length_m)):
                if b - a > half:
                    cut.append(PipeRun3D(run.p0 + a * run.direction, run.p0 + b * run.direction,
                                         run.diameter_m, run.instance))
        runs = cut
    return runs


def _classify_ends(runs, valves, elbows, tees, xyz, cfg) -> list[np.ndarray]:
    """Label each run end (elbow, tee, valve, a real end, or cut by the view) in place;
    returns the real pipe ends."""
    pipe_ends: list[np.ndarray] = []
    if not runs:
        return pipe_ends
    tree = cKDTree(xyz)
    for run in runs:
        for k, (end, outward) in enumerate(((run.p0, -run.direction), (run.p1, run.direction))):
            near = max(cfg.union_distance_m, run.diameter_m)
            if any(np.linalg.norm(end - v.centre) < near + run.diameter_m for v in valves):
                run.ends[k] = "valve"
            elif any(np.linalg.norm(end - e) < near for e in elbows):
                run.ends[k] = "elbow"
            elif any(np.linalg.norm(end - t) < near for t in tees):
                run.ends[k] = "tee"
            else:
                # The cloud goes on beyond the end (seabed seen there): the pipe really ends.
                # Nothing beyond: the view cut it.
                probe = end + outward * 2.0 * run.diameter_m
                ray = probe / np.linalg.norm(probe)
                depths = np.linspace(0.5, 1.5, 11) * np.linalg.norm(probe)
                dist, _ = tree.query(ray[None] * depths[:, None])
                if np.min(dist) < 2.0 * cfg.grow_radius_m:
                    run.ends[k] = "end"
                    pipe_ends.append(end.copy())
    return pipe_ends


def _instance_cylinder(points: np.ndarray, cylinders: Sequence[Cylinder], cfg) -> Cylinder | None:
    """The segmentation cylinder holding most (over half) of an instance's points, if any."""
    best, found = 0, None
    for cyl in cylinders:
        dist, _ = cyl.axis_distance(points)
        count = int(np.sum(np.abs(dist - cyl.radius) < shell_tolerance(points, cfg)))
        if count > max(best, len(points) // 2):
            best, found = count, cyl
    return found


def extract(
    xyz: np.ndarray, labels: np.ndarray, cfg: StereoConfig, cylinders: Sequence[Cylinder] = ()
) -> Extraction:
    """Run the IEA on a cloud ``xyz`` (N, 3) with per-point ``labels`` (0 / PIPE / VALVE);
    ``cylinders`` of a geometric segmentation give the pipe radii when present."""
    instances = np.full(len(xyz), -1)
    pipes = region_grow(xyz, np.flatnonzero(labels == PIPE), cfg, cfg.min_pipe_points)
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
    pipe_tree = [cKDTree(xyz[m]) for m in pipes]

    def diameter_at(centre: np.ndarray) -> float:
        near = [k for k, tree in enumerate(pipe_tree)
                if tree.query(centre, distance_upper_bound=cfg.valve_pipe_search_m)[0] < np.inf]
        if not near:
            return cfg.default_pipe_diameter_m
        return _instance_diameter(xyz[pipes[near[0]]], cfg, fitted[near[0]])

    clusters = region_grow(xyz, np.flatnonzero(labels == VALVE), cfg, cfg.min_valve_points)
    largest = max((diameter_at(xyz[m].mean(0)) for m in clusters), default=0.0)
    # A valve's body and handle can come apart in the segmentation; two valves are never
    # closer than a valve's length (1.5 pipe diameters from the centre either way).
    valves = []
    for members in _merge_close(xyz, clusters, 1.5 * largest):
        centre = xyz[members].mean(0)
        diameter = diameter_at(centre)
        # The seed's 0.1 m steal radius fits its 6 cm pipes; a valve body reaches one pipe
        # diameter either side of its centre.
        steal = max(cfg.steal_radius_m, diameter)
        stolen = np.flatnonzero((instances >= 0) & (np.linalg.norm(xyz - centre, axis=1) < steal))
        points = np.union1d(members, stolen)
        up = -centre / np.linalg.norm(centre)  # towards the downward-looking sensor
        valve_type, transform, fitness, rmse = register_valve(xyz[points], up, diameter, cfg)
        if fitness < cfg.valve_min_fitness:
            continue  # dropped: its stolen points stay with their pipes
        # The registered model says where the valve is: the points on it join (its body's
        # flanks often fall outside the steal radius or sit under the pipe label).
        model = load_valve_model(valve_type) * diameter @ transform[:3, :3].T + transform[:3, 3]
        near_centre = np.flatnonzero(np.linalg.norm(xyz - centre, axis=1) < 2.0 * diameter)
        gap, _ = cKDTree(model).query(xyz[near_centre], distance_upper_bound=threshold_voxel(
            diameter, cfg) * 3.0)
        points = np.union1d(points, near_centre[np.isfinite(gap)])
        vid = len(pipes) + len(valves)
        instances[points] = vid
        instance_class[vid] = VALVE
        axis = transform[:3, 0] / np.linalg.norm(transform[:3, 0])
        # The model's origin is the valve centre on the pipe axis; the mean of the points
        # (the seed's centre) sits on the visible top instead.
        valves.append(Valve3D(transform[:3, 3].copy(), axis, valve_type, fitness, rmse, points))
    runs, elbows, tees = [], [], []
    for k in range(len(pipes)):
        members = np.flatnonzero(instances == k)
        if len(members) < cfg.min_pipe_points:
            continue
        r, e, t = pipe_runs(xyz, members, k, cfg, fitted[k])
        if fitted[k] is not None:
            r = _check_runs(r, fitted[k], xyz[members], k, cfg)
            if len(r) == 1:
                e, t = [], []  # one straight pipe: its skeleton's bends and forks were noise
        runs += r
        elbows += e
        tees += t
    runs = unite_runs(runs, cfg)
    for valve in valves:
        refine_valve(valve, runs, cfg)
    runs = _cut_at_valves(runs, valves)
    pipe_ends = _classify_ends(runs, valves, elbows, tees, xyz, cfg)
    return Extraction(runs, valves, elbows, tees, pipe_ends, instances, instance_class)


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


def _instance_diameter(points: np.ndarray, cfg: StereoConfig, cyl: Cylinder | None) -> float:
    if cyl is not None:
        return 2.0 * cyl.radius
    direction = np.linalg.svd(points - points.mean(0), full_matrices=False)[2][0]
    return _axis_of(points, direction, cfg)[2]
