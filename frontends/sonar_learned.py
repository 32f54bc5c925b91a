"""Learned pipe detection in sonar fans (seed 001, Wang et al.).

1. Wiener deconvolution across the beams with the receive beam pattern (sinc^2 main lobe,
   side lobes at ``side_lobe_db``): side-lobe smear of strong echoes is what makes pipes and
   walls hard to tell apart (seed 001, II-a).
2. The compact U-Net of :mod:`frontends.models.sonar_unet` on the fan resized to
   ``network_size`` square; pipe probability above ``mask_threshold``.
3. Per connected component (largest first, at most ``max_segments``, at least
   ``min_mask_pixels``): skeletonisation, the skeleton on the pipe's axis (flat seabed,
   :meth:`FlatSeabed.project_axis`), a principal curve through it (removes skeleton spurs)
   and a second-order parametric fit ``x(t), y(t)``, sampled every ``sample_spacing_m``; a
   component whose fit leaves a large residual (it runs through an elbow or a tee into the next
   run) is first cut at its corner (:func:`split_at_corner`). A piece whose echo casts no
   acoustic shadow where the seabed behind it is visible is dropped, as in the classical
   detector (:func:`frontends.sonar_classical.casts_shadow`).
"""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path

import cv2
import numpy as np

from frontends.config import SonarConfig
from frontends.sonar import PipeTrace
from frontends.sonar_classical import casts_shadow, water_level
from frontends.sonar_geometry import FlatSeabed, regression_sigma

DEFAULT_WEIGHTS = Path(__file__).with_name("models") / "sonar_unet.pt"
UNIFORM_SIDE_LOBE_DB = -13.26  # first side lobe of sinc^2 (a uniformly weighted array)


def beam_pattern(
    azimuths_rad: np.ndarray, beam_width_rad: float, side_lobe_db: float, n_taps: int
) -> np.ndarray:
    """Receive beam pattern across ``n_taps`` (odd) beams centred on zero: sinc^2 with its first
    null at one beam width, side lobes rescaled to ``side_lobe_db``; sums to 1."""
    spacing = float(np.median(np.abs(np.diff(azimuths_rad))))
    x = (np.arange(n_taps) - n_taps // 2) * spacing / beam_width_rad
    pattern = np.sinc(x) ** 2
    pattern[np.abs(x) > 1.0] *= 10.0 ** ((side_lobe_db - UNIFORM_SIDE_LOBE_DB) / 10.0)
    return pattern / pattern.sum()


def wiener_deconvolve(
    intensity: np.ndarray, azimuths_rad: np.ndarray, cfg: SonarConfig
) -> np.ndarray:
    """Wiener deconvolution of every range bin across the beams (axis 1):
    ``X = Y H* / (|H|^2 + K)`` with ``K = cfg.wiener_noise_ratio``."""
    n_beams = intensity.shape[1]
    taps = min(n_beams - (1 - n_beams % 2), 8 * int(np.ceil(
        cfg.psf_beam_width_rad / float(np.median(np.abs(np.diff(azimuths_rad)))))) + 1)
    psf = np.zeros(n_beams)
    pattern = beam_pattern(azimuths_rad, cfg.psf_beam_width_rad, cfg.side_lobe_db, taps)
    psf[:taps] = pattern
    psf = np.roll(psf, -(taps // 2))  # centre the kernel on beam 0 (circular convolution)
    transfer = np.fft.rfft(psf)
    wiener = np.conj(transfer) / (np.abs(transfer) ** 2 + cfg.wiener_noise_ratio)
    return np.fft.irfft(np.fft.rfft(intensity, axis=1) * wiener, n=n_beams, axis=1).astype(
        np.float32
    )


def network_input(
    intensity: np.ndarray, azimuths_rad: np.ndarray, cfg: SonarConfig
) -> np.ndarray:
    """The U-Net's input for a fan (``intensity`` 0..1): deconvolved, resized to
    ``network_size`` square, standardised (zero mean, unit std), float32."""
    deconvolved = wiener_deconvolve(intensity, azimuths_rad, cfg)
    size = cfg.network_size
    resized = cv2.resize(deconvolved, (size, size), interpolation=cv2.INTER_AREA)
    return ((resized - resized.mean()) / max(float(resized.std()), 1e-6)).astype(np.float32)


def skeleton(mask: np.ndarray) -> np.ndarray:
    """Morphological skeleton (Lantuejoul) of a binary mask: the union over k of
    ``erode^k - open(erode^k)``."""
    element = cv2.getStructuringElement(cv2.MORPH_CROSS, (3, 3))
    image = mask.astype(np.uint8)
    result = np.zeros_like(image)
    while image.any():
        opened = cv2.morphologyEx(image, cv2.MORPH_OPEN, element)
        result |= image & ~opened & 1
        image = cv2.erode(image, element)
    return result.astype(bool)


def principal_curve(
    points: np.ndarray, nodes: int = 12, bandwidth_m: float = 0.3, iterations: int = 5
) -> tuple[np.ndarray, np.ndarray]:
    """Hastie-Stuetzle principal curve of 2-D points: ``(curve (nodes, 2), t (N,))`` with ``t``
    the arc length of each point's projection. Starts from the first principal component, then
    alternates a kernel smoother of the points along ``t`` and re-projection onto the curve."""
    centre = points.mean(axis=0)
    _, _, vt = np.linalg.svd(points - centre, full_matrices=False)
    t = (points - centre) @ vt[0]
    curve = centre + np.linspace(t.min(), t.max(), nodes)[:, None] * vt[0]
    for _ in range(iterations):
        grid = np.linspace(t.min(), t.max(), nodes)
        weights = np.exp(-0.5 * ((grid[:, None] - t[None, :]) / bandwidth_m) ** 2)
        curve = (weights @ points) / np.maximum(weights.sum(axis=1, keepdims=True), 1e-12)
        t = _project_on_polyline(points, curve)
    return curve, t


def _project_on_polyline(points: np.ndarray, polyline: np.ndarray) -> np.ndarray:
    """Arc length along ``polyline`` of each point's nearest projection; the end segments run
    on beyond the ends, so the smoother's pull at the ends does not shorten the curve."""
    a, b = polyline[:-1], polyline[1:]
    seg = b - a
    length = np.maximum(np.linalg.norm(seg, axis=1), 1e-12)
    low = np.zeros(len(seg))
    high = np.ones(len(seg))
    low[0], high[-1] = -np.inf, np.inf
    u = np.clip(np.einsum("nsk,sk->ns", points[:, None] - a[None], seg) / length**2, low, high)
    foot = a[None] + u[..., None] * seg[None]
    nearest = np.argmin(np.linalg.norm(points[:, None] - foot, axis=2), axis=1)
    start = np.concatenate([[0.0], np.cumsum(length)])
    return start[nearest] + u[np.arange(len(points)), nearest] * length[nearest]


def quadratic_trace(
    xy: np.ndarray, spacing_m: float
) -> tuple[np.ndarray, np.ndarray] | None:
    """Second-order parametric fit ``x(t), y(t)`` through a principal curve of ``xy``:
    ``(samples (M, 2), lateral standard error (M,))``; None when the points are too few."""
    if len(xy) < 5:
        return None
    _, t = principal_curve(xy)
    length = float(np.ptp(t))
    if length <= 0.0:
        return None
    u = (t - t.min()) / length  # a unit parameter keeps the fit well conditioned
    # Second order, unless the projections pile up on too few positions for it (a line then).
    degree = min(2, np.unique(np.round(u, 3)).size - 1)
    coeffs, rms = _polynomial_fit(u, xy, degree)
    count = max(2, int(np.ceil(length / spacing_m)) + 1)
    s = np.linspace(0.0, 1.0, count)
    samples = np.stack([np.polyval(coeffs[:, k], s) for k in range(2)], axis=1)
    return samples, regression_sigma(rms, u * length, s * length)


def _polynomial_fit(u: np.ndarray, xy: np.ndarray, degree: int) -> tuple[np.ndarray, float]:
    """Least-squares polynomials ``x(u), y(u)`` of ``degree`` through ``xy`` (N, 2): their
    coefficients (degree + 1, 2), one column per coordinate, and the RMS distance of the
    points to the fit."""
    coeffs = np.polyfit(u, xy, degree)
    fitted = np.stack([np.polyval(coeffs[:, k], u) for k in range(2)], axis=1)
    return coeffs, float(np.sqrt(np.mean(np.sum((xy - fitted) ** 2, axis=1))))


def split_at_corner(
    xy: np.ndarray, max_rms_m: float, min_length_m: float, depth: int = 3
) -> list[np.ndarray]:
    """Masks of the pieces of one component's axis points ``xy`` that a second-order curve can
    follow: a component that runs through an elbow or a tee into the next run holds a corner,
    which bends one quadratic away from both runs. While the quadratic's RMS residual exceeds
    ``max_rms_m`` (and for at most ``depth`` cuts in a row), the points are cut where the
    principal curve lies farthest from the chord between its ends (the corner); pieces shorter
    than ``min_length_m`` are dropped."""
    whole = np.ones(len(xy), bool)
    if len(xy) < 10 or depth == 0:
        return [whole]
    curve, t = principal_curve(xy)
    u = (t - t.min()) / max(float(np.ptp(t)), 1e-12)
    if _polynomial_fit(u, xy, 2)[1] <= max_rms_m:
        return [whole]
    chord = curve[-1] - curve[0]
    chord /= max(float(np.linalg.norm(chord)), 1e-12)
    offset = curve - curve[0]
    corner = int(np.argmax(np.abs(offset[:, 0] * chord[1] - offset[:, 1] * chord[0])))
    if corner in (0, len(curve) - 1):
        return [whole]  # no interior corner (e.g. a loop whose ends meet): leave it whole
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(curve, axis=0), axis=1))])
    before = t < arc[corner]
    pieces = []
    for side in (before, ~before):
        if side.sum() >= 10 and np.ptp(t[side]) >= min_length_m:
            index = np.flatnonzero(side)
            pieces += [
                _scatter(index, sub, len(xy))
                for sub in split_at_corner(xy[side], max_rms_m, min_length_m, depth - 1)
            ]
    return pieces or [whole]


def _scatter(index: np.ndarray, sub_mask: np.ndarray, size: int) -> np.ndarray:
    """A mask over ``size`` points from a mask over the points ``index``."""
    mask = np.zeros(size, bool)
    mask[index[sub_mask]] = True
    return mask


@lru_cache(maxsize=4)
def load_model(path: str):
    """The trained U-Net at ``path`` (eval mode, channels-last, for one CPU thread)."""
    import torch

    from frontends.models import read_checkpoint
    from frontends.models.sonar_unet import SonarUNet

    checkpoint = read_checkpoint(
        path, "sonar U-Net", "sonar", "frontends.sonar.detector: classical"
    )
    model = SonarUNet(tuple(checkpoint["channels"]))
    model.load_state_dict(checkpoint["state_dict"])
    return model.eval().to(memory_format=torch.channels_last)


class LearnedSonarDetector:
    """Seed 001's detector: deconvolution, U-Net, skeleton, principal curve, quadratic fit."""

    def __init__(self, cfg: SonarConfig) -> None:
        self.cfg = cfg
        self.model = load_model(cfg.model_path or str(DEFAULT_WEIGHTS))

    def probability(self, intensity: np.ndarray, azimuths_rad: np.ndarray) -> np.ndarray:
        """Pipe probability at the fan's own resolution ``[bin, beam]``."""
        import torch

        x = torch.from_numpy(network_input(intensity, azimuths_rad, self.cfg))[None, None]
        with torch.inference_mode():
            logits = self.model(x.contiguous(memory_format=torch.channels_last))[0, 0]
        probability = torch.sigmoid(logits).numpy()
        return cv2.resize(probability, intensity.shape[::-1], interpolation=cv2.INTER_LINEAR)

    def detect(
        self,
        intensity: np.ndarray,
        ranges_m: np.ndarray,
        azimuths_rad: np.ndarray,
        seabed: FlatSeabed,
    ) -> tuple[list[PipeTrace], np.ndarray]:
        """Pipe traces of a fan (``intensity[bin, beam]`` in 0..1) and its pipe mask: every
        component of at least ``min_mask_pixels``; the largest ``max_segments`` become traces."""
        cfg = self.cfg
        mask = (self.probability(intensity, azimuths_rad) > cfg.mask_threshold).astype(np.uint8)
        _, components, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
        # The pixel floor is given at network_size: scale it to this fan's pixel count.
        floor = cfg.min_mask_pixels * mask.size / cfg.network_size**2
        areas = stats[1:, cv2.CC_STAT_AREA]
        kept = np.flatnonzero(areas >= floor) + 1
        kept = kept[np.argsort(-areas[kept - 1])]
        water = water_level(intensity)
        traces: list[PipeTrace] = []
        for label in kept:
            if len(traces) == cfg.max_segments:
                break
            # The component's bounding box: skeletonise only that window.
            x0, y0, width, height = stats[label, :4]
            window = components[y0 : y0 + height, x0 : x0 + width] == label
            echo = np.argwhere(window) + np.array([y0, x0])  # the component's pixels (bin, beam)
            rows, cols = np.nonzero(skeleton(window))
            rows, cols = rows + y0, cols + x0
            _, p_level, valid = seabed.project_axis(
                ranges_m[rows], azimuths_rad[cols], cfg.pipe_diameter_m
            )
            pixels = np.column_stack([rows, cols])[valid]
            axis_xy = p_level[valid, :2]
            for piece in split_at_corner(axis_xy, cfg.max_fit_rms_m, cfg.min_length_m):
                if len(traces) == cfg.max_segments:
                    break
                fit = quadratic_trace(axis_xy[piece], cfg.sample_spacing_m)
                if fit is None:
                    continue
                samples, sigma = fit
                if np.linalg.norm(samples[-1] - samples[0]) < cfg.min_length_m:
                    continue
                # The shadow lies behind the whole echo, not its skeleton: the component's
                # pixels in the piece's beams.
                piece_echo = echo[np.isin(echo[:, 1], pixels[piece, 1])]
                if not casts_shadow(intensity, ranges_m, piece_echo, seabed, water, cfg):
                    continue
                traces.append(PipeTrace(samples, sigma, int(piece.sum()), pixels[piece]))
        return traces, np.isin(components, kept)
