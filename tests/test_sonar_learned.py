"""Learned sonar path (seed 001): deconvolution, curve fitting, and the shipped U-Net on a
held-out simulated ping."""

from __future__ import annotations

import numpy as np
import pytest

from frontends.config import SonarConfig
from frontends.sonar import SonarFrontend
from frontends.sonar_learned import (
    DEFAULT_WEIGHTS,
    beam_pattern,
    quadratic_trace,
    skeleton,
    split_at_corner,
    wiener_deconvolve,
)
from slam.config import InfraslamConfig

AZIMUTHS = np.linspace(np.radians(65.0), -np.radians(65.0), 512)


def test_wiener_deconvolution_sharpens_a_blurred_return():
    cfg = SonarConfig()
    pattern = beam_pattern(AZIMUTHS, cfg.psf_beam_width_rad, cfg.side_lobe_db, 33)
    image = np.zeros((4, 512), np.float32)
    image[:, 256] = 1.0
    blurred = np.stack([np.convolve(row, pattern, mode="same") for row in image])
    restored = wiener_deconvolve(blurred, AZIMUTHS, cfg)
    assert int(np.argmax(restored[0])) == 256
    # The return gathers back into its own beam ...
    assert restored[0, 256] > 1.3 * blurred[0, 256]
    # ... and the total echo is kept (the filter's gain at zero frequency is 1 / (1 + K)).
    np.testing.assert_allclose(
        restored.sum(axis=1), blurred.sum(axis=1) / (1.0 + cfg.wiener_noise_ratio), rtol=1e-3
    )


def test_skeleton_of_a_bar_is_thin_and_central():
    mask = np.zeros((40, 200), bool)
    mask[15:24, 20:180] = True
    rows, cols = np.nonzero(skeleton(mask))
    middle = (cols > 40) & (cols < 160)
    assert np.all(np.abs(rows[middle] - 19) <= 1)
    assert np.bincount(cols[middle]).max() <= 2


def test_quadratic_trace_follows_a_curved_pipe():
    rng = np.random.default_rng(3)
    t = rng.uniform(0.0, 4.0, 400)
    truth = np.column_stack([2.0 + t, 0.5 + 0.05 * t**2])
    points = truth + rng.normal(0.0, 0.02, truth.shape)
    samples, sigma = quadratic_trace(points, 0.25)
    assert len(samples) >= 16
    expected_y = 0.5 + 0.05 * (samples[:, 0] - 2.0) ** 2
    assert np.abs(samples[:, 1] - expected_y).max() < 0.02
    assert np.all(sigma > 0.0) and sigma.max() < 0.01


def test_split_at_corner_cuts_an_elbow_and_keeps_a_bend():
    rng = np.random.default_rng(4)
    # An L: 3 m along x, then 2.5 m along y from the elbow (as a U-Net component through an
    # elbow into the next run).
    first = np.column_stack([rng.uniform(2.0, 5.0, 300), np.zeros(300)])
    second = np.column_stack([np.full(250, 5.0), rng.uniform(0.0, 2.5, 250)])
    points = np.concatenate([first, second]) + rng.normal(0.0, 0.02, (550, 2))
    pieces = split_at_corner(points, 0.06, 1.0)
    assert len(pieces) == 2
    for piece in pieces:
        # Each piece is (nearly) one leg: its points scatter about a line by the noise only.
        centred = points[piece] - points[piece].mean(axis=0)
        assert np.linalg.svd(centred, compute_uv=False)[1] / np.sqrt(piece.sum()) < 0.05
    assert sum(int(p.sum()) for p in pieces) >= 500
    # A gentle bend that one quadratic follows stays whole.
    t = rng.uniform(0.0, 4.0, 400)
    bend = np.column_stack([2.0 + t, 0.05 * t**2]) + rng.normal(0.0, 0.02, (400, 2))
    assert len(split_at_corner(bend, 0.06, 1.0)) == 1


@pytest.fixture(scope="module")
def held_out_pings():
    from frontends.sonar_dataset import generate

    return [s for s in generate(9777, 4, pipe_free_fraction=0.0) if s.has_pipe]


@pytest.mark.skipif(not DEFAULT_WEIGHTS.is_file(), reason="no shipped sonar U-Net weights")
def test_shipped_unet_segments_held_out_pings(held_out_pings):
    from eval.detection_metrics import dice_iou
    from frontends.sonar_dataset import trace_errors

    assert len(held_out_pings) >= 2
    frontend = SonarFrontend(SonarConfig(detector="learned"), InfraslamConfig().rig.base_T("sonar"))
    predicted, truth, matches = [], [], []
    for sample in held_out_pings:
        detection = frontend.detect(sample.fan(), 0, 255.0, sample.altitude_m, sample.roll_rad,
                                    sample.pitch_rad)
        predicted.append(detection.mask)
        truth.append(sample.pipe_mask)
        runs_level = sample.runs_level(detection.seabed.level_R_sonar)
        matches += [trace_errors(trace.xy, runs_level) for trace in detection.traces]
    assert dice_iou(np.stack(predicted), np.stack(truth))["dice"] > 0.6
    # Most traces lie on a true run. (Their direction is not asserted here: a U-Net component
    # that runs through a fitting into the next run bends the quadratic fit; benchmarks/sonar.py
    # reports the direction errors over the held-out split.)
    matched = [error for error, _, on_run in matches if on_run]
    assert matches and len(matched) >= len(matches) / 2
