"""Learned stereo segmentation: the EdgeConv network, its features and graphs, the simulated
training data, the geometric confirmation (``both`` mode), and the shipped weights on held-out
simulated clouds (seeded)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from frontends.config import StereoConfig
from frontends.iea import PipeRun3D, _cut_at_joints, _side_contacts
from frontends.models.stereo_edgeconv import StereoEdgeConvNet
from frontends.pointcloud_io import make_cloud
from frontends.segmentation import PIPE, VALVE
from frontends.stereo import StereoFrontend
from frontends.stereo_dataset import generate, seed000_classes
from frontends.stereo_learned import (
    DEFAULT_WEIGHTS,
    FEATURES,
    confirm_with_geometry,
    neighbour_graphs,
    point_features,
)
from frontends.stereo_training import fit, prepare, validate

CFG = StereoConfig()
torch.set_num_threads(1)


@pytest.fixture(scope="module")
def heldout():
    """A few clouds of the benchmark's held-out split (worlds never used in training)."""
    return generate(seed=0, worlds=1, per_world=4, test=True)


def _rings(rng, n=600):
    return rng.normal(size=(n, 3))


def test_edgeconv_is_permutation_equivariant():
    rng = np.random.default_rng(0)
    xyz = _rings(rng)
    near, wide = neighbour_graphs(xyz, 8)
    model = StereoEdgeConvNet(FEATURES, 16).eval()
    x = torch.from_numpy(rng.normal(size=(1, len(xyz), FEATURES)).astype(np.float32))
    perm = rng.permutation(len(xyz))
    inverse = np.argsort(perm)
    with torch.inference_mode():
        out = model(x, torch.from_numpy(near[None]), torch.from_numpy(wide[None]))[0]
        # The same cloud listed in another order, its graphs renumbered.
        out_perm = model(x[:, perm], torch.from_numpy(inverse[near[perm]][None]),
                         torch.from_numpy(inverse[wide[perm]][None]))[0]
    assert out.shape == (len(xyz), 3)
    assert torch.allclose(out[perm], out_perm, atol=1e-5)


def test_graphs_start_at_the_point_and_dilate():
    xyz = np.random.default_rng(1).uniform(size=(300, 3))
    near, wide = neighbour_graphs(xyz, 6)
    assert near.shape == wide.shape == (300, 6)
    assert np.all(near[:, 0] == np.arange(300))
    # The dilated graph reaches further: its farthest neighbour is the 11th nearest.
    reach_near = np.linalg.norm(xyz[near[:, -1]] - xyz, axis=1)
    reach_wide = np.linalg.norm(xyz[wide[:, -1]] - xyz, axis=1)
    assert np.all(reach_wide >= reach_near)


def test_features_ignore_a_colour_cast(heldout):
    sample = heldout[0]
    xyz, rgb = sample.xyz[:3000].astype(float), sample.rgb[:3000].astype(float)
    plain = point_features(xyz, rgb, CFG)
    cast = point_features(xyz, np.clip(rgb * [1.3, 0.9, 0.7], 0, None), CFG)
    assert plain.shape == (3000, FEATURES)
    # Positions, height, normals and the standardised colour are unchanged by a per-channel
    # gain; only the chromaticity offset moves.
    assert np.allclose(plain[:, :10], cast[:, :10], atol=1e-4)
    none = point_features(xyz, None, CFG)
    assert np.all(none[:, 7:] == 0.0) and np.allclose(none[:, :7], plain[:, :7])


def test_simulated_samples_are_labelled_as_seed000(heldout):
    from sim.sensors.labels import LabelClass

    codes = np.array([LabelClass.SEABED, LabelClass.PIPE, LabelClass.ELBOW, LabelClass.VALVE])
    assert seed000_classes(codes).tolist() == [0, PIPE, PIPE, VALVE]
    assert any(s.true_runs for s in heldout)
    for sample in heldout:
        assert len(sample.xyz) == len(sample.rgb) == len(sample.labels)
        assert set(np.unique(sample.labels)) <= {0, PIPE, VALVE}
        for p0, p1, d in sample.true_runs:
            assert np.isclose(np.linalg.norm(d), 1.0)
            # The visible run lies on the labelled pipe points, at the cloud's depth.
            assert 0.5 < p0[2] < 3.6 and 0.5 < p1[2] < 3.6


def test_training_keeps_the_best_validated_weights(heldout):
    rng = np.random.default_rng(0)
    cfg = CFG.model_copy(update={"learned_points": 1024})
    data = prepare(heldout[:2], cfg, views=2, crop=512, rng=rng)
    assert data["features"].shape == (4, 512, FEATURES)
    assert data["near"].dtype == np.int16 and data["near"].max() < 512
    model, log = fit(data, data, steps=6, batch=2, seed=0, check_every=3)
    assert [entry[0] for entry in log] == [3, 6]
    assert all(np.isfinite(entry[1]) for entry in log)
    assert not model.training
    assert np.isclose(validate(model, data), max(entry[2] for entry in log))


def test_geometry_drops_a_flat_patch_called_pipe():
    rng = np.random.default_rng(3)
    # A flat seabed 1.6 m down and a 6 cm pipe on it along x.
    xy = rng.uniform([-0.8, -0.6], [0.8, 0.6], (20000, 2))
    ground = np.c_[xy, np.full(len(xy), 1.6)]
    t, angle = rng.uniform(-0.6, 0.6, 4000), rng.uniform(np.pi, 2 * np.pi, 4000)
    pipe = np.c_[t, 0.3 + 0.03 * np.cos(angle), 1.57 + 0.03 * np.sin(angle)]
    xyz = np.concatenate([ground, pipe]) + rng.normal(0, 0.001, (24000, 3))
    labels = np.zeros(len(xyz), np.uint8)
    labels[20000:] = PIPE
    patch = (np.abs(xyz[:, 0]) < 0.2) & (np.abs(xyz[:, 1] + 0.3) < 0.1)  # seabed, called pipe
    labels[patch] = PIPE
    confirmed = confirm_with_geometry(xyz, None, labels, CFG)
    assert np.all(confirmed.labels[20000:] == PIPE)
    assert np.all(confirmed.labels[patch] == 0)
    assert confirmed.cylinders and all(abs(c.radius - 0.03) < 0.01 for c in confirmed.cylinders)


def test_side_contact_cuts_the_through_pipe():
    cfg = CFG
    through = PipeRun3D(np.array([-1.0, 0.0, 1.5]), np.array([1.0, 0.0, 1.5]), 0.1, 0)
    branch = PipeRun3D(np.array([0.2, 0.08, 1.5]), np.array([0.2, 1.0, 1.5]), 0.1, 1)
    contacts = _side_contacts([through, branch], cfg, np.cos(np.radians(cfg.union_angle_deg)))
    assert len(contacts) == 1 and np.allclose(contacts[0], [0.2, 0.0, 1.5])
    runs = _cut_at_joints([through, branch], [(contacts[0], 0.0)])
    lengths = sorted(round(r.length_m, 3) for r in runs)
    assert lengths == [0.8, 0.92, 1.2]


@pytest.mark.skipif(not DEFAULT_WEIGHTS.is_file(), reason="no shipped stereo weights")
def test_shipped_network_on_heldout_clouds(heldout):
    from eval.detection_metrics import per_class_scores

    frontend = StereoFrontend(CFG.model_copy(update={"segmentation": "learned"}))
    predicted, truth = [], []
    for sample in heldout:
        seg = frontend.segment(make_cloud(sample.xyz, sample.rgb))
        predicted.append(seg.labels)
        truth.append(sample.labels)
    again = frontend.segment(make_cloud(heldout[0].xyz, heldout[0].rgb)).labels
    assert np.array_equal(again, predicted[0])  # seeded subsample: repeatable
    scores = per_class_scores(np.concatenate(predicted), np.concatenate(truth),
                              {0: "background", PIPE: "pipe", VALVE: "valve"})["classes"]
    # Four clouds of one unseen world (0.78 pipe F1 for the shipped weights; an untrained
    # network scores near 0); benchmarks/stereo.py has the full held-out figures.
    assert scores["pipe"]["f1"] > 0.7
    assert scores["background"]["f1"] > 0.98


def test_valve_type_from_the_pipe_on_its_third_port():
    from scipy.spatial import cKDTree

    from frontends.iea import _valve_type_from_ports

    d = 0.1
    along = np.linspace(-3 * d, 3 * d, 61)
    # The top surfaces (half a diameter above the axes, towards the sensor along +z) of the
    # through pipe along x and, for the 3-way case, of a branch leaving along -y.
    through = np.c_[along, np.zeros_like(along), np.full_like(along, 0.5 * d)]
    branch = np.c_[np.zeros(30), -np.linspace(0.6 * d, 2.5 * d, 30), np.full(30, 0.5 * d)]
    seabed = np.c_[np.random.default_rng(0).uniform(-3 * d, 3 * d, (400, 2)), np.full(400, -d)]
    sensor_T_valve = np.eye(4)
    assert _valve_type_from_ports(cKDTree(np.r_[through, seabed]), sensor_T_valve, d) == "2way"
    assert _valve_type_from_ports(cKDTree(np.r_[through, branch, seabed]), sensor_T_valve,
                                  d) == "3way"


def test_a_valve_must_sit_on_a_pipe_axis():
    from frontends.iea import Valve3D, _on_a_pipe

    run = PipeRun3D(np.array([-1.0, 0.0, 1.5]), np.array([0.5, 0.0, 1.5]), 0.1, 0)

    def valve(centre):
        return Valve3D(np.asarray(centre, float), np.array([1.0, 0, 0]), "2way", 0.9, 0.01,
                       np.arange(3))

    assert _on_a_pipe(valve([0.6, 0.02, 1.5]), [run])  # past the run's end, on its axis
    assert not _on_a_pipe(valve([0.0, 0.25, 1.5]), [run])  # a rock beside the pipe
    assert not _on_a_pipe(valve([1.2, 0.0, 1.5]), [run])  # far beyond the end
