"""The IEA's pipe axes (seed 000 table 5 errors): the axis of a noisy thin arc, a sparse
straight pipe, and a tee whose socket is wider than its branch (synthetic, seeded)."""

from __future__ import annotations

import numpy as np
import pytest
from test_stereo import _pipe_surface
from test_stereo_learned import _tee_scene

from frontends.config import StereoConfig
from frontends.iea import _axis_of, _trim_fittings, extract
from frontends.segmentation import PIPE

CFG = StereoConfig()


def _silhouette_pipe(rng, direction, length, radius, n, depth, noise):
    """Points on the top of a pipe lying from the origin along ``direction`` (xy) with its axis
    at ``depth``, spread evenly across its silhouette as a downward rig samples it, and range
    noise ``noise`` (m)."""
    d = np.r_[direction, 0.0] / np.linalg.norm(direction)
    side = np.array([-d[1], d[0], 0.0])
    t, x = rng.uniform(0.0, length, n), rng.uniform(-radius, radius, n)
    points = (np.r_[0.0, 0.0, depth] + np.outer(t, d) + np.outer(x, side)
              - np.outer(np.sqrt(radius**2 - x**2), [0.0, 0.0, 1.0]))
    points[:, 2] += rng.normal(0.0, noise, n)
    return points, d


@pytest.mark.parametrize("seed", range(3))
def test_axis_of_a_noisy_thin_arc_is_at_its_depth(seed):
    """A 6 cm pipe at 2 m with 1 cm range noise: a circle of its radius fitted to the top puts
    the axis within 4 mm of its depth (one fitted with a free radius, which the noise shrinks,
    sits a centimetre too near the sensor)."""
    points, direction = _silhouette_pipe(np.random.default_rng(seed), [1.0, 0.0], 0.5, 0.03,
                                         800, 2.0, 0.01)
    point, _, diameter = _axis_of(points, direction, CFG, 0.03)
    assert diameter == pytest.approx(0.06)
    assert abs(point[2] - 2.0) < 0.004
    assert abs(point[1]) < 0.002


@pytest.mark.parametrize("seed", [5, 76])
def test_sparse_straight_pipe_is_one_run(seed):
    """A far, sparse 5.4 cm pipe (150 points over 0.8 m at 2.3 m): its closed outline is
    ragged, its skeleton forks into chains degrees apart; its points lie along one line, so it
    is one run along their principal axis, no tee."""
    points, direction = _silhouette_pipe(np.random.default_rng(seed), [0.6, -0.8], 0.8, 0.027,
                                         150, 2.3, 0.008)
    extraction = extract(points, np.full(len(points), PIPE, np.uint8), CFG)
    assert len(extraction.runs) == 1 and not extraction.tees and not extraction.elbows
    run = extraction.runs[0]
    assert abs(run.direction @ direction) > np.cos(np.radians(1.5))
    assert run.length_m == pytest.approx(0.8, abs=0.04)


def test_a_bent_instance_is_not_one_straight_run():
    """Two legs of an elbow in one instance stray from any one line: still two runs."""
    rng = np.random.default_rng(10)
    second = np.array([np.cos(np.pi / 4), np.sin(np.pi / 4)])
    xyz = np.concatenate([_pipe_surface(rng, [0.0, 0.0], [1.0, 0.0], 0.6),
                          _pipe_surface(rng, [0.6, 0.0], second, 0.6)])
    extraction = extract(xyz, np.full(len(xyz), PIPE, np.uint8), CFG)
    assert len(extraction.runs) == 2 and len(extraction.elbows) == 1


@pytest.mark.parametrize("seed", range(4))
def test_branch_axis_ignores_the_tee_socket(seed):
    """A 6.6 cm branch into a 13 cm pipe, the tee's socket (pipe in seed 000's labels) 16 cm
    wide round the branch's end: the branch's diameter and axis are its own (its run read
    14 cm wide, the socket's width), and each run's points stop at the skeleton junction (the
    pixels round it reach into the other pipes): the tee within 4 mm of the node."""
    xyz, labels = _tee_scene(np.random.default_rng(seed), wide=0.13, narrow=0.066)
    xyz[:, 2] += np.random.default_rng(100 + seed).normal(0.0, 0.004, len(xyz))
    extraction = extract(xyz, labels, CFG)
    branch = [r for r in extraction.runs if abs(r.direction[1]) > 0.9]
    assert len(branch) == 1
    assert branch[0].diameter_m == pytest.approx(0.066, rel=0.1)
    assert len(extraction.tees) == 1
    assert np.linalg.norm(extraction.tees[0] - [0.0, 0.0, 1.5]) < 0.004


def test_fittings_trimmed_off_a_run_end_but_not_off_a_sparse_run():
    """A 6 cm run with a 12 cm wide socket over its last 8 cm: the socket's points are left
    out of its axis fit, the pipe's kept; a run whose far end is sparse (slices too sparse
    to tell a socket: at range, matching gaps) keeps all its points."""
    rng = np.random.default_rng(4)
    direction = np.array([1.0, 0.0, 0.0])
    pipe, _ = _silhouette_pipe(rng, [1.0, 0.0], 0.6, 0.03, 3000, 1.5, 0.003)
    socket, _ = _silhouette_pipe(rng, [1.0, 0.0], 0.08, 0.06, 600, 1.5, 0.003)
    socket[:, 0] += 0.6
    keep = _trim_fittings(np.concatenate([pipe, socket]), direction)
    assert keep[:len(pipe)][pipe[:, 0] < 0.58].all()
    assert not keep[len(pipe):].any()
    sparse, _ = _silhouette_pipe(rng, [1.0, 0.0], 0.15, 0.03, 10, 1.5, 0.003)
    sparse[:, 0] += 0.6
    assert _trim_fittings(np.concatenate([pipe, sparse]), direction).all()


@pytest.mark.parametrize(("socket_m", "stray"), [(0.076, False), (0.08, True)])
def test_a_sparse_slice_past_a_socket_does_not_keep_it(socket_m, stray):
    """A sliver of a last slice (a socket length that leaves a short remainder) or one stray
    point past the socket is too sparse to be plain pipe: the socket is still left out."""
    rng = np.random.default_rng(4)
    pipe, _ = _silhouette_pipe(rng, [1.0, 0.0], 0.6, 0.03, 3000, 1.5, 0.003)
    socket, _ = _silhouette_pipe(rng, [1.0, 0.0], socket_m, 0.06, int(7500 * socket_m), 1.5,
                                 0.003)
    socket[:, 0] += 0.6
    extra = np.array([[0.70, 0.0, 1.44]]) if stray else np.empty((0, 3))
    keep = _trim_fittings(np.concatenate([pipe, socket, extra]), np.array([1.0, 0.0, 0.0]))
    assert keep[len(pipe):len(pipe) + len(socket)].mean() < 0.1


def test_axis_below_a_few_points_is_square_to_the_pipe():
    """Too few points for a circle fit: the axis lies the centroid depth below them towards
    the sensor square to the pipe, not along an oblique ray (which would move it along the
    pipe and off it by less)."""
    direction = np.array([1.0, 0.0, 1.0]) / np.sqrt(2.0)
    points = np.array([[0.0, -0.01, 2.0], [0.0, 0.01, 2.0], [0.02, 0.0, 2.02],
                       [-0.02, 0.0, 1.98]])
    point, _, _ = _axis_of(points, direction, CFG, 0.03)
    offset = point - points.mean(0)
    assert abs(offset @ direction) < 1e-9
    assert np.linalg.norm(offset) == pytest.approx(np.pi / 4.0 * 0.03)
