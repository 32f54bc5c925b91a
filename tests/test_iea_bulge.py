"""IEA under real segmentations: valves the labels missed, found where the cloud around a run
bulges; a registered valve centre taken onto its pipe's axis; a pipe stretch the labels
missed bridged where the cloud shows the pipe."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import cKDTree
from test_stereo import _downward_scene, valve_scene_frame

from frontends.config import StereoConfig
from frontends.iea import PipeRun3D, Valve3D, extract, refine_valve
from frontends.segmentation import PIPE

CFG = StereoConfig()


@pytest.mark.parametrize("seed", [3, 4])
def test_iea_finds_a_missed_valve_showing_one_flank_and_its_stem(seed):
    """A valve labelled pipe and background whose body shows one flank only (the other a
    stereo hole, or out of the rig's sight past the pipe's side): its stem and handle standing
    over the axis beside that flank still make the run bulge there, so the IEA registers a
    valve and cuts the run at it."""
    radius = 0.06
    cloud, axis_point, (along, side, up, off_axis) = valve_scene_frame(seed, radius)
    labels = np.where(off_axis < 1.2 * radius, PIPE, 0).astype(np.uint8)
    kept = ~((np.abs(along) < 2 * radius) & (side > 1.1 * radius) & (up > -0.5 * radius))
    extraction = extract(cloud.xyz[kept], labels[kept], CFG)
    assert len(extraction.valves) == 1
    assert np.linalg.norm(extraction.valves[0].centre - axis_point) < radius
    assert sorted(r.ends.count("valve") for r in extraction.runs) == [1, 1]


@pytest.mark.parametrize(("depth_off", "moved"), [(0.4, True), (0.1, False)])
def test_valve_centre_taken_onto_its_pipe_axis_when_far_off(depth_off, moved):
    """A valve registered deeper than its pipe (the models slid down a body whose flanks the
    cloud lacks) is taken onto the pipe's axis, keeping its place along it; one registered
    within a quarter diameter of the axis keeps its centre (the registration places it
    better than one run's axis fit)."""
    diameter = 0.1
    run = PipeRun3D(np.array([-0.5, 0.0, 1.5]), np.array([0.5, 0.0, 1.5]), diameter, 0)
    registered = np.array([0.03, 0.0, 1.5 + depth_off * diameter])
    valve = Valve3D(registered.copy(), np.array([1.0, 0.0, 0.0]), "2way", 0.8, 0.005,
                    np.arange(0), diameter_m=diameter)
    plain = np.c_[np.linspace(-0.5, 0.5, 50), np.zeros(50), np.full(50, 1.5 - diameter / 2)]
    refine_valve(valve, [run], cKDTree(plain), CFG)
    expected = np.array([0.03, 0.0, 1.5]) if moved else registered
    assert np.allclose(valve.centre, expected, atol=1e-9)
    assert valve.valve_type == "2way"


@pytest.mark.parametrize("hole", [False, True])
def test_iea_bridges_a_stretch_the_labels_missed_where_the_cloud_shows_the_pipe(hole):
    """A straight pipe whose labels miss a stretch three times the union distance long: the
    cloud (labelled background there) still shows the pipe all along it, so the two pieces are
    one run over the whole pipe; where the cloud has a hole in that stretch instead (a rock's
    shadow), they stay two runs."""
    radius = 0.04
    cloud, (axis_point, direction) = _downward_scene(np.random.default_rng(7), rocks=0,
                                                     radius=radius)
    rel = cloud.xyz - axis_point
    along = rel @ direction
    off_axis = np.linalg.norm(rel - np.outer(along, direction), axis=1)
    missed = np.abs(along) < 1.5 * CFG.union_distance_m
    labels = np.where((off_axis < 1.2 * radius) & ~missed, PIPE, 0).astype(np.uint8)
    kept = ~(missed & (np.abs(along) < 0.1) & (off_axis < 3 * radius)) if hole \
        else np.ones(len(labels), bool)
    extraction = extract(cloud.xyz[kept], labels[kept], CFG)
    if hole:
        assert len(extraction.runs) == 2
    else:
        assert len(extraction.runs) == 1
        assert extraction.runs[0].length_m == pytest.approx(np.ptp(along[labels == PIPE]),
                                                            abs=0.05)
