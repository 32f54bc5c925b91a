"""Training of the sonar U-Net on simulated pings (``python -m frontends.train sonar``).

``python -m frontends.train sonar --seed 0`` writes the shipped weights (twice the same bytes):
14 min of one CPU core, the simulation of its 640 pings included (25 min wall on the shared,
loaded two-core machine); 4000 steps reach a validation Dice of 0.801, 2500 steps 0.799.

Seed 001's recipe where it fits a CPU budget: horizontal flips (p = 0.5), resized crops and
affine transforms (rotation <= 20 deg, translation <= 50 px, shear <= 20 deg); the input is
the Wiener-deconvolved fan. Differences, and why: training pairs come from the simulator's
label masks (600 pings of 60 random worlds, gains and poses; each label from its ping's own
echo energies before speckle and noise: :mod:`frontends.sonar_dataset`) instead of 114
hand-drawn polygons, resampled to the network input as soft masks; the loss is Dice plus
binary cross-entropy (Dice alone, seed 001's, leaves the probabilities uncalibrated around
the 0.5 cut and learns thin pipe edges slowly; the cross-entropy term gives every pixel a
gradient); the crops are 160 px windows of the 512 px network input zoomed by 0.85-1.15,
most of them centred on a pipe pixel (seed 001 resizes crops of 70-100 % of the image back
to full size; small windows keep a CPU step cheap and the scale near the inference scale,
and pipes fill under 1 % of a fan); Adam with a cosine learning-rate decay replaces SGD at
1e-4, which would not converge in this budget.
Everything is drawn from the seed, on one thread, with deterministic kernels, and the
weights file holds no timings, so a rerun writes the same bytes.
"""

from __future__ import annotations

import math
import time
from pathlib import Path

import cv2
import numpy as np

from frontends.config import SonarConfig
from frontends.sonar_dataset import SonarSample, generate
from frontends.sonar_learned import DEFAULT_WEIGHTS, network_input

TRAIN_SPLIT = 1000  # dataset seeds: training 1000 + seed, validation 2000 + seed
VALIDATION_SPLIT = 2000
CHANNELS = (8, 16, 32, 64)
CROP_PX = 160
PIPE_CROP_SHARE = 0.6


def prepare(samples: list[SonarSample], cfg: SonarConfig) -> tuple[np.ndarray, np.ndarray]:
    """Network inputs (N, S, S) float32 and pipe masks (N, S, S) float32 in 0..1 at
    ``network_size``, resampled as the input is (pixel centres aligned). The detector maps the
    probabilities back with the inverse of that resampling; OpenCV's INTER_NEAREST instead
    takes ``floor(row * scale)``, which put the 495-bin fans' masks half a bin off their
    echoes."""
    size = cfg.network_size
    inputs = np.stack(
        [network_input(s.intensity / 255.0, s.azimuths_rad, cfg) for s in samples]
    ).astype(np.float32)
    masks = np.stack(
        [
            cv2.resize(s.pipe_mask.astype(np.float32), (size, size), interpolation=cv2.INTER_LINEAR)
            for s in samples
        ]
    )
    return inputs, masks


def _crop_centres(masks: np.ndarray, index: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Crop centres (B, 2) as normalised (x, y): on a random pipe pixel with probability
    PIPE_CROP_SHARE (pipes fill well under 1 % of a fan), anywhere otherwise."""
    size = masks.shape[-1]
    centres = rng.uniform(-1.0, 1.0, (len(index), 2))
    for k, i in enumerate(index):
        rows, cols = np.nonzero(masks[i] > 0.5)
        if rows.size and rng.random() < PIPE_CROP_SHARE:
            pick = int(rng.integers(rows.size))
            centres[k] = (np.array([cols[pick], rows[pick]]) + 0.5) * 2.0 / size - 1.0
    return centres


def _augment_grids(centres: np.ndarray, size: int, rng: np.random.Generator):
    """Sampling grids (B, CROP, CROP, 2) for flip + zoomed crop + affine, in one transform,
    around ``centres`` (B, 2, normalised x y)."""
    import torch
    import torch.nn.functional as nnf

    batch = len(centres)
    thetas = []
    for wanted in centres:
        zoom = rng.uniform(0.85, 1.15)
        half = CROP_PX / zoom / size  # crop half-extent in normalised input coordinates
        centre = np.clip(wanted, -1.0 + half, 1.0 - half)
        angle = math.radians(rng.uniform(-20.0, 20.0))
        shear = math.radians(rng.uniform(-20.0, 20.0))
        shift = rng.uniform(-50.0, 50.0, 2) * 2.0 / size
        flip = -1.0 if rng.random() < 0.5 else 1.0
        cos, sin = math.cos(angle), math.sin(angle)
        rotation = np.array([[cos, -sin], [sin, cos]])
        shearing = np.array([[1.0, math.tan(shear)], [0.0, 1.0]])
        linear = half * rotation @ shearing @ np.diag([flip, 1.0])
        thetas.append(np.column_stack([linear, centre + shift]))
    theta = torch.tensor(np.stack(thetas), dtype=torch.float32)
    return nnf.affine_grid(theta, (batch, 1, CROP_PX, CROP_PX), align_corners=False)


def segmentation_loss(logits, target, smooth: float = 1.0):
    """Soft Dice loss over the batch (seed 001) plus the mean binary cross-entropy."""
    import torch
    import torch.nn.functional as nnf

    probability = torch.sigmoid(logits)
    intersection = (probability * target).sum()
    dice = 1.0 - (2.0 * intersection + smooth) / (probability.sum() + target.sum() + smooth)
    return dice + nnf.binary_cross_entropy_with_logits(logits, target)


def validation_dice(model, inputs: np.ndarray, masks: np.ndarray, threshold: float) -> float:
    """Dice of the thresholded predictions over a whole split (all pixels pooled)."""
    import torch

    model.eval()
    intersection = total = 0.0
    with torch.inference_mode():
        for x, y in zip(inputs, masks, strict=True):
            p = torch.sigmoid(model(torch.from_numpy(x)[None, None]))[0, 0].numpy() > threshold
            intersection += float(np.sum(p & (y > 0.5)))
            total += float(p.sum() + (y > 0.5).sum())
    model.train()
    return 2.0 * intersection / total if total else 1.0


def fit(x_train: np.ndarray, y_train: np.ndarray, steps: int, batch: int, seed: int, size: int):
    """Train a fresh U-Net on prepared inputs / masks; returns (model, mean loss of the last
    50 steps). One thread, deterministic algorithms, everything drawn from ``seed``."""
    import torch
    import torch.nn.functional as nnf
    from tqdm import trange

    from frontends.models.sonar_unet import SonarUNet

    torch.set_num_threads(1)
    torch.manual_seed(seed)
    torch.use_deterministic_algorithms(True)
    images = torch.from_numpy(x_train)[:, None]
    targets = torch.from_numpy(y_train)[:, None]
    rng = np.random.default_rng([seed, 5])
    model = SonarUNet(CHANNELS)
    optimiser = torch.optim.Adam(model.parameters(), lr=2e-3)
    schedule = torch.optim.lr_scheduler.CosineAnnealingLR(optimiser, steps)
    losses = []
    for _ in (bar := trange(steps, desc="train sonar U-Net")):
        chosen = rng.integers(0, len(images), batch)
        index = torch.from_numpy(chosen)
        grid = _augment_grids(_crop_centres(y_train, chosen, rng), size, rng)
        x = nnf.grid_sample(images[index], grid, mode="bilinear", align_corners=False)
        y = nnf.grid_sample(targets[index], grid, mode="bilinear", align_corners=False)
        loss = segmentation_loss(model(x), y)
        optimiser.zero_grad()
        loss.backward()
        optimiser.step()
        schedule.step()
        losses.append(float(loss.detach()))
        bar.set_postfix(loss=f"{np.mean(losses[-50:]):.3f}")
    return model, float(np.mean(losses[-50:]))


def train_sonar(
    seed: int = 0,
    out: Path | None = None,
    train_count: int = 600,
    validation_count: int = 40,
    steps: int = 4000,
    batch: int = 8,
) -> Path:
    """Simulate the data, train the U-Net, write the weights (default: the shipped file)."""
    import torch

    cfg = SonarConfig()
    started = time.perf_counter()
    # Each split is prepared as soon as it is simulated: the raw pings are not kept.
    x_train, y_train = prepare(
        generate(TRAIN_SPLIT + seed, train_count, progress="simulate training pings"), cfg
    )
    x_val, y_val = prepare(
        generate(VALIDATION_SPLIT + seed, validation_count, progress="simulate validation pings"),
        cfg,
    )
    simulated_s = time.perf_counter() - started
    model, final_loss = fit(x_train, y_train, steps, batch, seed, cfg.network_size)
    dice = validation_dice(model, x_val, y_val, cfg.mask_threshold)
    out = Path(out) if out is not None else DEFAULT_WEIGHTS
    out.parent.mkdir(parents=True, exist_ok=True)
    from slam.runfolder import atomic_open

    with atomic_open(out, "wb") as handle:
        torch.save(
            {
                "state_dict": model.state_dict(),
                "channels": list(CHANNELS),
                "seed": seed,
                "steps": steps,
                "batch": batch,
                "train_count": train_count,
                "validation_dice": dice,
                "final_loss": final_loss,
            },
            handle,
        )
    print(
        f"wrote {out}: validation Dice {dice:.3f}; simulation {simulated_s:.0f} s, "
        f"total {time.perf_counter() - started:.0f} s"
    )
    return out
