"""Hard negatives of the stereo network's training worlds: elongated rocks (ridges) and sand
ripples, off by default in the simulator and on only in the training split, whose benchmark
(test) split stays as it was."""

from __future__ import annotations

import hashlib

import numpy as np

from frontends.stereo_dataset import TEST_SEED_BASE, TRAIN_SEED_BASE, _world_config, generate
from sim.layout import build_world as build_layout
from sim.sensors.labels import LabelClass
from sim.sensors.world import build_world as build_scene
from slam.config import InfraslamConfig

# The first three clouds of the held-out split (benchmarks/stereo.py), array by array.
PINNED_TEST_SPLIT = {"xyz": "188ce8abfdc9", "rgb": "d17dd9276d4b", "labels": "80c608d11153"}


def _layout(**seabed):
    cfg = InfraslamConfig()
    for key, value in seabed.items():
        setattr(cfg.sim.world.seabed, key, value)
    return cfg, build_layout(cfg.sim.world, seed=3)


def test_ridges_are_elongated_clear_of_pipes_and_leave_the_round_rocks():
    _, plain = _layout(rock_clearance_m=0.1)
    cfg, ridged = _layout(ridge_count=12, rock_clearance_m=0.1)
    count = len(plain.seabed.rocks)
    assert all(rock.elongation == 1.0 for rock in plain.seabed.rocks)
    # The round rocks are drawn as before; the ridges come after them (their own stream).
    for a, b in zip(plain.seabed.rocks, ridged.seabed.rocks[:count], strict=True):
        assert np.array_equal(a.center_world, b.center_world) and a.radius_m == b.radius_m
    ridges = ridged.seabed.rocks[count:]
    assert len(ridges) == 12
    seabed = cfg.sim.world.seabed
    for ridge in ridges:
        assert seabed.ridge_elongation[0] <= ridge.elongation <= seabed.ridge_elongation[1]
        assert seabed.ridge_width_m[0] <= 2 * ridge.radius_m <= seabed.ridge_width_m[1]
        # No pipe within the clearance of any point of the ridge's axis.
        axis = np.array([np.cos(ridge.heading_rad), np.sin(ridge.heading_rad), 0.0])
        along = ridge.center_world + np.linspace(-1, 1, 41)[:, None] * (
            ridge.radius_m * ridge.elongation * axis)
        for run in ridged.map.pipe_runs:
            rel = along[:, :2] - run.p0_world[:2]
            d = run.p1_world[:2] - run.p0_world[:2]
            t = np.clip(rel @ d / (d @ d), 0.0, 1.0)
            gap = np.linalg.norm(rel - t[:, None] * d, axis=1) - run.diameter_m / 2
            assert gap.min() > seabed.rock_clearance_m + ridge.radius_m


def test_ridge_meshes_are_as_long_as_their_elongation():
    cfg, layout = _layout(ridge_count=6, ridge_elongation=(4.0, 4.0), ridge_width_m=(0.2, 0.2))
    scene = build_scene(layout.map, layout.seabed, cfg.sim.world, cfg.sim.sensors.world,
                        np.random.default_rng(3), threads=1)
    count = len(layout.seabed.rocks) - 6
    for index, ridge in enumerate(layout.seabed.rocks[count:], start=count + 1):
        # Rays straight down on a 1 cm grid around the ridge; the extent of its hits.
        span = np.arange(-0.6, 0.6, 0.01)
        x, y = np.meshgrid(span, span)
        origins = ridge.center_world + np.column_stack([x.ravel(), y.ravel(),
                                                        np.full(x.size, 1.0)])
        hits = scene.scene.cast(origins, np.tile([0.0, 0.0, -1.0], (len(origins), 1)))
        mine = (hits.label == LabelClass.ROCK) & (hits.instance == index)
        rel = hits.points[mine, :2] - ridge.center_world[:2]
        heading = np.array([np.cos(ridge.heading_rad), np.sin(ridge.heading_rad)])
        length = np.ptp(rel @ heading)
        width = np.ptp(rel @ np.array([-heading[1], heading[0]]))
        # 0.7-1.2 radius jitter per axis and 15 % roughness: 4 x within a factor of ~2.
        assert 0.4 * 0.2 * 4 < length < 1.45 * 0.2 * 4
        assert 2.0 < length / width < 8.0


def test_ripples_add_short_near_parallel_waves_to_the_relief():
    _, plain = _layout()
    _, rippled = _layout(ripple_amplitude_m=0.02, ripple_wavelength_m=0.4)
    assert len(plain.seabed.amplitudes_m) == 6
    assert np.array_equal(rippled.seabed.wavevectors[:6], plain.seabed.wavevectors)
    k = rippled.seabed.wavevectors[6:]
    assert np.allclose(rippled.seabed.amplitudes_m[6:], 0.02 * np.sqrt(2 / 3))
    wavelength = 2 * np.pi / np.linalg.norm(k, axis=1)
    assert np.all((wavelength > 0.4 / 1.16) & (wavelength < 0.4 / 0.84))
    crest = np.arctan2(k[:, 1], k[:, 0])
    assert np.ptp(np.angle(np.exp(2j * (crest - crest[0])))) / 2 < np.radians(40)


def test_only_training_worlds_get_hard_negatives():
    train = [_world_config(np.random.default_rng(TRAIN_SEED_BASE + k), False) for k in range(20)]
    test = [_world_config(np.random.default_rng(TEST_SEED_BASE + k), True) for k in range(20)]
    default = InfraslamConfig().sim
    for cfg, _ in test:
        assert cfg.sim.world.seabed.ridge_count == 0
        assert cfg.sim.world.seabed.ripple_amplitude_m == 0.0
        assert cfg.sim.sensors.world == default.sensors.world
    rough = [cfg.sim.world.seabed for cfg, flat in train if not flat]
    assert sum(s.ridge_count > 0 for s in rough) >= len(rough) // 2
    assert any(s.ripple_amplitude_m > 0 for s in rough)


def test_the_benchmark_split_is_unchanged():
    # Pins the first clouds of the held-out split of benchmarks/stereo.py: a change of the
    # simulator or of the dataset's test draws changes the benchmark, and must be deliberate.
    # (Exact bits: a new numpy, scipy or open3d, which constraints.txt leaves free, may move
    # them too; the test below checks the draws without them.)
    digests = {name: hashlib.sha256() for name in ("xyz", "rgb", "labels")}
    for sample in generate(seed=0, worlds=1, per_world=3, test=True):
        for name, digest in digests.items():
            digest.update(np.ascontiguousarray(getattr(sample, name)).tobytes())
    found = {name: digest.hexdigest()[:12] for name, digest in digests.items()}
    assert found == PINNED_TEST_SPLIT, (
        f"the benchmark's test split changed ({found}): if that is meant, re-run "
        "benchmarks/stereo.py, update the README's figures and PINNED_TEST_SPLIT")


def test_test_split_draws_ignore_the_training_only_branches(monkeypatch):
    # The same property as the pinned digest above without its dependence on the exact bits of
    # numpy / open3d: on the test split, rocks (which only training paints) and the block
    # matcher's window (training only) change nothing, and no draw is spent on them.
    import frontends.stereo_dataset as dataset

    def no_window(*_):
        raise AssertionError("the test split must not average ranges")

    monkeypatch.setattr(dataset, "_matching_window", no_window)
    rng = np.random.default_rng(0)
    xyz = np.c_[rng.uniform(-0.5, 0.5, (3000, 2)), rng.uniform(1.0, 2.0, 3000)]
    rgb = rng.uniform(0.0, 1.0, (3000, 3))
    labels = rng.integers(0, 3, 3000).astype(np.uint8)
    rock = np.where(labels == 0, rng.integers(0, 4, 3000), 0)
    for seed in range(8):  # the training branches' coins would come up heads in some
        outputs = [dataset._appearance(xyz, rgb, labels, r, False, np.random.default_rng(seed),
                                       True) for r in (np.zeros_like(rock), rock)]
        for a, b in zip(*outputs, strict=True):
            assert np.array_equal(a, b)
