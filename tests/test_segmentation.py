"""Geometric segmentation internals (frontends.segmentation): the fitter's subsets, the
hypotheses' support, the circle fit and the valve regions (seeded, synthetic)."""

from __future__ import annotations

import numpy as np

from frontends.config import StereoConfig
from frontends.segmentation import (
    Cylinder,
    _CylinderFitter,
    _fit_circle,
    estimate_normals,
    label_shells,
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
