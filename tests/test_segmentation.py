"""Geometric segmentation internals (frontends.segmentation): the fitter's subsets, the
hypotheses' support, the circle fit, the valve regions and the frame's measured stereo noise
(seeded, synthetic)."""

from __future__ import annotations

import numpy as np
import pytest

from frontends.config import StereoConfig
from frontends.segmentation import (
    Cylinder,
    _CylinderFitter,
    _fit_circle,
    estimate_normals,
    find_pipes,
    height_above_ground,
    label_shells,
    measured_disparity_noise,
    radius_components,
    valve_regions,
)

CFG = StereoConfig()


def _seabed_and_pipe(rng: np.random.Generator) -> np.ndarray:
    """Points of a gently sloping seabed 1.6 m below the sensor with a 5 cm pipe on it (optical
    frame, z forward), with 2 mm of noise, voxel-like spacing 12 mm."""
    x, y = np.meshgrid(np.arange(-0.5, 0.5, 0.012), np.arange(-0.4, 0.4, 0.012))
    x, y = x.ravel(), y.ravel()
    z = 1.6 + 0.05 * x
    pipe = np.abs(y) < 0.05
    z[pipe] -= np.sqrt(0.05**2 - y[pipe] ** 2)  # the pipe's top, towards the sensor
    return np.column_stack((x, y, z)) + rng.normal(0.0, 0.002, (len(x), 3))


def test_fitter_subset_matches_a_fresh_fitter():
    xyz = _seabed_and_pipe(np.random.default_rng(3)).astype(np.float32)
    normals = estimate_normals(xyz, CFG.normal_knn)
    salient = np.arange(len(xyz)) % 3 == 0
    fitter = _CylinderFitter(xyz, normals, salient, CFG)
    mask = xyz[:, 0] > 0.2
    for idx in (mask, np.flatnonzero(mask)):
        sub = fitter.subset(idx)
        fresh = _CylinderFitter(xyz[mask], normals[mask], salient[mask], CFG)
        # Every attribute, whatever ``__init__`` computes: one the subset missed or shared
        # where it should have sliced it fails here.
        assert vars(sub).keys() == vars(fresh).keys()
        for name, want in vars(fresh).items():
            got = getattr(sub, name)
            if isinstance(want, tuple):
                assert len(got) == len(want), name
                assert all(np.array_equal(g, w) for g, w in zip(got, want, strict=True)), name
            elif isinstance(want, np.ndarray):
                assert got.dtype == want.dtype and np.array_equal(got, want), name
            else:
                assert got == want, name
    # The same cylinder fits either way.
    members = np.flatnonzero(np.abs(xyz[mask][:, 1]) < 0.04)
    a, b = sub.refine(members), fresh.refine(members)
    assert a is not None and np.allclose(a.point, b.point) and a.radius == b.radius


def test_fit_circle_recovers_a_visible_arc():
    rng = np.random.default_rng(4)
    angle = rng.uniform(np.radians(30), np.radians(150), 300)  # the top third, as seen
    centre, radius = np.array([0.3, -0.1]), 0.05
    q = centre + radius * np.column_stack((np.cos(angle), np.sin(angle)))
    q += rng.normal(0.0, 0.001, q.shape)
    got_centre, got_radius = _fit_circle(q, 0.02, 0.125)
    assert abs(got_radius - radius) < 0.003
    assert np.linalg.norm(got_centre - centre) < 0.003
    # The radius stays in the allowed range even when the arc asks for more.
    assert _fit_circle(q, 0.02, 0.04)[1] == 0.04


def test_support_ranks_the_true_cylinder_first():
    xyz = _seabed_and_pipe(np.random.default_rng(5)).astype(np.float32)
    fitter = _CylinderFitter(xyz, estimate_normals(xyz, CFG.normal_knn),
                             np.zeros(len(xyz), bool), CFG)
    along = np.array([1.0, 0.0, 0.05]) / np.linalg.norm([1.0, 0.0, 0.05])
    axis = np.array([0.0, 0.0, 1.6])  # the pipe's axis: its radius below its top
    beside, wider = axis + np.array([0.0, 0.08, 0.0]), axis + np.array([0.0, 0.0, -0.05])
    hypotheses = [(axis, along, 0.05), (beside, along, 0.05), (wider, along, 0.1)]
    support = fitter.subset(np.arange(0, len(xyz), 8)).support(hypotheses)
    assert support[0] > 2 * max(support[1], support[2])
    # The points of the true cylinder's shell whose normals agree, counted directly.
    sub = fitter.subset(np.arange(0, len(xyz), 8))
    in_shell, dist, _ = sub.shell(axis, along, 0.05)
    rel = sub.xyz64 - axis
    radial = (rel - np.outer(rel @ along, along)) / dist[:, None]
    agree = np.einsum("ij,ij->i", radial, sub.normals) > np.cos(
        np.radians(2.0 * CFG.max_normal_error_deg))
    assert support[0] == np.sum(in_shell & agree)



def test_support_of_many_hypotheses_is_each_ones_own():
    """More hypotheses than one chunk of ``support``: every count is the hypothesis's alone."""
    rng = np.random.default_rng(6)
    xyz = _seabed_and_pipe(rng).astype(np.float32)
    fitter = _CylinderFitter(xyz, estimate_normals(xyz, CFG.normal_knn),
                             np.zeros(len(xyz), bool), CFG)
    along = np.array([1.0, 0.0, 0.05]) / np.linalg.norm([1.0, 0.0, 0.05])
    hypotheses = [(np.array([0.0, 0.0, 1.6]) + rng.normal(0.0, 0.01, 3), along,
                   float(rng.uniform(0.03, 0.07))) for _ in range(75)]
    support = fitter.support(hypotheses)
    assert support.max() > 0
    assert support.tolist() == [int(fitter.support([h])[0]) for h in hypotheses]


def test_radius_components_match_the_distance_graph():
    rng = np.random.default_rng(7)
    points = rng.uniform(0.0, 1.0, (400, 3))
    dist = np.linalg.norm(points[:, None] - points[None], axis=2)
    # Components of the graph of pairs closer than the radius, by flooding from each point in
    # turn: numbered in the order of their first points.
    want = np.full(len(points), -1)
    for start in range(len(points)):
        if want[start] < 0:
            label, front = want.max() + 1, [start]
            want[start] = label
            while front:
                near = np.flatnonzero((dist[front] < 0.08).any(0) & (want < 0))
                want[near] = label
                front = list(near)
    got = radius_components(points, 0.08)
    assert 1 < got.max() < len(points) - 1  # some joined, some apart
    assert np.array_equal(got, want)
    # No pair within the radius: every point its own component.
    assert np.array_equal(radius_components(points, 1e-6), np.arange(len(points)))


@pytest.mark.parametrize("window", [15, 4])
def test_height_above_ground_is_the_median_filtered_depth(window):
    """The window medians at the occupied cells are scipy's median filter of the cell depths
    (empty cells at the frame's median, edges repeated), read at each point's cell."""
    from scipy import ndimage

    cfg = CFG.model_copy(update={"raised_window_cells": window})
    xyz = _seabed_and_pipe(np.random.default_rng(8))
    xyz = xyz[(xyz[:, 0] < 0.2) | (xyz[:, 1] > 0.1)]  # an empty corner
    cell = np.floor(xyz[:, :2] / cfg.raised_cell_m).astype(int)
    cell -= cell.min(0)
    grid = np.full(cell.max(0) + 1, np.nan)
    for key in {tuple(c) for c in cell}:
        grid[key] = np.median(xyz[(cell == key).all(1), 2])
    ground = ndimage.median_filter(np.where(np.isnan(grid), np.nanmedian(grid), grid),
                                   size=window, mode="nearest")
    want = ground[cell[:, 0], cell[:, 1]] - xyz[:, 2]
    height = height_above_ground(xyz, cfg)
    assert np.allclose(height, want, rtol=0.0, atol=1e-12)
    # The pipe's top stands out of the seabed.
    assert np.median(height[np.abs(xyz[:, 1]) < 0.03]) > 0.03
    assert abs(np.median(height[np.abs(xyz[:, 1]) > 0.1])) < 0.01

def _pipe_with_tops(tops: list[np.ndarray], r: float = 0.05, depth: float = 1.5):
    """(cloud, cylinder) of a pipe of radius ``r`` lying along x on a flat seabed seen from
    ``depth`` above its axis, with the extra points ``tops`` (optical frame)."""
    grid = np.arange(-0.5, 0.5, 0.008)
    x, y = (a.ravel() for a in np.meshgrid(grid, grid))
    z = np.full(len(x), depth + r)  # the seabed
    pipe = np.abs(y) < r
    z[pipe] = depth - np.sqrt(r**2 - y[pipe] ** 2)
    cyl = Cylinder(np.array([0.0, 0.0, depth]), np.array([1.0, 0.0, 0.0]), r, (-0.5, 0.5), 0.0)
    return np.concatenate([np.column_stack((x, y, z)), *tops]), cyl


def _bar(x: tuple[float, float], y: tuple[float, float], z: float) -> np.ndarray:
    """Points 4 mm apart on a flat rectangle ``x`` by ``y`` at depth ``z``."""
    px, py = (a.ravel() for a in np.meshgrid(np.arange(*x, 0.004), np.arange(*y, 0.004)))
    return np.column_stack((px, py, np.full(len(px), z)))


def test_valve_body_and_lever_apart_are_one_valve():
    """A closed valve seen from above with its thin stem lost: the body (1.5 pipe radii high,
    below a valve's height) and the lever (a valve's height, but off to one side of the pipe,
    across it) come apart in the cloud; together they are one valve on the pipe."""
    r, depth = 0.05, 1.5
    # The body's top over the axis (the body's flanks fall away below a valve's height), and
    # the lever at 2.5 radii over the axis, from the valve's centre across the pipe.
    body = _bar((-2 * r, 2 * r), (-0.6 * r, 0.6 * r), depth - 1.45 * r)
    lever = _bar((-0.2 * r, 0.2 * r), (0.3 * r, 2.1 * r), depth - 2.5 * r)
    cloud, cyl = _pipe_with_tops([body, lever], r, depth)
    regions = valve_regions(cloud, label_shells(cloud, [cyl], CFG), [cyl], CFG)
    assert len(regions) == 1
    centre = cloud[regions[0]].mean(0)
    assert abs(centre[0]) < r and len(regions[0]) > len(lever)


def test_rocks_either_side_of_a_pipe_are_no_valve():
    """Two rocks rising above a pipe, one either side of it at the same place along it: each
    is off to one side, and together (centred over the axis) they still hold no body."""
    r, depth = 0.05, 1.5
    rocks = [_bar((-0.6 * r, 0.6 * r), y, depth - 2.2 * r)
             for y in ((1.3 * r, 2.5 * r), (-2.5 * r, -1.3 * r))]
    cloud, cyl = _pipe_with_tops(rocks, r, depth)
    assert valve_regions(cloud, label_shells(cloud, [cyl], CFG), [cyl], CFG) == []


def test_a_rock_beside_a_valve_leaves_the_valve_alone():
    """A rock rising beside the pipe at the valve, larger than the valve's standing part: the
    two together are no valve (off to one side), so the valve is taken alone."""
    r, depth = 0.05, 1.5
    valve = _bar((-0.6 * r, 0.6 * r), (-0.6 * r, 0.6 * r), depth - 2.2 * r)
    rock = _bar((0.5 * r, 3.5 * r), (1.4 * r, 3.4 * r), depth - 2.2 * r)
    cloud, cyl = _pipe_with_tops([valve, rock], r, depth)
    regions = valve_regions(cloud, label_shells(cloud, [cyl], CFG), [cyl], CFG)
    assert [len(region) for region in regions] == [len(valve)]


def _ray_quadric(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
    """Nearer root of a t^2 + b t + c = 0 per ray (inf where the ray misses)."""
    disc = b**2 - 4.0 * a * c
    return np.where(disc > 0.0, (-b - np.sqrt(np.maximum(disc, 0.0))) / (2.0 * a), np.inf)


def _stereo_frame(rng: np.random.Generator, noise_px: float, pipe_radius: float | None,
                  rocks: int) -> np.ndarray:
    """A stereo cloud in image order (rows of every 4th pixel, the rig of ``CFG``): a seabed
    plane 1.6 m ahead, tilted 8.5 degrees, with half-sunk spherical rocks and optionally an
    uncoloured pipe lying on it; ``noise_px`` of disparity noise."""
    f, fb = CFG.focal_px, CFG.focal_px * CFG.baseline_m
    u, v = np.meshgrid(np.arange(-320, 320, 4), np.arange(-240, 240, 4))
    rays = np.column_stack((u.ravel() / f, v.ravel() / f, np.ones(u.size)))
    normal = np.array([0.0, -0.15, -1.0]) / np.linalg.norm([0.0, -0.15, -1.0])
    ground = np.array([0.0, 0.0, 1.6])
    depth = (ground @ normal) / (rays @ normal)
    ray2 = np.einsum("ij,ij->i", rays, rays)
    for _ in range(rocks):
        centre = ground + np.array([rng.uniform(-0.6, 0.6), rng.uniform(-0.45, 0.45), 0.0])
        centre -= ((centre - ground) @ normal) * normal
        radius = rng.uniform(0.05, 0.15)
        depth = np.minimum(depth, _ray_quadric(ray2, -2.0 * rays @ centre,
                                               centre @ centre - radius**2))
    if pipe_radius is not None:
        axis = np.array([1.0, 0.2, 0.0]) - 0.2 * normal[1] * normal
        axis /= np.linalg.norm(axis)
        centre = ground + pipe_radius * normal
        across = rays - np.outer(rays @ axis, axis)  # the rays square to the axis
        off = centre - (centre @ axis) * axis
        depth = np.minimum(depth, _ray_quadric(
            np.einsum("ij,ij->i", across, across), -2.0 * across @ off,
            off @ off - pipe_radius**2))
    disparity = fb / depth + rng.normal(0.0, noise_px, len(depth))
    return (rays * (fb / disparity)[:, None]).astype(np.float32)


def test_measured_disparity_noise_tracks_the_frame():
    for noise_px in (0.25, 0.45):
        xyz = _stereo_frame(np.random.default_rng(6), noise_px, 0.065, rocks=6)
        assert abs(measured_disparity_noise(xyz, CFG) - noise_px) < 0.1 * noise_px
    # Out of image order there are no row triples to measure on.
    assert measured_disparity_noise(np.random.default_rng(7).permutation(xyz), CFG) is None


def test_noisy_frame_keeps_its_uncoloured_pipe_and_rejects_rocks():
    # At 0.45 px of disparity noise (the config's is 0.25) the PCA normals of a pipe at 1.6 m
    # err by more than the clean-cylinder limit at the nominal noise.
    rng = np.random.default_rng(8)
    (pipe,) = find_pipes(_stereo_frame(rng, 0.45, 0.065, rocks=6), None, CFG)
    assert abs(pipe.radius - 0.065) < 0.015
    assert find_pipes(_stereo_frame(rng, 0.45, None, rocks=12), None, CFG) == []


def test_a_remnant_seed_keeps_its_own_run_on_the_axis_line():
    # A tee's branch fitted off its trunk: its axis line runs on over a longer, unrelated
    # stretch (a ridge, another pipe) beyond a gap; the branch's run is where its seed is.
    xyz = _seabed_and_pipe(np.random.default_rng(9)).astype(np.float32)
    fitter = _CylinderFitter(xyz, estimate_normals(xyz, CFG.normal_knn),
                             np.zeros(len(xyz), bool), CFG)
    t = np.r_[np.arange(0.0, 0.3, 0.01), np.arange(0.5, 1.5, 0.01)]
    seed = t < 0.2
    assert fitter.longest_run(t) == pytest.approx((0.5, 1.49))
    assert fitter.longest_run(t, seed) == pytest.approx((0.0, 0.29))
