"""Geometric (no-training) segmentation of pipe and valve points in a stereo / laser cloud.

Pipes are found as cylinders: hypotheses come from two independent cues and are accepted by
geometry alone, so a colour shift between data sets can cost hypotheses but never invent a pipe.

- Hypotheses: (a) pairs of nearby points whose normals cross (the classic point + normal
  cylinder sample, good where normals are clean, e.g. simulated or laser clouds);
  (b) regions whose chromaticity stands out from the frame's own colour distribution (a painted
  pipe on rock; stereo normals on a 6 cm pipe are too noisy for (a)), whole and in local
  patches (a region holding a tee, an elbow or a valve is no one cylinder). Pair hypotheses
  are ranked by support, one per axis. What the accepted pipes leave of the pipe-coloured
  regions (a tee's branch, the run beyond a valve) is seeded and fitted again, each on the run
  through its seed.
- Shells follow the stereo noise: range noise lies along the viewing ray and the image plane
  is sharp, so a shell is as thick as the range noise at a pipe's top and thin at its
  silhouette (a thick one there takes in the seabed beside a thin pipe at range). A
  pipe-coloured seed has its circle fitted to the shell points of its colour.
- Acceptance: a least-squares cylinder whose radius is in the physical range of pipes, whose
  shell holds points along a continuous length of several diameters, whose visible arc is wide
  enough, and whose inside is empty (a pipe is solid; a rock surface cut by a cylinder is not).
  Without colour support it must also be clean (residual and normals at the range noise): the
  frame's own disparity noise, measured along its image rows, where it exceeds the config's.

Valves are compact clusters attached to an accepted pipe that stand out of its shell towards
the sensor (body, stem and handle are wider than the pipe), unless a wider accepted pipe
explains them (its socket where a thin branch joins it). Fittings (the sensor-facing half of a
socket a little wider than the pipe, along a run and just past its ends) are pipe, as in seed
000's labels.

Labels: 0 background, 1 pipe, 2 valve (the classes of seed 000).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from frontends.config import StereoConfig
from frontends.pointcloud_io import Cloud

BACKGROUND, PIPE, VALVE = 0, 1, 2


@dataclass(frozen=True)
class Cylinder:
    """An accepted pipe cylinder: axis ``point`` + t * ``direction`` for t in ``t_range``."""

    point: np.ndarray  # (3,) on the axis
    direction: np.ndarray  # (3,) unit
    radius: float
    t_range: tuple[float, float]
    rms: float  # shell residual, m

    def toward_sensor(self) -> np.ndarray:
        """Unit vector square to the axis from its midpoint towards the sensor (the origin)."""
        middle = self.point + 0.5 * (self.t_range[0] + self.t_range[1]) * self.direction
        up = -middle + (middle @ self.direction) * self.direction
        return up / np.linalg.norm(up)

    def axis_distance(self, xyz: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(distance to the axis line, position t along it) of points (N, 3)."""
        rel = xyz - self.point
        t = rel @ self.direction
        return np.linalg.norm(rel - t[:, None] * self.direction, axis=1), t


class AxisFrame(NamedTuple):
    """Where the points of a cloud lie from a cylinder's axis (:func:`axis_frames`)."""

    dist: np.ndarray  # (N,) distance to the axis line, m
    t: np.ndarray  # (N,) position along it, m (``Cylinder.axis_distance``)
    height: np.ndarray  # (N,) above the axis towards the sensor, m (``Cylinder.toward_sensor``)


def axis_frames(xyz: np.ndarray, cylinders: list[Cylinder]) -> list[AxisFrame]:
    """The :class:`AxisFrame` of every cylinder over the points ``xyz``: the shell, valve and
    fitting labels of one cloud all ask for them (one pass over the cloud a cylinder, not
    three)."""
    return [AxisFrame(*cyl.axis_distance(xyz), (xyz - cyl.point) @ cyl.toward_sensor())
            for cyl in cylinders]


@dataclass(frozen=True)
class Segmentation:
    """Per-point labels of a cloud and the pipe cylinders that produced them."""

    labels: np.ndarray  # (N,) uint8: 0 background, 1 pipe, 2 valve
    cylinders: list[Cylinder]


def column_bounds(a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(min, max) of every column of a (N, K) array, column by column: numpy reduces a narrow
    array along axis 0 an order of magnitude slower (exact either way)."""
    columns = range(a.shape[1])
    return np.array([a[:, k].min() for k in columns]), np.array([a[:, k].max() for k in columns])


def downsample(xyz: np.ndarray, voxel_m: float, return_inverse: bool = False):
    """Indices of one point per occupied voxel (the first in the array), for speed on dense
    clouds; with ``return_inverse`` also the voxel (index into the result) of every point."""
    keys = np.floor(xyz / voxel_m).astype(np.int64)
    lo, hi = column_bounds(keys)
    keys -= lo
    dims = hi - lo + 1
    flat = (keys[:, 0] * dims[1] + keys[:, 1]) * dims[2] + keys[:, 2]
    if not return_inverse:
        return np.unique(flat, return_index=True)[1]  # the inverse costs a scatter more
    _, first, inverse = np.unique(flat, return_index=True, return_inverse=True)
    return first, inverse.reshape(-1)


def estimate_normals(xyz: np.ndarray, knn: int) -> np.ndarray:
    """Unit normals (PCA of ``knn`` neighbours) facing the sensor at the origin."""
    import open3d as o3d

    # Vector3dVector copies float64 arrays in bulk but converts any other dtype point by
    # point (19 ms on 35k float32 points, against 0.5 ms): cast first (exact).
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(xyz.astype(np.float64)))
    cloud.estimate_normals(o3d.geometry.KDTreeSearchParamKNN(knn))
    normals = np.asarray(cloud.normals)
    flip = np.einsum("ij,ij->i", normals, xyz) > 0.0
    normals[flip] *= -1.0
    return normals


def range_sigma(z: np.ndarray, cfg: StereoConfig) -> np.ndarray:
    """Stereo range noise sigma_z = z^2 sigma_d / (f b), metres, at depths ``z``."""
    return np.asarray(z, float) ** 2 * cfg.disparity_noise_px / (cfg.focal_px * cfg.baseline_m)


def shell_tolerance(xyz: np.ndarray, cfg: StereoConfig) -> np.ndarray:
    """Half-width of a cylinder shell at each point: a fixed part plus two range sigmas."""
    return cfg.shell_tolerance_m + 2.0 * range_sigma(xyz[:, 2], cfg)


def ray_noise(xyz: np.ndarray, cfg: StereoConfig) -> tuple[np.ndarray, np.ndarray]:
    """Squared stereo noise sigmas (range along each point's viewing ray, image plane across
    it) at points ``xyz``, m^2."""
    z = np.maximum(np.asarray(xyz[:, 2], float), 1e-3)
    return range_sigma(z, cfg) ** 2, (z * cfg.pixel_noise_px / cfg.focal_px) ** 2


def shell_halfwidth(cos_ray: np.ndarray, noise2: tuple[np.ndarray, np.ndarray],
                    cfg: StereoConfig) -> np.ndarray:
    """Half-width of a cylinder shell at points whose radial direction makes the cosine
    ``cos_ray`` with their viewing ray: the fixed part plus two sigmas of the stereo noise
    (``ray_noise``) along the radial direction. Range noise lies along the ray and the image
    plane is sharp, so the shell is thin at a pipe's silhouette, where a thick one takes in
    the seabed beside a thin pipe at range."""
    range2, lateral2 = noise2
    cos2 = cos_ray**2
    return cfg.shell_tolerance_m + 2.0 * np.sqrt(range2 * cos2 + lateral2 * (1.0 - cos2))


def shell_widest(noise2: tuple[np.ndarray, np.ndarray], cfg: StereoConfig) -> np.ndarray:
    """The widest ``shell_halfwidth`` over all directions at points of stereo noise
    ``noise2`` (``ray_noise``): a bound for a first cut before the direction-dependent test."""
    return cfg.shell_tolerance_m + 2.0 * np.sqrt(np.maximum(*noise2))


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Cross product of two 3-vectors (np.cross costs ~20x more on single vectors)."""
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2],
                     a[0] * b[1] - a[1] * b[0]])


def _basis(direction: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors completing the unit ``direction`` to a right-handed frame."""
    helper = np.array([0.0, 0.0, 1.0]) if abs(direction[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    u = _cross(direction, helper)
    u /= np.sqrt(u @ u)
    return u, _cross(direction, u)


def principal_axis(points: np.ndarray) -> np.ndarray:
    """The unit direction of largest spread of ``points`` (N, 3) about their mean (PCA)."""
    return np.linalg.svd(points - points.mean(0), full_matrices=False)[2][0]


# The tiny ridge of ``_fit_circle``'s normal equations (keeps a degenerate sample solvable).
_RIDGE = 1e-12 * np.eye(3)


def _fit_circle(
    q: np.ndarray, r_min: float, r_max: float, init: tuple[np.ndarray, float] | None = None
) -> tuple[np.ndarray, float]:
    """Circle (centre, radius) through 2-D points ``q``: from ``init`` or an algebraic fit, a
    few Gauss-Newton steps with the radius kept in [r_min, r_max] (a narrow visible arc leaves
    it ill-posed)."""
    # Matrices filled in place rather than rebuilt by np.c_ each step (same values, less
    # overhead: this runs ~40 times a frame).
    a = np.empty((len(q), 3))
    a[:, 2] = -1.0
    if init is None:
        a[:, :2] = -2.0 * q
        (cx, cy, c0), *_ = np.linalg.lstsq(-a, (q**2).sum(1), rcond=None)
        init = (np.array([cx, cy]), np.sqrt(max(c0 + cx**2 + cy**2, 0.0)))
    # Scalars clipped by min / max (np.clip's overhead on a scalar is most of a step's).
    centre = np.asarray(init[0], float)
    radius = min(max(float(init[1]), r_min), r_max)
    for _ in range(5):
        towards = centre - q  # the Jacobian's rows point this way: no negation pass
        dist = np.sqrt(np.einsum("ij,ij->i", towards, towards))
        np.maximum(dist, 1e-9, out=dist)
        np.divide(towards, dist[:, None], out=a[:, :2])
        # The 3x3 normal equations (the same step as lstsq, at a fraction of its overhead).
        step = np.linalg.solve(a.T @ a + _RIDGE, a.T @ (radius - dist))
        centre = centre + step[:2]
        radius = min(max(radius + float(step[2]), r_min), r_max)
        if abs(step[0]) + abs(step[1]) + abs(step[2]) < 1e-6:
            break  # converged to well under the noise
    return centre, radius


# Hypotheses scored together by ``_CylinderFitter.support``.
_SUPPORT_CHUNK = 32


class _CylinderFitter:
    """Fits and scores cylinder hypotheses on one (downsampled) cloud with normals."""

    def __init__(
        self, xyz: np.ndarray, normals: np.ndarray, salient: np.ndarray, cfg: StereoConfig,
        noise_ratio: float = 1.0,
    ) -> None:
        self.xyz, self.normals, self.salient, self.cfg = xyz, normals, salient, cfg
        # The frame's disparity noise over the config's: the clean-cylinder tests of ``accept``
        # allow for it.
        self.noise_ratio = noise_ratio
        # The geometry is float64 whatever ``xyz`` is (float32 from the clouds): cast once here
        # rather than in every pass over the points (exact, so the results are the same).
        self.xyz64 = np.asarray(xyz, np.float64)
        self.tol = shell_tolerance(xyz, cfg)
        self.noise2 = ray_noise(xyz, cfg)
        # A cheap first cut before the direction-dependent width.
        self.widest = shell_widest(self.noise2, cfg)
        self.r_min, self.r_max = cfg.pipe_radius_range_m
        # |x|^2 of every point (for the expanded distances of ``support`` and ``shell``) and |x|,
        # its distance along the viewing ray.
        self.norm2 = np.einsum("ij,ij->i", self.xyz64, self.xyz64)
        self.range_m = np.sqrt(self.norm2)

    def subset(self, idx: np.ndarray, only: tuple[str, ...] | None = None) -> _CylinderFitter:
        """A fitter of the points ``idx`` alone: every per-point attribute (an array with a row
        a point, or a tuple of them) sliced from this one's rather than computed again (refine
        takes a subset each call), every other attribute shared. With ``only``, the per-point
        attributes named there alone are kept (the rest left out: slicing them is most of the
        cost)."""
        if np.asarray(idx).dtype == bool:
            idx = np.flatnonzero(idx)  # one pass over the mask, not one an array
        n = len(self.xyz)

        def per_point(value):
            return isinstance(value, np.ndarray) and value.ndim > 0 and len(value) == n

        sub = object.__new__(_CylinderFitter)
        for name, value in vars(self).items():
            wanted = only is None or name in only
            if per_point(value):
                if wanted:
                    setattr(sub, name, value[idx])
            elif isinstance(value, tuple) and value and all(map(per_point, value)):
                if wanted:
                    setattr(sub, name, tuple(v[idx] for v in value))
            else:
                setattr(sub, name, value)  # shared
        return sub

    def shell(self, point, direction, radius, thin_flanks: bool = True
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(shell mask, radial distance, t) of every point for one cylinder; with
        ``thin_flanks`` the shell's half-width follows the direction (``shell_halfwidth``),
        else it is the top's (``shell_tolerance``: range noise only) everywhere."""
        # rel = x - p expanded as in ``support``: t = x.d - p.d, |radial|^2 = |rel|^2 - t^2 and
        # radial.x = |x|^2 - p.x - t (x.d), from one (N, 3) @ (3, 2) product.
        xp, xd = (self.xyz64 @ np.column_stack((point, direction))).T
        t = xd - point @ direction
        dist = np.sqrt(np.maximum(self.norm2 - 2.0 * xp + point @ point - t**2, 1e-24))
        residual = np.abs(dist - radius)
        # Facing the sensor (the visible arc of a solid pipe is the half nearer the camera) and
        # the thin flanks tested at the points within the shell's widest reach alone.
        idx = np.flatnonzero(residual < (self.widest if thin_flanks else self.tol))
        toward = self.norm2[idx] - xp[idx] - t[idx] * xd[idx]
        facing = toward < 0.0
        idx, toward = idx[facing], toward[facing]
        if thin_flanks:
            idx = idx[residual[idx] < shell_halfwidth(
                toward / (dist[idx] * self.range_m[idx]),
                (self.noise2[0][idx], self.noise2[1][idx]), self.cfg)]
        in_shell = np.zeros(len(dist), bool)
        in_shell[idx] = True
        return in_shell, dist, t

    def longest_run(self, t: np.ndarray, seed: np.ndarray | None = None) -> tuple[float, float]:
        """The longest interval of ``t`` with no gap wider than the allowed one; with ``seed``
        (a mask over ``t``) the one holding most seed points, the longest of those."""
        order = np.argsort(t)
        ts = t[order]
        breaks = np.flatnonzero(np.diff(ts) > self.cfg.max_gap_m)
        starts = np.concatenate(([0], breaks + 1))  # (np.r_ costs several times more)
        ends = np.append(breaks, len(ts) - 1)
        score = ts[ends] - ts[starts]
        if seed is not None and seed.any():
            # Seed points first; the length (scaled under one point) breaks ties.
            score = np.add.reduceat(seed[order].astype(float), starts) + score / (score.max() + 1.0)
        best = int(np.argmax(score))
        return float(ts[starts[best]]), float(ts[ends[best]])

    def run_members(self, point, direction, radius) -> np.ndarray | None:
        """Indices of the shell points on the longest continuous run of one hypothesis."""
        in_shell, _, t = self.shell(point, direction, radius)
        if in_shell.sum() < 2:
            return None
        lo, hi = self.longest_run(t[in_shell])
        if hi - lo < self.cfg.min_pipe_length_m:
            return None
        return np.flatnonzero(in_shell & (t >= lo) & (t <= hi))

    def support(self, hypotheses: list[tuple]) -> np.ndarray:
        """Shell points whose normals agree with the cylinder, for every hypothesis at once
        (ranks hypotheses: a rock patch fills a thick shell too, with the wrong normals).
        Hypotheses go ``_SUPPORT_CHUNK`` at a time: a chunk's (hypothesis, point) arrays stay
        in cache, and no count depends on the chunking."""
        point = np.array([h[0] for h in hypotheses])  # (H, 3)
        direction = np.array([h[1] for h in hypotheses])
        radius = np.array([h[2] for h in hypotheses])[:, None]
        cos_limit = np.cos(np.radians(2.0 * self.cfg.max_normal_error_deg))
        counts = np.zeros(len(hypotheses), np.int64)
        for lo in range(0, len(hypotheses), _SUPPORT_CHUNK):
            part = slice(lo, lo + _SUPPORT_CHUNK)
            counts[part] = self._support_counts(point[part], direction[part], radius[part],
                                                cos_limit)
        return counts

    def _support_counts(self, point: np.ndarray, direction: np.ndarray, radius: np.ndarray,
                        cos_limit: float) -> np.ndarray:
        """``support`` of the hypotheses (H, 3) points, (H, 3) directions, (H, 1) radii."""
        xyz = self.xyz64
        # Every dot product of rel = x - p with a vector w expanded as x.w - p.w, so the work is
        # a few (N, 3) @ (3, H) products instead of (H, N, 3) temporaries (about 3x faster):
        # t = rel.d, |radial|^2 = |rel|^2 - t^2, radial.w = rel.w - t (d.w).
        xd, xp = xyz @ direction.T, xyz @ point.T  # (N, H)
        t = xd - np.sum(point * direction, 1)
        rel2 = (self.norm2[:, None] - 2.0 * xp + np.sum(point**2, 1)).T
        dist = np.sqrt(np.maximum(rel2 - t.T**2, 1e-18))  # (H, N)
        residual = np.abs(dist - radius)
        # The side towards the sensor, the thin shell and the normals only at the (hypothesis,
        # point) pairs in the widest shell, not over all of them.
        h, n = np.nonzero(residual < self.widest)
        toward = self.norm2[n] - xp[n, h] - t[n, h] * xd[n, h]
        facing = toward < 0.0
        h, n, toward = h[facing], n[facing], toward[facing]
        dist = dist[h, n]
        thin = residual[h, n] < shell_halfwidth(
            toward / (dist * self.range_m[n]), (self.noise2[0][n], self.noise2[1][n]), self.cfg)
        h, n, dist = h[thin], n[thin], dist[thin]
        # radial.n = rel.n - t (d.n).
        normals = self.normals[n]
        normal_dot = (np.einsum("ij,ij->i", xyz[n] - point[h], normals)
                      - t[n, h] * np.einsum("ij,ij->i", direction[h], normals))
        return np.bincount(h[normal_dot / dist > cos_limit], minlength=len(point))

    def refine(
        self, members: np.ndarray, start: tuple | None = None, iterations: int = 3,
        colour_only: bool = True, on_seed: bool = False,
    ) -> Cylinder | None:
        """Least-squares cylinder from the points ``members`` (indices), re-selecting the shell
        inliers each iteration, from a ``start`` (point, direction, radius) hypothesis or from
        the points' principal axis; ``None`` when no cylinder of a pipe's radius fits. With
        ``colour_only``, members mostly of pipe colour have their circle fitted to the shell
        points of pipe colour only (at range the shell of a thin pipe takes in the seabed beside
        it, which pulls the radius out). With ``on_seed`` the run is the one through the
        members (not the longest on the axis line, which can be a crossing pipe's or a
        ridge's), and a step that loses the pipe keeps the last cylinder."""
        pts = self.xyz[members]
        if len(pts) < self.cfg.min_pipe_points:
            return None
        centroid = pts.mean(0)
        colour = colour_only and self.salient[members].mean() >= self.cfg.colour_support
        if start is None:
            direction = principal_axis(pts)
            init, line_point = None, centroid
        else:
            line_point, direction, radius = start
            u, v = _basis(direction)
            init = (np.array([(line_point - centroid) @ u, (line_point - centroid) @ v]), radius)
        # Only points near the starting line can join (keeps the iterations cheap).
        reach = 1.5 * (self.r_max if start is None else start[2]) + 0.03
        # Squared distance to the line |rel|^2 - (rel.d)^2 expanded in x.p and x.d: two
        # matrix-vector products over the cloud instead of (N, 3) temporaries. (Rounding can
        # only move points at the edge of the reach, a wide margin around any shell.)
        along = self.xyz64 @ direction - line_point @ direction
        rel2 = self.norm2 - 2.0 * (self.xyz64 @ line_point) + line_point @ line_point
        near = np.flatnonzero(rel2 - along**2 < reach**2)
        # The iterations' shells need the near points' geometry (and colour) alone; the few
        # points each one keeps are read from this fitter.
        sub = self.subset(near, ("xyz64", "norm2", "tol", "salient"))
        seed = None
        if on_seed:
            seed = np.zeros(len(self.xyz), bool)
            seed[members] = True
            seed = seed[near]
        cylinder = None
        for iteration in range(iterations):
            u, v = _basis(direction)
            # A few hundred points pin a circle down as well as thousands.
            sample = pts[:: max(1, len(pts) // 400)] - centroid
            q = np.column_stack((sample @ u, sample @ v))
            centre, radius = _fit_circle(q, self.r_min, self.r_max, init)
            point = centroid + centre[0] * u + centre[1] * v
            # The whole-width shell: its flanks hold the points that pin the radius down.
            in_shell, dist, t = sub.shell(point, direction, radius, thin_flanks=False)
            if in_shell.sum() < self.cfg.min_pipe_points:
                # (A remnant's circle fitted to a narrow arc of its colour can run off to a
                # radius bound and leave the shell.)
                return cylinder if on_seed else None
            lo, hi = sub.longest_run(t[in_shell], None if seed is None else seed[in_shell])
            keep = in_shell & (t >= lo) & (t <= hi)
            rms = float(np.sqrt(np.mean((dist[keep] - radius) ** 2)))
            cylinder = Cylinder(point, direction, radius, (lo, hi), rms)
            if iteration == iterations - 1:
                break  # the update below would go unused
            if colour:
                on_pipe = keep & sub.salient
                if on_pipe.sum() >= self.cfg.min_pipe_points:
                    keep = on_pipe
            kept = near[keep]
            pts = self.xyz[kept]
            # Axis direction from the axis points p - r n of the shell (robust for short runs).
            axis_pts = pts - radius * self.normals[kept]
            centroid = pts.mean(0)
            new_dir = principal_axis(axis_pts)
            direction = new_dir if abs(new_dir @ direction) > np.cos(np.radians(20)) else direction
            u, v = _basis(direction)
            init = (np.array([(point - centroid) @ u, (point - centroid) @ v]), radius)
        return cylinder

    def accept(self, cyl: Cylinder) -> np.ndarray | None:
        """Indices of the cylinder's points when it passes the physical tests, else ``None``."""
        cfg = self.cfg
        lo, hi = cyl.t_range
        # The tests on the cylinder alone first: they spare a pass over the points.
        if hi - lo < max(cfg.min_pipe_length_m, cfg.min_length_diameters * 2.0 * cyl.radius):
            return None
        if cyl.rms > 0.5 * cyl.radius:
            return None
        in_shell, dist, t = self.shell(cyl.point, cyl.direction, cyl.radius)
        along = (t >= lo) & (t <= hi)
        keep = in_shell & along
        if keep.sum() < cfg.min_pipe_points:
            return None
        up = cyl.toward_sensor()
        side = _cross(cyl.direction, up)
        # Height above the axis (towards the sensor) and offset beside it of every point: the
        # height where a test asks for it.
        up_side = self.xyz64 @ np.column_stack((up, side))
        up_at_axis = cyl.point @ up
        # A solid pipe hides everything inside the half of its bore facing the sensor; a rock
        # cut by a cylinder does not. (The far half fills with stereo smear at the silhouette.)
        bore = np.flatnonzero(along & (dist < cyl.radius - self.tol))
        if np.count_nonzero(up_side[bore, 0] - up_at_axis > 0.0) > (
                cfg.max_inside_fraction * keep.sum()):
            return None
        # A pipe stands out of what it lies on: beside its silhouette the surface drops below
        # the axis. A cylinder fitted to the top of a larger rock has the rock continuing there.
        lateral = np.abs(up_side[:, 1] - cyl.point @ side)
        beside = np.flatnonzero(along & (lateral > 1.3 * cyl.radius) & (lateral < 2.5 * cyl.radius))
        if len(beside) >= 5 and np.median(up_side[beside, 0] - up_at_axis) > (
                cfg.max_side_height * cyl.radius):
            return None
        u, v = _basis(cyl.direction)
        rel = self.xyz64[keep] - cyl.point
        angle = np.arctan2(rel @ v, rel @ u)
        if np.degrees(np.ptp(np.unwrap(np.sort(angle)))) < cfg.min_arc_deg:
            return None
        # Support along the whole length: most 2-diameter bins of the run hold shell points.
        bins = np.floor((t[keep] - lo) / max(2.0 * cyl.radius, 0.03)).astype(int)
        n_bins = int(bins.max()) + 1
        if np.unique(bins).size < cfg.min_bin_support * n_bins:
            return None
        if self.salient[keep].mean() < cfg.colour_support:
            # Without colour support the shape alone must be a clean cylinder: residual at the
            # range noise and normals square to the axis.
            sigma = self.noise_ratio * float(np.median(range_sigma(self.xyz[keep, 2], cfg)))
            if cyl.rms > 2.0 * sigma + 0.002:
                return None
            # Over the whole-width shell: the flanks, where the thin shell keeps few points,
            # have the cleaner normals (range noise runs along them there).
            wide = self.shell(cyl.point, cyl.direction, cyl.radius, thin_flanks=False)[0] & along
            rel = self.xyz64[wide] - cyl.point
            radial = rel - np.outer(rel @ cyl.direction, cyl.direction)
            radial /= np.linalg.norm(radial, axis=1, keepdims=True)
            cos = np.abs(np.einsum("ij,ij->i", radial, self.normals[wide]))
            # PCA normals err in proportion to the range noise over their neighbourhood.
            limit = cfg.max_normal_error_deg * self.noise_ratio
            if np.degrees(np.arccos(np.median(np.clip(cos, 0.0, 1.0)))) > limit:
                return None
        return np.flatnonzero(keep)


def _colour_regions(xyz: np.ndarray, rgb: np.ndarray, cfg: StereoConfig) -> list[np.ndarray]:
    """Regions whose chromaticity is far (robust Mahalanobis) from the frame's distribution."""
    total = np.maximum(rgb.sum(1, keepdims=True), 1e-3)
    chroma = (rgb / total)[:, :2]
    median = np.median(chroma, axis=0)
    dev = chroma - median
    spread = np.linalg.norm(dev, axis=1)
    cov = np.cov(dev[spread < np.percentile(spread, 90)].T)  # the frame's own colours
    d2 = np.einsum("ij,jk,ik->i", dev, np.linalg.inv(cov + 1e-9 * np.eye(2)), dev)
    # The brightest channel column by column (numpy's max along a 3-wide axis is ~50x slower).
    brightest = np.maximum(np.maximum(rgb[:, 0], rgb[:, 1]), rgb[:, 2])
    salient = np.flatnonzero((d2 > cfg.colour_sigma**2) & (brightest > 0.15))
    return _components(xyz, salient, cfg.grow_radius_m, cfg.min_pipe_points)


def height_above_ground(xyz: np.ndarray, cfg: StereoConfig) -> np.ndarray:
    """Height of every point towards the sensor above the ground around it: the median depth
    of a window several pipe diameters wide (a grid of ``raised_cell_m`` cells, median over
    ``raised_window_cells``) minus the point's depth, m."""
    cell = cfg.raised_cell_m
    ij = np.floor(xyz[:, :2] / cell).astype(int)
    lo, hi = column_bounds(ij)
    ij -= lo
    shape = tuple(hi - lo + 1)
    flat = ij[:, 0] * shape[1] + ij[:, 1]
    # Per-cell medians at once: points sorted by cell, then depth; the middle one (the mean of
    # the middle two) of each cell's run.
    # One sort of a float key, the cell plus the depth scaled into [0, 0.5): the order of the
    # two-key lexsort (the key resolves depths far finer than float32 ones differ), faster.
    depth = np.asarray(xyz[:, 2], np.float64)
    order = np.argsort(flat + 0.5 * (depth - depth.min()) / (np.ptp(depth) + 1e-9))
    z_sorted = xyz[order, 2]
    first = np.r_[True, np.diff(flat[order]) > 0]
    starts = np.flatnonzero(first)
    counts = np.diff(np.r_[starts, len(order)])
    occupied = flat[order][starts]
    depth = np.full(shape[0] * shape[1], np.nan)
    depth[occupied] = 0.5 * (z_sorted[starts + (counts - 1) // 2] + z_sorted[starts + counts // 2])
    grid = depth.reshape(shape)
    # Empty cells take the frame's median so the window median stays defined. The window
    # medians (scipy's median_filter with mode "nearest": the middle of the window's sorted
    # values, edge cells repeated) at the occupied cells alone, the only ones a point reads.
    size = cfg.raised_window_cells
    padded = np.pad(np.where(np.isnan(grid), np.nanmedian(grid), grid),
                    ((size // 2, (size - 1) // 2),) * 2, mode="edge")
    windows = sliding_window_view(padded, (size, size))[np.divmod(occupied, shape[1])]
    ground = np.partition(windows.reshape(len(occupied), -1), size * size // 2,
                          axis=1)[:, size * size // 2]
    cell_of = np.empty(len(flat), np.intp)
    cell_of[order] = np.cumsum(first) - 1  # each point's index among the occupied cells
    return ground[cell_of] - xyz[:, 2]


def _raised_regions(xyz: np.ndarray, cfg: StereoConfig) -> list[np.ndarray]:
    """Regions standing above the ground around them (a pipe lies on the seabed): points
    higher than the smallest pipe radius above it (``height_above_ground``); the largest few,
    where cylinder hypotheses are drawn."""
    height = height_above_ground(xyz, cfg)
    raised = np.flatnonzero(height > cfg.pipe_radius_range_m[0] + 3.0 * range_sigma(
        xyz[:, 2], cfg))
    regions = _components(xyz, raised, cfg.grow_radius_m, cfg.min_pipe_points)
    return sorted(regions, key=len, reverse=True)[: cfg.raised_seeds]


def radius_components(points: np.ndarray, radius: float) -> np.ndarray:
    """Connected-component label (N,) of every point, points closer than ``radius`` joined;
    components numbered in the order of their first points."""
    # The tree only lists the pairs, whose order the components do not depend on: an
    # unbalanced (sliding midpoint) one builds and answers faster.
    pairs = cKDTree(points, balanced_tree=False).query_pairs(radius, output_type="ndarray")
    n = len(points)
    # The graph in CSR built here (rows grouped by one sort of the first indices): from COO,
    # scipy also sorts every row and sums duplicates, which a pair list never has. The
    # components do not depend on the order within a row.
    indptr = np.zeros(n + 1, np.int64)
    np.cumsum(np.bincount(pairs[:, 0], minlength=n), out=indptr[1:])
    columns = pairs[np.argsort(pairs[:, 0]), 1]
    graph = csr_matrix((np.ones(len(pairs)), columns, indptr), shape=(n, n))
    return connected_components(graph, directed=False)[1]


def _components(xyz: np.ndarray, idx: np.ndarray, radius: float, min_size: int) -> list[np.ndarray]:
    """Connected components (points closer than ``radius``) of ``xyz[idx]`` with >= min_size."""
    if len(idx) < min_size:
        return []
    label = radius_components(xyz[idx], radius)
    counts = np.bincount(label)
    return [idx[label == k] for k in np.flatnonzero(counts >= min_size)]


def _pair_hypotheses(
    fitter: _CylinderFitter, tree: cKDTree, rng: np.random.Generator, count: int,
    focus: np.ndarray,
):
    """Cylinders (point, direction, radius) from pairs of points with crossing normals; a
    quarter of the first points are drawn from ``focus`` (raised regions, where pipes lie),
    a quarter from where the surface turns away from the dominant (seabed) normal, as a pipe's
    flanks do, and the rest uniformly; partners are looked up in ``tree`` (of ``fitter.xyz``)."""
    xyz, normals = fitter.xyz, fitter.normals
    dominant = np.median(normals, axis=0)
    dominant /= np.linalg.norm(dominant)
    turned = np.flatnonzero(normals @ dominant < np.cos(np.radians(20.0)))
    i = rng.integers(0, len(xyz), count)
    quarter = count // 4
    for part, pool in enumerate((focus, turned)):
        if len(pool):
            i[part * quarter:(part + 1) * quarter] = pool[rng.integers(0, len(pool), quarter)]
    # The partner lies in the tangent plane at a distance of the order of a pipe radius
    # (log-uniform over the range): across a pipe, so that the two normals differ.
    offset = rng.normal(size=(count, 3))
    offset -= np.einsum("ij,ij->i", offset, normals[i])[:, None] * normals[i]
    length = np.exp(rng.uniform(np.log(fitter.r_min), np.log(fitter.r_max), (count, 1)))
    offset *= length / np.maximum(np.linalg.norm(offset, axis=1, keepdims=True), 1e-12)
    _, j = tree.query(xyz[i] + offset)
    direction = np.cross(normals[i], normals[j])
    sin = np.linalg.norm(direction, axis=1)
    ok = (sin > np.sin(np.radians(10))) & (i != j)
    i, j, direction = i[ok], j[ok], direction[ok] / sin[ok, None]
    # p = c + r n at both points, least squares: both normals are square to the axis, so
    # r = (dp . dn) / |dn|^2 and c = mean(p) - r mean(n) lies on the axis.
    dp, dn = xyz[i] - xyz[j], normals[i] - normals[j]
    r = np.einsum("ij,ij->i", dp, dn) / np.maximum(np.einsum("ij,ij->i", dn, dn), 1e-12)
    centre = 0.5 * (xyz[i] + xyz[j]) - 0.5 * r[:, None] * (normals[i] + normals[j])
    # r > 0: normals point away from the axis (convex towards the sensor).
    good = (r >= fitter.r_min) & (r <= fitter.r_max)
    return list(zip(centre[good], direction[good], r[good].tolist(), strict=True))


def patches(xyz: np.ndarray, tree: cKDTree, members: np.ndarray, rng: np.random.Generator,
            cfg: StereoConfig) -> list[np.ndarray]:
    """Up to ``cfg.patch_seeds`` local pieces (index arrays) of the points ``members`` of
    ``xyz`` (``tree`` its KD-tree): the members within 2.5 of the largest pipe radii of a
    randomly drawn member each, pieces short enough to be straight pipe."""
    radius = 2.5 * cfg.pipe_radius_range_m[1]
    picks = members[rng.choice(len(members), min(cfg.patch_seeds, len(members)), replace=False)]
    # Membership through a mask over the sorted balls: the indices np.intersect1d gives, without
    # its sorting of both sets per patch (most of the time patches took).
    is_member = np.zeros(len(xyz), bool)
    is_member[members] = True
    balls = tree.query_ball_point(xyz[picks], radius, return_sorted=True)
    return [ball[is_member[ball]] for ball in map(np.asarray, balls)]


def _same_axis(a: tuple, b: tuple) -> bool:
    """Whether two cylinder hypotheses (point, direction, radius) share an axis: parallel
    within 10 degrees, each point within the larger radius of the other's axis line."""
    if abs(a[1] @ b[1]) < np.cos(np.radians(10.0)):
        return False
    rel = a[0] - b[0]
    return bool(np.linalg.norm(rel - (rel @ b[1]) * b[1]) < max(a[2], b[2]))


def measured_disparity_noise(xyz: np.ndarray, cfg: StereoConfig) -> float | None:
    """Disparity noise sigma of a stereo cloud in image order (pixels), from the second
    differences of disparity along image rows: a plane's disparity is affine in the pixel
    coordinates, so over three equally spaced pixels of a row it cancels and leaves the noise
    (variance 6 sigma^2). Only points beyond ``noise_min_depth_m`` count (nearer, the seabed's
    millimetre relief shows in disparity as much as the noise); ``None`` when fewer than
    ``noise_min_triples`` triples qualify (a cloud out of image order has none). A quarter of
    the cloud, in runs of 64 successive points, is plenty (and a quarter of the time)."""
    runs = len(xyz) // 256
    xyz = np.asarray(xyz[: 256 * runs], np.float32).reshape(runs, 4, 64, 3)[:, 0].reshape(-1, 3)
    depth = np.maximum(xyz[:, 2], 1e-3)
    u, v = (cfg.focal_px * xyz[:, :2] / depth[:, None]).T
    step, next_step = u[1:-1] - u[:-2], u[2:] - u[1:-1]
    triple = ((np.abs(v[2:] - v[:-2]) < 0.5) & (step > 0.0)
              & (np.abs(next_step - step) < 0.25 * step) & (depth[1:-1] > cfg.noise_min_depth_m))
    if triple.sum() < cfg.noise_min_triples:
        return None
    disparity = cfg.focal_px * cfg.baseline_m / depth
    second = (disparity[:-2] - 2.0 * disparity[1:-1] + disparity[2:])[triple]
    # The median absolute value of a normal variable is 0.6745 sigma.
    return float(np.median(np.abs(second)) / (0.6745 * np.sqrt(6.0)))


def find_pipes(xyz: np.ndarray, rgb: np.ndarray | None, cfg: StereoConfig) -> list[Cylinder]:
    """Accepted pipe cylinders in a cloud: every hypothesis refined and tested, then the best
    supported first, skipping any whose points an accepted one mostly holds already."""
    keep = downsample(xyz, cfg.seg_voxel_m)
    pts = xyz[keep]
    if len(pts) < cfg.min_pipe_points:
        return []
    rng = np.random.default_rng(cfg.seed)
    salient = np.zeros(len(pts), bool)
    seeds: list[tuple[np.ndarray, tuple | None]] = []
    if rgb is not None and cfg.use_colour_hypotheses:
        for region in _colour_regions(pts, rgb[keep], cfg):
            salient[region] = True
            seeds.append((region, None))
    # Turbidity and weak texture raise the noise above the rig's nominal value (the config's,
    # kept as the floor). Measured on the cloud as given: the downsampled one is out of image
    # order.
    measured = measured_disparity_noise(xyz, cfg)
    ratio = 1.0 if measured is None else max(1.0, measured / cfg.disparity_noise_px)
    fitter = _CylinderFitter(pts, estimate_normals(pts, cfg.normal_knn), salient, cfg, ratio)
    # One tree for the patches and the pair partners; unbalanced (sliding midpoint) builds in
    # three quarters of the time and answers these queries as fast, with the same answers
    # (nearest points and sorted balls), and so do leaves of 64 points (a few hundred queries
    # do not pay for the deeper tree of the default 16).
    tree = cKDTree(pts, leafsize=64, balanced_tree=False)
    if rgb is not None and cfg.use_colour_hypotheses:
        # A region of pipe colour can hold a tee, an elbow or a valve, which no one cylinder
        # fits: local patches of it can be straight pipe.
        for region in [r for r, _ in seeds]:
            seeds += [(local, None) for local in patches(pts, tree, region, rng, cfg)]
    raised = np.concatenate([np.empty(0, int), *_raised_regions(pts, cfg)])
    hypotheses = _pair_hypotheses(fitter, tree, rng, cfg.pair_hypotheses, raised)
    if hypotheses:
        # Rank on an eighth of the points, refine only the best few.
        sub = rng.choice(len(pts), max(len(pts) // 8, 1), replace=False)
        coarse = fitter.subset(sub)
        support = coarse.support(hypotheses)
        chosen: list[tuple] = []
        for h in np.argsort(support)[::-1]:
            if support[h] * 8 < cfg.min_pipe_points or len(chosen) == cfg.refine_hypotheses:
                break
            # The best-supported hypotheses are mostly the widest pipe again and again: one
            # per axis, so that thinner pipes get their turn.
            if any(_same_axis(hypotheses[h], other) for other in chosen):
                continue
            chosen.append(hypotheses[h])
            members = fitter.run_members(*hypotheses[h])
            if members is not None:
                seeds.append((members, hypotheses[h]))

    accepted: list[Cylinder] = []
    taken = np.zeros(len(pts), bool)
    _select(_fit_seeds(fitter, seeds), accepted, taken, cfg)
    colour_seeds = [seed for seed in seeds if seed[1] is None]
    if not accepted and colour_seeds:
        # No pipe at all: the colour seeds fitted to their whole shells, in case their colour
        # holds too narrow an arc of the pipe to fit a circle to (the lit top of a real one).
        _select(_fit_seeds(fitter, colour_seeds, colour_only=False), accepted, taken, cfg)
    if accepted and salient.any():
        # What the accepted pipes leave of the pipe-coloured regions: the branch of a tee or
        # the run beyond a valve, whose first patches held the junction. Fitted among the
        # points off the accepted pipes, so that a run in line with one is not that one again.
        reach = _reach_radii(pts, accepted)
        free = np.flatnonzero(reach > cfg.fitting_radii)
        index = np.full(len(pts), -1)
        index[free] = np.arange(len(free))
        # Taken among the free points (the seeds index ``free``), whatever the two reaches.
        rest = free[salient[free] & (reach[free] > cfg.valve_reach_radii)]
        extra = []
        for region in _components(pts, rest, cfg.grow_radius_m, cfg.min_pipe_points):
            extra += [(index[region], None)] + [(index[local], None) for local in
                                                patches(pts, tree, region, rng, cfg)]
        if extra:  # (the fitter of the free points costs a pass over all its attributes)
            scored = _fit_seeds(fitter.subset(free), extra, on_seed=True)
            _select([(score, cyl, free[support]) for score, cyl, support in scored], accepted,
                    taken, cfg)
    return accepted


def _fit_seeds(fitter: _CylinderFitter, seeds: list, colour_only: bool = True,
               on_seed: bool = False) -> list:
    """(support size, cylinder, support) of every seed (members, start) that refines
    (``_CylinderFitter.refine`` with ``colour_only`` and ``on_seed``) to a cylinder passing
    ``accept``."""
    scored = []
    # The patches of a small colour region are often the whole region again: fit each point
    # set once (refine and accept are deterministic) and score the repeats alike.
    fitted: dict[bytes, tuple | None] = {}
    for members, start in seeds:
        key = members.tobytes() if start is None else None
        if key is None or key not in fitted:
            cyl = fitter.refine(members, start, colour_only=colour_only, on_seed=on_seed)
            support = None if cyl is None else fitter.accept(cyl)
            outcome = None if support is None else (len(support), cyl, support)
            if key is not None:
                fitted[key] = outcome
        else:
            outcome = fitted[key]
        if outcome is not None:
            scored.append(outcome)
    return scored


def _select(scored: list, accepted: list[Cylinder], taken: np.ndarray,
            cfg: StereoConfig) -> None:
    """Adds to ``accepted`` the scored cylinders, best first, whose support (indices) is
    mostly not ``taken`` yet (else the same pipe found again from another hypothesis), and
    marks their support taken."""
    for _, cyl, support in sorted(scored, key=lambda s: -s[0]):
        fresh = ~taken[support]
        if fresh.sum() < max(cfg.min_pipe_points, 0.5 * len(support)):
            continue
        if len(accepted) >= cfg.max_pipes:
            break
        accepted.append(cyl)
        taken[support] = True


def _reach_radii(xyz: np.ndarray, cylinders: list[Cylinder]) -> np.ndarray:
    """Per point, the fewest radii of some cylinder within which the point lies of its axis
    and of its run along the axis (inf without cylinders)."""
    reach = np.full(len(xyz), np.inf)
    for cyl in cylinders:
        dist, t = cyl.axis_distance(xyz)
        past = np.maximum(np.maximum(cyl.t_range[0] - t, t - cyl.t_range[1]), 0.0)
        np.minimum(reach, np.maximum(dist, past) / cyl.radius, out=reach)
    return reach


def label_shells(xyz: np.ndarray, cylinders: list[Cylinder], cfg: StereoConfig,
                 frames: list[AxisFrame] | None = None) -> np.ndarray:
    """Labels (N,) uint8: PIPE on the shell of any of the ``cylinders`` over its run, else
    BACKGROUND; ``frames`` the cylinders' :func:`axis_frames` over ``xyz`` when the caller
    has them."""
    labels = np.zeros(len(xyz), np.uint8)
    noise2 = ray_noise(xyz, cfg)
    # The direction-dependent width only at the points within the widest shell (a hair wider:
    # rounding must not cut a point the exact test keeps).
    widest = shell_widest(noise2, cfg) * (1.0 + 1e-9)
    xyz64 = np.asarray(xyz, np.float64)
    for cyl, (dist, t, _) in zip(cylinders, frames or axis_frames(xyz, cylinders), strict=True):
        dist = np.maximum(dist, 1e-12)
        residual = np.abs(dist - cyl.radius)
        idx = np.flatnonzero((t >= cyl.t_range[0]) & (t <= cyl.t_range[1]) & (residual < widest))
        near = xyz64[idx]
        radial = near - cyl.point - t[idx, None] * cyl.direction
        cos_ray = np.einsum("ij,ij->i", radial, near) / (dist[idx] * np.linalg.norm(near, axis=1))
        labels[idx[residual[idx] < shell_halfwidth(cos_ray, (noise2[0][idx], noise2[1][idx]),
                                                   cfg)]] = PIPE
    return labels


def _tall(points: np.ndarray, cyl: Cylinder, cfg: StereoConfig) -> bool:
    """Whether ``points`` reach a valve's height above the axis of ``cyl`` (stem and handle
    stand well above its body; fittings, i.e. elbow and tee sockets and end flanges, are only
    a little wider than the pipe)."""
    return ((points - cyl.point) @ cyl.toward_sensor()).max() > (
        cfg.valve_min_height_radii * cyl.radius)


def _near_run(points: np.ndarray, cyl: Cylinder, cfg: StereoConfig) -> bool:
    """Whether the centre of ``points`` lies within a valve's reach (``valve_reach_radii``) of
    the run of ``cyl``: of its axis, and along the run or as far past its ends."""
    dist, t = cyl.axis_distance(points.mean(0)[None])
    reach = cfg.valve_reach_radii * cyl.radius
    return bool(dist[0] < reach and cyl.t_range[0] - reach <= t[0] <= cyl.t_range[1] + reach)


def _fitting_of(points: np.ndarray, cyl: Cylinder, cfg: StereoConfig) -> bool:
    """Whether ``points`` lie within a valve's reach of the run of ``cyl`` without standing a
    valve's height above it: a wider pipe's socket where a thinner one joins it at a tee, or
    the wider pipe itself, rises above the thin pipe as a valve would."""
    return _near_run(points, cyl, cfg) and not _tall(points, cyl, cfg)


def _coaxial(a: Cylinder, b: Cylinder) -> bool:
    """Whether two cylinders lie on one axis (:func:`_same_axis`: parallel within 10 degrees,
    the axis point of ``a`` within the larger radius of the axis line of ``b``): one pipe cut in
    two, e.g. at a valve body."""
    return _same_axis((a.point, a.direction, a.radius), (b.point, b.direction, b.radius))


def _beside_axis(points: np.ndarray, cyl: Cylinder) -> float:
    """How far the centre of ``points`` lies to one side of the axis of ``cyl`` (square to the
    axis and to the direction towards the sensor), m."""
    side = _cross(cyl.direction, cyl.toward_sensor())
    return abs((points.mean(0) - cyl.point) @ side)


def _valve_groups(pieces: list[np.ndarray], t: np.ndarray, centred: list[bool],
                  gap_m: float) -> list[list[np.ndarray]]:
    """The ``pieces`` (index arrays) in groups: those whose extents along a run (``t`` of every
    point) overlap or come within ``gap_m``, when one of them is ``centred`` over the run's
    axis (a valve's body, stem and handle often come apart in a stereo cloud: the stem is
    thin, the lever stands off the body; rocks either side of a pipe are no body); every
    other piece a group of its own."""
    spans = sorted(zip((t[p].min() for p in pieces), (t[p].max() for p in pieces), pieces,
                       centred, strict=True), key=lambda s: s[0])
    chains: list[list] = []
    for span in spans:
        if chains and span[0] <= chains[-1][0] + gap_m:
            chains[-1][0] = max(chains[-1][0], span[1])
            chains[-1][1].append(span)
        else:
            chains.append([span[1], [span]])
    groups = []
    for _, chain in chains:
        if any(s[3] for s in chain):
            groups.append([s[2] for s in chain])
        else:
            groups += [[s[2]] for s in chain]
    return groups


def _is_valve(points: np.ndarray, cyl: Cylinder, cylinders: list[Cylinder],
              cfg: StereoConfig) -> bool:
    """Whether ``points`` standing over the pipe ``cyl`` are a valve on it: centred over its
    axis (a rock beside the pipe rising above it is off to one side), compact, a valve's
    height, and not the fitting of a wider pipe (``cylinders``) that is not this one's."""
    return bool(_beside_axis(points, cyl) < cyl.radius
                and np.ptp(points, axis=0).max() < cfg.max_valve_extent_m
                and _tall(points, cyl, cfg)
                and not any(_fitting_of(points, other, cfg) for other in cylinders
                            if other.radius > cyl.radius and not _coaxial(cyl, other)))


def valve_regions(xyz: np.ndarray, labels: np.ndarray, cylinders: list[Cylinder],
                  cfg: StereoConfig, frames: list[AxisFrame] | None = None
                  ) -> list[np.ndarray]:
    """Clusters (point indices) of the BACKGROUND points of ``labels`` that are valves on the
    ``cylinders`` (:func:`_is_valve`); the pieces of one valve together (:func:`_valve_groups`),
    or, when a group is no valve (a rock beside the valve joined it), its pieces one by one.
    A point joins one valve at most. ``frames``: see :func:`label_shells`."""
    tol = shell_tolerance(xyz, cfg)
    free = labels == BACKGROUND
    regions = []
    for cyl, (dist, t, height) in zip(cylinders, frames or axis_frames(xyz, cylinders),
                                      strict=True):
        # Valve candidates: above the pipe's top (towards the sensor, square to the axis) and
        # within a valve's reach of the axis; valve bodies, stems and handles all are.
        reach = cfg.valve_reach_radii * cyl.radius
        near_run = (t >= cyl.t_range[0] - reach) & (t <= cyl.t_range[1] + reach)
        attached = near_run & (height > cyl.radius + tol) & (dist < reach)
        candidates = np.flatnonzero(attached & free)
        pieces = _components(xyz, candidates, cfg.grow_radius_m, cfg.min_valve_points)
        centred = [_beside_axis(xyz[p], cyl) < cyl.radius for p in pieces]
        for group in _valve_groups(pieces, t, centred, 2.0 * cyl.radius):
            whole = np.concatenate(group)
            if _is_valve(xyz[whole], cyl, cylinders, cfg):
                found = [whole]
            elif len(group) > 1:
                found = [p for p in group if _is_valve(xyz[p], cyl, cylinders, cfg)]
            else:
                found = []
            for region in found:
                regions.append(region)
                free[region] = False
    return regions


def segment_geometric(cloud: Cloud, cfg: StereoConfig) -> Segmentation:
    """Label every point of ``cloud`` as background, pipe or valve (see the module docstring)."""
    cylinders = find_pipes(cloud.xyz, cloud.rgb, cfg)
    frames = axis_frames(cloud.xyz, cylinders)
    labels = label_shells(cloud.xyz, cylinders, cfg, frames)
    for region in valve_regions(cloud.xyz, labels, cylinders, cfg, frames):
        labels[region] = VALVE
    labels[fitting_points(cloud.xyz, labels, cylinders, cfg, frames)] = PIPE
    return Segmentation(labels, cylinders)


def fitting_points(xyz: np.ndarray, labels: np.ndarray, cylinders: list[Cylinder],
                   cfg: StereoConfig, frames: list[AxisFrame] | None = None) -> np.ndarray:
    """Indices of the BACKGROUND points of ``labels`` on the fittings of the ``cylinders``:
    the sensor-facing half of a socket up to ``fitting_radii`` pipe radii from an axis, along
    the run and as far past its ends. Elbow and tee sockets are wider than the pipe, off its
    shell; seed 000 labels them pipe, and without them an L or a T falls apart into runs.
    ``frames``: see :func:`label_shells`."""
    tol = shell_tolerance(xyz, cfg)
    found = np.zeros(len(xyz), bool)
    for cyl, (dist, t, height) in zip(cylinders, frames or axis_frames(xyz, cylinders),
                                      strict=True):
        reach = cfg.fitting_radii * cyl.radius
        along = (t >= cyl.t_range[0] - reach) & (t <= cyl.t_range[1] + reach)
        found |= along & (dist < reach + tol) & (height > 0.0)
    return np.flatnonzero(found & (labels == BACKGROUND))
