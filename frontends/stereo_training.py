"""Training of the stereo EdgeConv network on simulated clouds (``python -m frontends.train
stereo``).

Seed 000's recipe where it fits a CPU budget: softmax cross-entropy, Adam, dropout before the
classifier, early stopping on the validation score (the weights of the best validation 2mF1
are kept). Differences, and why: the clouds come from the simulator with domain randomisation
(``frontends.stereo_dataset``) instead of 397 hand-labelled ones; the network sees a
``learned_points`` subsample of a whole cloud at inference (seed 000 cuts 1 m blocks of 128
points), so one pass covers a frame, and trains on crops of 2048 of those points (half of them
around a pipe or valve); the loss weighs pipe and valve points up (they are 5 % and 1 % of a
cloud); a cosine learning-rate decay. Each cloud is cropped twice and the features and
graphs computed once; batches rotate them about the optical axis and now and then drop the
colour. Everything is drawn from the seed, on one thread, so the run repeats: 576 clouds
of 24 worlds (1152 crops), 2800 steps of 4 crops, 15-45 min on one thread of a 2-core machine
as its load goes (validation 2mF1 0.877 at step 2600 for seed 0: validation worlds hold the
training split's hard negatives, elongated rocks, ripples and pipe-coloured rocks).
"""

from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree
from tqdm import tqdm

from frontends.config import StereoConfig
from frontends.stereo_dataset import StereoSample, generate
from frontends.stereo_learned import (
    DEFAULT_WEIGHTS,
    FEATURES,
    neighbour_graphs,
    point_features,
    subsample,
)

TRAIN_WORLDS, PER_WORLD, VALIDATION_WORLDS = 24, 24, 2
VIEWS = 2  # crops of every training cloud
CROP = 2048  # points of a training crop
WIDTH = 48
CLASS_WEIGHTS = (1.0, 1.5, 2.5)  # background, pipe, valve
COLOUR_DROP = 0.1


def prepare(samples: list[StereoSample], cfg: StereoConfig, views: int, crop: int | None,
            rng: np.random.Generator) -> dict[str, np.ndarray]:
    """Features (M, n, F) float32, labels (M, n) uint8 and graphs (M, n, k) int16 of ``views``
    subsamples of ``learned_points`` of every cloud that has as many: whole, or (``crop``)
    the ``crop`` subsampled points nearest a point drawn on a pipe or valve half of the time
    (a crop costs a step less and keeps the density the network sees at inference)."""
    size, k = cfg.learned_points, cfg.learned_knn
    features, labels, near, wide = [], [], [], []
    for sample in tqdm(samples, desc="features", leave=False):
        if len(sample.xyz) < size:
            continue
        for _ in range(views):
            keep = subsample(len(sample.xyz), size, rng)
            xyz = sample.xyz[keep].astype(np.float64)
            feature = point_features(xyz, sample.rgb[keep].astype(np.float64), cfg)
            label = sample.labels[keep]
            if crop is not None:
                structure = np.flatnonzero(label > 0)
                pool = structure if len(structure) and rng.random() < 0.5 else np.arange(size)
                centre = xyz[pool[rng.integers(len(pool))]]
                window = np.sort(cKDTree(xyz).query(centre, crop)[1])
                xyz, feature, label = xyz[window], feature[window], label[window]
            n, w = neighbour_graphs(xyz, k)
            features.append(feature)
            labels.append(label)
            near.append(n.astype(np.int16))
            wide.append(w.astype(np.int16))
    return {"features": np.stack(features), "labels": np.stack(labels),
            "near": np.stack(near), "wide": np.stack(wide)}


def _augment(features: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """A rotation about the optical axis (positions and normals) and, now and then, no
    colour."""
    out = features.copy()
    for b in range(len(out)):
        angle = rng.uniform(0.0, 2.0 * np.pi)
        c, s = np.cos(angle), np.sin(angle)
        rotation = np.array([[c, -s], [s, c]], np.float32)
        out[b, :, 0:2] = out[b, :, 0:2] @ rotation.T
        out[b, :, 4:6] = out[b, :, 4:6] @ rotation.T
        if rng.random() < COLOUR_DROP:
            out[b, :, 7:] = 0.0
    return out


def point_f1(predicted: np.ndarray, truth: np.ndarray) -> float:
    """Mean F1 of the pipe and valve classes (seed 000's 2mF1)."""
    from eval.detection_metrics import per_class_scores

    return float(per_class_scores(predicted, truth, {0: "background", 1: "pipe",
                                                      2: "valve"})["2mF1"])


def validate(model, data: dict[str, np.ndarray]) -> float:
    """2mF1 of the network on prepared validation subsamples."""
    import torch

    model.eval()
    predicted = []
    with torch.inference_mode():
        for i in range(len(data["features"])):
            out = model(torch.from_numpy(data["features"][i][None]),
                        torch.from_numpy(data["near"][i][None].astype(np.int64)),
                        torch.from_numpy(data["wide"][i][None].astype(np.int64)))
            predicted.append(out[0].argmax(1).numpy())
    model.train()
    return point_f1(np.concatenate(predicted), data["labels"].reshape(-1))


def fit(train: dict[str, np.ndarray], valid: dict[str, np.ndarray], steps: int, batch: int,
        seed: int, check_every: int = 200):
    """Train from the seed; returns the model at its best validation 2mF1 and the log."""
    import torch
    from torch import nn

    from frontends.models.stereo_edgeconv import StereoEdgeConvNet

    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    model = StereoEdgeConvNet(FEATURES, WIDTH)
    optimiser = torch.optim.Adam(model.parameters(), lr=2e-3)
    schedule = torch.optim.lr_scheduler.LambdaLR(
        optimiser, lambda step: 0.5 * (1.0 + math.cos(math.pi * step / steps)))
    loss_fn = nn.CrossEntropyLoss(weight=torch.tensor(CLASS_WEIGHTS))
    best, best_state, log = -1.0, None, []
    progress = tqdm(range(steps), desc="stereo EdgeConv", leave=False)
    for step in progress:
        pick = rng.integers(0, len(train["features"]), batch)
        x = torch.from_numpy(_augment(train["features"][pick], rng))
        near = torch.from_numpy(train["near"][pick].astype(np.int64))
        wide = torch.from_numpy(train["wide"][pick].astype(np.int64))
        target = torch.from_numpy(train["labels"][pick].astype(np.int64))
        loss = loss_fn(model(x, near, wide).transpose(1, 2), target)
        optimiser.zero_grad()
        loss.backward()
        optimiser.step()
        schedule.step()
        progress.set_postfix(loss=f"{loss.item():.3f}")
        if (step + 1) % check_every == 0 or step + 1 == steps:
            score = validate(model, valid)
            log.append((step + 1, float(loss.item()), score))
            if score > best:
                best = score
                best_state = {k: v.clone() for k, v in model.state_dict().items()}
    model.load_state_dict(best_state)
    return model.eval(), log


def train_stereo(seed: int = 0, out: Path | None = None, steps: int = 2800,
                 batch: int = 4) -> Path:
    """Simulate the training and validation clouds, train, write the weights (the shipped
    ``frontends/models/stereo_edgeconv.pt`` unless ``out``); returns the path."""
    import torch

    torch.set_num_threads(1)
    started = time.perf_counter()
    cfg = StereoConfig()
    rng = np.random.default_rng(seed)
    train = prepare(generate(seed, TRAIN_WORLDS, PER_WORLD), cfg, VIEWS, CROP, rng)
    valid = prepare(generate(seed, VALIDATION_WORLDS, PER_WORLD, first_world=TRAIN_WORLDS),
                    cfg, 1, None, rng)
    model, log = fit(train, valid, steps, batch, seed)
    out = Path(out) if out is not None else DEFAULT_WEIGHTS
    out.parent.mkdir(parents=True, exist_ok=True)
    from slam.runfolder import atomic_open

    with atomic_open(out, "wb") as handle:
        torch.save({"width": WIDTH, "state_dict": model.state_dict(), "seed": seed,
                    "steps": steps, "log": log}, handle)
    best = max(log, key=lambda entry: entry[2])
    print(f"stereo EdgeConv: {len(train['features'])} training views, best validation 2mF1 "
          f"{best[2]:.3f} at step {best[0]}, {time.perf_counter() - started:.0f} s -> {out}")
    return out
