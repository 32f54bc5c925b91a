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


def _pipe_scene(rng, valve_points: int = 0):
    """A flat seabed 1.6 m down (20000 points), a 6 cm pipe on it along x (4000), and with
    ``valve_points`` a valve on the pipe at x = 0: a box 8 cm wide standing 9 cm above the
    pipe's axis (body, stem and lever). Returns the points and their true labels."""
    xy = rng.uniform([-0.8, -0.6], [0.8, 0.6], (20000, 2))
    ground = np.c_[xy, np.full(len(xy), 1.6)]
    t, angle = rng.uniform(-0.6, 0.6, 4000), rng.uniform(np.pi, 2 * np.pi, 4000)
    pipe = np.c_[t, 0.3 + 0.03 * np.cos(angle), 1.57 + 0.03 * np.sin(angle)]
    keep = np.abs(pipe[:, 0]) > 0.05 if valve_points else np.ones(len(pipe), bool)
    valve = rng.uniform([-0.04, 0.26, 1.48], [0.04, 0.34, 1.54], (valve_points, 3))
    xyz = np.concatenate([ground, pipe[keep], valve]) + rng.normal(0, 0.001, (
        len(ground) + keep.sum() + valve_points, 3))
    labels = np.r_[np.zeros(len(ground)), np.full(keep.sum(), PIPE),
                   np.full(valve_points, VALVE)].astype(np.uint8)
    return xyz, labels


def test_geometry_relabels_the_networks_valves():
    rng = np.random.default_rng(5)
    xyz, truth = _pipe_scene(rng, valve_points=600)
    # The network calls the valve pipe and a stretch of plain pipe valve.
    labels = np.where(truth == VALVE, PIPE, truth).astype(np.uint8)
    stretch = (truth == PIPE) & (xyz[:, 0] > 0.3) & (xyz[:, 0] < 0.45)
    labels[stretch] = VALVE
    confirmed = confirm_with_geometry(xyz, None, labels, CFG).labels
    # The pipe stays; the valve stands out of its shell: valve (its part below the pipe's
    # top stays pipe, for the IEA's valve to take); the stretch lies on the shell: pipe.
    assert np.mean(confirmed[truth == PIPE] == PIPE) > 0.95
    assert np.mean(confirmed[truth == VALVE] == VALVE) > 0.5
    assert np.all(confirmed[truth == VALVE] != 0)
    assert np.all(confirmed[stretch] == PIPE)


def test_geometry_drops_a_flat_patch_called_pipe():
    rng = np.random.default_rng(3)
    xyz, labels = _pipe_scene(rng)
    patch = (np.abs(xyz[:, 0]) < 0.2) & (np.abs(xyz[:, 1] + 0.3) < 0.1)  # seabed, called pipe
    labels[patch] = PIPE
    confirmed = confirm_with_geometry(xyz, None, labels, CFG)
    assert np.all(confirmed.labels[20000:] == PIPE)
    assert np.all(confirmed.labels[patch] == 0)
    assert confirmed.cylinders and all(abs(c.radius - 0.03) < 0.01 for c in confirmed.cylinders)


def test_geometry_keeps_a_noisy_pipe_the_network_calls_pipe():
    rng = np.random.default_rng(11)
    xyz, truth = _pipe_scene(rng)
    pipe = np.flatnonzero(truth == PIPE)
    # Stereo smear of 6 mm on the pipe's surface (3x the range noise at 1.6 m): no clean
    # cylinder without a cue, but the network's label is one, as a pipe's colour is.
    centre = np.array([0.3, 1.57])
    rel = xyz[pipe, 1:] - centre
    radius = np.linalg.norm(rel, axis=1, keepdims=True)
    xyz[pipe, 1:] = centre + rel / radius * (radius + rng.normal(0, 0.006, radius.shape))
    confirmed = confirm_with_geometry(xyz, None, truth.copy(), CFG)
    assert np.all(confirmed.labels[pipe] == PIPE)
    assert confirmed.cylinders


def test_geometry_keeps_a_valve_whose_top_is_its_lever_aside():
    rng = np.random.default_rng(7)
    xyz, truth = _pipe_scene(rng)
    keep = (truth != PIPE) | (np.abs(xyz[:, 0]) > 0.05)
    xyz, truth = xyz[keep], truth[keep]
    # A valve body barely higher than the 6 cm pipe (its top 0.5 cm over the pipe's) and a
    # lever standing off to one side: only the lever stands out of the pipe's shell, off the
    # axis, so segmentation.valve_regions finds no valve; the network's whole cluster is one.
    body = np.concatenate([
        rng.uniform([-0.05, 0.26, 1.535], [0.05, 0.34, 1.535], (500, 3)),
        rng.uniform([-0.05, 0.26, 1.535], [0.05, 0.26, 1.60], (250, 3)),
        rng.uniform([-0.05, 0.34, 1.535], [0.05, 0.34, 1.60], (250, 3))])
    lever = rng.uniform([-0.01, 0.34, 1.50], [0.01, 0.44, 1.51], (80, 3))
    xyz = np.concatenate([xyz, body, lever])
    truth = np.r_[truth, np.full(len(body) + len(lever), VALVE)].astype(np.uint8)
    confirmed = confirm_with_geometry(xyz, None, truth.copy(), CFG).labels
    assert np.all(confirmed[truth == VALVE] == VALVE)
    assert np.mean(confirmed[truth == PIPE] == PIPE) > 0.95


def test_geometry_drops_a_ridge_the_network_calls_pipe():
    # The network's failure on real seabeds (README): an elongated rock, about a pipe's width,
    # called pipe. Its label relaxes the clean-cylinder tests; the physical ones still fail.
    rng = np.random.default_rng(2)
    xyz, truth = _pipe_scene(rng)
    u, v = rng.uniform(0, 2 * np.pi, 3000), rng.uniform(0, np.pi / 2, 3000)
    local = np.c_[0.25 * np.cos(u) * np.sin(v), 0.04 * np.sin(u) * np.sin(v), -0.035 * np.cos(v)]
    c, s = np.cos(0.5), np.sin(0.5)
    ridge = local @ np.array([[c, s, 0], [-s, c, 0], [0, 0, 1]]) + [0.0, -0.3, 1.6]
    xyz = np.concatenate([xyz, ridge + rng.normal(0, 0.001, ridge.shape)])
    labels = np.r_[truth, np.full(len(ridge), PIPE)].astype(np.uint8)
    confirmed = confirm_with_geometry(xyz, None, labels, CFG).labels
    assert np.all(confirmed[len(truth):] == 0)
    assert np.all(confirmed[:len(truth)][truth == PIPE] == PIPE)


def test_geometry_drops_a_network_valve_beside_a_pipe_in_line_with_another():
    rng = np.random.default_rng(0)
    xyz, truth = _pipe_scene(rng)
    # A second 6 cm pipe along y at x = 0 that ends 0.4 m short of the first, and a 10 cm rock
    # the network calls valve beside the first pipe, on the second's axis line past its end:
    # on the line of a far run, no valve.
    t, angle = rng.uniform(-0.6, -0.1, 2500), rng.uniform(np.pi, 2 * np.pi, 2500)
    branch = np.c_[0.03 * np.cos(angle), t, 1.57 + 0.03 * np.sin(angle)]
    rock = rng.uniform([-0.025, 0.17, 1.50], [0.025, 0.23, 1.60], (400, 3))
    xyz = np.concatenate([xyz, branch, rock])
    truth = np.r_[truth, np.full(len(branch), PIPE), np.zeros(len(rock))].astype(np.uint8)
    labels = truth.copy()
    labels[-len(rock):] = VALVE
    confirmed = confirm_with_geometry(xyz, None, labels, CFG).labels
    assert np.all(confirmed[-len(rock):] != VALVE)
    assert np.mean(confirmed[truth == PIPE] == PIPE) > 0.95


def _tee_scene(rng, wide=0.2, narrow=0.06, depth=1.5):
    """True-labelled points of a tee seen from above: a wide pipe along x from -0.6 to 0.6 m,
    the simulator's socket fitting at the node (x = 0: a ball 0.62 wide diameters across and a
    socket 0.9 diameters long along the branch) and a narrow branch along +y from the socket to
    0.78 m; the axes at ``depth``."""
    from test_stereo import _pipe_surface

    ball = rng.normal(size=(3000, 3))
    ball = 0.62 * wide * ball / np.linalg.norm(ball, axis=1)[:, None]
    xyz = np.concatenate([
        _pipe_surface(rng, [-0.6, 0.0], [1.0, 0.0], 1.2, radius=wide / 2, n=8000, depth=depth),
        ball[ball[:, 2] < 0] + [0.0, 0.0, depth],
        _pipe_surface(rng, [0.0, 0.0], [0.0, 1.0], 0.9 * wide, radius=0.62 * wide, n=1500,
                      depth=depth),
        _pipe_surface(rng, [0.0, 0.9 * wide], [0.0, 1.0], 0.78 - 0.9 * wide,
                      radius=narrow / 2, n=2500, depth=depth)])
    return xyz, np.full(len(xyz), PIPE, np.uint8)


def test_runs_reach_the_tee_and_their_free_ends():
    """The narrow branch's own points stop at the wide pipe's socket, 18 cm short of the
    node: its run still ends at the tee, where the axes meet; the wide pipe's runs reach its
    free ends (a skeleton chain stops short of them by half the pipe's width)."""
    from frontends.iea import extract

    xyz, labels = _tee_scene(np.random.default_rng(13))
    extraction = extract(xyz, labels, CFG)
    node = np.array([0.0, 0.0, 1.5])
    assert len(extraction.tees) == 1 and np.linalg.norm(extraction.tees[0] - node) < 0.02
    runs = sorted(extraction.runs, key=lambda r: r.diameter_m)
    assert len(runs) == 3
    branch, *through = runs
    assert branch.diameter_m == pytest.approx(0.06, rel=0.1)
    assert branch.length_m == pytest.approx(0.78, abs=0.03) and "tee" in branch.ends
    for run in through:
        assert run.diameter_m == pytest.approx(0.2, rel=0.15)
        assert run.length_m == pytest.approx(0.6, abs=0.02)
        assert sorted(run.ends) == ["cut", "tee"]


def test_pieces_joined_by_crumbs_are_one_run():
    """Two pieces of a sparse pipe with a 45 cm gap strewn with clusters too small for
    instances: the crumbs lengthen the first piece up to the second, and the two are one."""
    from test_stereo import _pipe_surface

    from frontends.iea import extract

    rng = np.random.default_rng(14)
    along = np.array([1.0, 0.0])
    crumbs = [_pipe_surface(rng, [0.62 + 0.08 * k, 0.0], along, 0.03, n=30) for k in range(5)]
    xyz = np.concatenate([_pipe_surface(rng, [0.0, 0.0], along, 0.6), *crumbs,
                          _pipe_surface(rng, [1.05, 0.0], along, 0.6)])
    extraction = extract(xyz, np.full(len(xyz), PIPE, np.uint8), CFG)
    assert len(extraction.runs) == 1
    assert extraction.runs[0].length_m == pytest.approx(1.65, abs=0.03)


def test_axis_diameter_from_the_visible_width():
    """A noisy top arc of a 6 cm pipe: the diameter from the silhouette's width, within 5 %
    (a free circle fit to the flattened arc reads it 11 % small)."""
    from test_stereo import _pipe_surface

    from frontends.iea import _axis_of

    rng = np.random.default_rng(15)
    points = _pipe_surface(rng, [0.0, 0.0], [1.0, 0.0], 0.5, radius=0.03, n=2000)
    points[:, 2] += rng.normal(0.0, 0.006, len(points))  # stereo range noise at 1.5 m
    point, _, diameter = _axis_of(points, np.array([1.0, 0.0, 0.0]), CFG)
    assert diameter == pytest.approx(0.06, rel=0.05)
    assert np.linalg.norm(point[1:] - [0.0, 1.5]) < 0.01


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
    # Four clouds of one unseen world (0.851 pipe F1 for the shipped weights, 0.845 for the
    # previous ones; an untrained network scores near 0); benchmarks/stereo.py has the full
    # held-out figures.
    assert scores["pipe"]["f1"] > 0.8
    assert scores["background"]["f1"] > 0.98


def test_valve_type_from_the_pipe_on_its_third_port():
    from scipy.spatial import cKDTree

    from frontends.iea import _valve_type_from_ports

    d, depth = 0.1, 1.5
    along = np.linspace(-3 * d, 3 * d, 61)
    # A valve 1.5 m below the sensor (the optical z): the top surfaces (half a diameter above
    # the axes, towards the sensor) of the through pipe along x and, for the 3-way case, of a
    # branch leaving along -y, the side up x axis.
    through = np.c_[along, np.zeros_like(along), np.full_like(along, depth - 0.5 * d)]
    branch = np.c_[np.zeros(30), -np.linspace(0.6 * d, 2.5 * d, 30),
                   np.full(30, depth - 0.5 * d)]
    seabed = np.c_[np.random.default_rng(0).uniform(-3 * d, 3 * d, (400, 2)),
                   np.full(400, depth + d)]
    centre, axis = np.array([0.0, 0.0, depth]), np.array([1.0, 0.0, 0.0])
    assert _valve_type_from_ports(cKDTree(np.r_[through, seabed]), centre, axis, d)[0] == "2way"
    assert _valve_type_from_ports(cKDTree(np.r_[through, branch, seabed]), centre, axis,
                                  d) == ("3way", 1.0)
    # The branch on the other side.
    mirrored = branch * [1.0, -1.0, 1.0]
    assert _valve_type_from_ports(cKDTree(np.r_[through, mirrored, seabed]), centre, axis,
                                  d) == ("3way", -1.0)


def test_a_valve_must_sit_on_a_pipe_axis():
    from frontends.iea import Valve3D, _on_a_pipe

    run = PipeRun3D(np.array([-1.0, 0.0, 1.5]), np.array([0.5, 0.0, 1.5]), 0.1, 0)

    def valve(centre):
        return Valve3D(np.asarray(centre, float), np.array([1.0, 0, 0]), "2way", 0.9, 0.01,
                       np.arange(3))

    assert _on_a_pipe(valve([0.6, 0.02, 1.5]), [run], CFG)  # past the run's end, on its axis
    assert not _on_a_pipe(valve([0.0, 0.25, 1.5]), [run], CFG)  # a rock beside the pipe
    assert not _on_a_pipe(valve([1.2, 0.0, 1.5]), [run], CFG)  # far beyond the end


def test_a_thin_branch_into_a_wide_pipe_is_no_valve():
    from frontends.segmentation import Cylinder, label_shells, valve_regions

    rng = np.random.default_rng(2)
    # Seabed 1.6 m down; a 22 cm pipe along x and a 10 cm branch along y ending at its side,
    # with the tee's socket, a ball 1.24 wide radii round the junction as the simulator's
    # (the sensor-facing halves, as a downward camera sees them).
    xy = rng.uniform([-0.8, -0.6], [0.8, 0.9], (25000, 2))
    ground = np.c_[xy, np.full(len(xy), 1.6)]
    ground = ground[(np.abs(ground[:, 1]) > 0.11) & ~((np.abs(ground[:, 0]) < 0.05)
                                                       & (ground[:, 1] > 0))]
    t, a = rng.uniform(-0.8, 0.8, 8000), rng.uniform(np.pi, 2 * np.pi, 8000)
    wide = np.c_[t, 0.11 * np.cos(a), 1.49 + 0.11 * np.sin(a)]
    t, a = rng.uniform(0.11, 0.9, 3000), rng.uniform(np.pi, 2 * np.pi, 3000)
    thin = np.c_[0.05 * np.cos(a), t, 1.55 + 0.05 * np.sin(a)]
    ball = rng.normal(size=(6000, 3))
    ball = np.array([0.0, 0.0, 1.49]) + 0.1364 * ball / np.linalg.norm(ball, axis=1)[:, None]
    xyz = np.concatenate([ground, wide, thin, ball[ball[:, 2] < 1.49]])
    cylinders = [Cylinder(np.array([0.0, 0.0, 1.49]), np.array([1.0, 0.0, 0.0]), 0.11,
                          (-0.8, 0.8), 0.001),
                 Cylinder(np.array([0.0, 0.0, 1.55]), np.array([0.0, 1.0, 0.0]), 0.05,
                          (0.11, 0.9), 0.001)]
    labels = label_shells(xyz, cylinders, CFG)
    # Judged against the thin pipe alone, the socket rises as a valve would; the wide pipe
    # it belongs to says it is a fitting.
    assert valve_regions(xyz, labels, cylinders[1:], CFG)
    assert valve_regions(xyz, labels, cylinders, CFG) == []
