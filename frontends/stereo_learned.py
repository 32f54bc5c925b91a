"""Learned segmentation of stereo clouds: the EdgeConv network of
:mod:`frontends.models.stereo_edgeconv` on a subsample of the cloud, labels carried back to
every point from its nearest subsampled point.

Per-point input features (``point_features``), chosen to carry over between rigs and waters:
position relative to the subsample's median (m), height above the surrounding ground
(``segmentation.height_above_ground``), the surface normal, the colour standardised per frame
and channel (a colour cast or exposure change of the whole frame cancels out) and the
chromaticity's offset from the frame's median. A cloud without colour (LiDAR, laser) gets zero
colour features, as the training shows it now and then.
"""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from frontends.config import StereoConfig
from frontends.pointcloud_io import Cloud
from frontends.segmentation import Segmentation, estimate_normals, height_above_ground

DEFAULT_WEIGHTS = Path(__file__).with_name("models") / "stereo_edgeconv.pt"
FEATURES = 12


def subsample(count: int, size: int, rng: np.random.Generator) -> np.ndarray:
    """Sorted indices of ``size`` of ``count`` points drawn without replacement (all of them
    when there are fewer)."""
    if count <= size:
        return np.arange(count)
    return np.sort(rng.choice(count, size, replace=False))


def point_features(xyz: np.ndarray, rgb: np.ndarray | None, cfg: StereoConfig) -> np.ndarray:
    """The network's input features (N, FEATURES) float32 of a (subsampled) cloud."""
    centred = xyz - np.median(xyz, axis=0)
    height = height_above_ground(xyz, cfg)
    normals = estimate_normals(xyz, cfg.normal_knn)
    colour = np.zeros((len(xyz), 5))
    if rgb is not None:
        spread = np.maximum(rgb.std(axis=0), 1e-3)
        colour[:, :3] = np.clip((rgb - rgb.mean(axis=0)) / spread, -4.0, 4.0)
        chroma = rgb[:, :2] / np.maximum(rgb.sum(axis=1, keepdims=True), 1e-3)
        colour[:, 3:] = 5.0 * (chroma - np.median(chroma, axis=0))
    return np.column_stack([2.0 * centred, 5.0 * height, normals, colour]).astype(np.float32)


def neighbour_graphs(xyz: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """(near, wide) neighbour indices (N, k): the k nearest points (the point itself first) and
    every other of the 2k nearest (the dilated graph of the third EdgeConv layer)."""
    _, idx = cKDTree(xyz).query(xyz, 2 * k)
    return idx[:, :k].astype(np.int64), idx[:, ::2].astype(np.int64)


@lru_cache(maxsize=4)
def load_model(path: str):
    """The trained network at ``path`` (eval mode)."""
    from frontends.models import read_checkpoint
    from frontends.models.stereo_edgeconv import StereoEdgeConvNet

    checkpoint = read_checkpoint(
        path, "stereo EdgeConv", "stereo", "frontends.stereo.segmentation: geometric"
    )
    model = StereoEdgeConvNet(FEATURES, int(checkpoint["width"]))
    model.load_state_dict(checkpoint["state_dict"])
    return model.eval()


class LearnedSegmenter:
    """Per-point labels (0 background, 1 pipe, 2 valve) from the EdgeConv network."""

    def __init__(self, cfg: StereoConfig) -> None:
        self.cfg = cfg
        self.model = load_model(cfg.model_path or str(DEFAULT_WEIGHTS))

    def logits(self, xyz: np.ndarray, rgb: np.ndarray | None) -> np.ndarray:
        """Class logits (N, 3) of the points of a cloud already subsampled."""
        import torch

        features = point_features(xyz, rgb, self.cfg)
        near, wide = neighbour_graphs(xyz, self.cfg.learned_knn)
        with torch.inference_mode():
            out = self.model(torch.from_numpy(features[None]),
                             torch.from_numpy(near[None]), torch.from_numpy(wide[None]))
        return out[0].numpy()

    def segment(self, cloud: Cloud) -> Segmentation:
        """Labels of every point: the network on a seeded subsample of ``learned_points``,
        each point taking the label of its nearest subsampled point."""
        rng = np.random.default_rng(self.cfg.seed)
        keep = subsample(len(cloud.xyz), self.cfg.learned_points, rng)
        xyz = cloud.xyz[keep]
        rgb = None if cloud.rgb is None else cloud.rgb[keep]
        sub_labels = self.logits(xyz, rgb).argmax(axis=1).astype(np.uint8)
        return Segmentation(propagate(xyz, sub_labels, cloud.xyz), [])


def propagate(xyz: np.ndarray, labels: np.ndarray, targets: np.ndarray,
              cell_m: float = 0.05) -> np.ndarray:
    """Labels of the points ``targets`` from their nearest of the labelled points ``xyz``.
    Only targets in a grid cell at or next to one holding a labelled pipe or valve point are
    looked up (everything else is background): a cloud is mostly seabed."""
    out = np.zeros(len(targets), np.uint8)
    foreground = labels > 0
    if not foreground.any():
        return out
    origin = np.minimum(targets.min(axis=0), xyz.min(axis=0)) - 2.0 * cell_m
    size = np.floor((np.maximum(targets.max(axis=0), xyz.max(axis=0)) - origin) / cell_m) + 3

    def cell(cells: np.ndarray) -> np.ndarray:
        cells = cells.astype(np.int64)
        return (cells[:, 0] * int(size[1]) + cells[:, 1]) * int(size[2]) + cells[:, 2]

    offsets = np.array(np.meshgrid(*[(-1, 0, 1)] * 3, indexing="ij")).reshape(3, -1).T
    occupied = np.floor((xyz[foreground] - origin) / cell_m)
    near = np.unique(cell((occupied[:, None, :] + offsets[None]).reshape(-1, 3)))
    candidates = np.flatnonzero(np.isin(cell(np.floor((targets - origin) / cell_m)), near))
    _, nearest = cKDTree(xyz).query(targets[candidates])
    out[candidates] = labels[nearest]
    return out


def confirm_with_geometry(xyz: np.ndarray, rgb: np.ndarray | None, labels: np.ndarray,
                          cfg: StereoConfig) -> Segmentation:
    """The network's labels checked by the geometry (the ``both`` mode).

    Pipes: a pipe instance stays when a cylinder that passes the geometric segmentation's
    tests (``_CylinderFitter.accept``) fits one of the patches around a few of its points (a
    patch, not the whole instance: an instance with an elbow or a tee is no one cylinder). The
    network's pipe label is a cue as a pipe's colour is: it relaxes the clean-cylinder tests
    and the circles are fitted to the network's pipe points (a rock the network calls pipe
    still fails the physical tests: radius, length, an empty inside, standing out of the
    ground, the arc and the support along the run).
    Valves, against the confirmed cylinders: a network valve cluster standing out of a
    confirmed pipe as ``segmentation.valve_regions`` judges it stays; one that does not but
    lies within ``valve_pipe_search_m`` of a confirmed pipe stays when the whole cluster is a
    valve on one of them (``segmentation._is_valve``; valve_regions sees only the points
    above the pipe's top, not the body beside it). Of any other network valve cluster, the
    points on a confirmed pipe's shell become pipe and the rest background (the network calls
    fittings and wide pipes seen close valves; as pipe, the whole cluster would join the runs
    either side). Clusters standing out of a confirmed pipe as valves do become
    valve (the network often calls a valve body pipe). The cylinders that fitted are returned
    for the IEA's radii and axes."""
    from frontends.iea import region_grow
    from frontends.segmentation import (
        PIPE,
        VALVE,
        _colour_regions,
        _CylinderFitter,
        _is_valve,
        _near_run,
        axis_frames,
        downsample,
        label_shells,
        patches,
        valve_regions,
    )

    labels = labels.copy()
    keep = downsample(xyz, cfg.seg_voxel_m)
    pts, sub_labels = xyz[keep], labels[keep]
    if not (sub_labels == PIPE).any():
        # Nothing to confirm, and valves stand on confirmed pipes only: no fit, no normals
        # (the frontend then runs the geometric segmentation, which computes its own).
        return Segmentation(np.zeros_like(labels), [])
    # Colour support relaxes the clean-cylinder tests, as in the geometric segmentation; so
    # does the network's pipe label.
    salient = np.zeros(len(pts), bool)
    if rgb is not None and cfg.use_colour_hypotheses:
        for region in _colour_regions(pts, rgb[keep], cfg):
            salient[region] = True
    salient |= sub_labels == PIPE
    fitter = _CylinderFitter(pts, estimate_normals(pts, cfg.normal_knn), salient, cfg)
    tree = cKDTree(pts)
    rng = np.random.default_rng(cfg.seed)
    cylinders, confirmed = [], np.zeros(len(pts), bool)
    for members in region_grow(pts, np.flatnonzero(sub_labels == PIPE), cfg, 1):
        pieces = patches(pts, tree, members, rng, cfg)
        fits = []
        for local in pieces:
            cylinder = fitter.refine(local) if len(local) >= cfg.min_pipe_points else None
            if cylinder is not None and fitter.accept(cylinder) is not None:
                fits.append(cylinder)
        # One patch that fits is enough: the network's pipe can hold a valve, a fitting or a
        # stretch of thin pipe at range, whose patches no cylinder passing the tests fits.
        if fits:
            confirmed[members] = True
            cylinders += fits
    # Labels back to every point from its voxel's representative.
    _, nearest = tree.query(xyz)
    labels[(labels == PIPE) & ~confirmed[nearest]] = 0
    frames = axis_frames(xyz, cylinders)
    shells = label_shells(xyz, cylinders, cfg, frames)
    valve = labels == VALVE
    labels[valve] = 0
    standing = np.zeros(len(xyz), bool)
    for region in valve_regions(xyz, shells, cylinders, cfg, frames):
        standing[region] = True
    pipe_near = np.full(len(xyz), np.inf)
    if confirmed.any() and valve.any():
        pipe_near[valve], _ = cKDTree(pts[confirmed]).query(xyz[valve])
    for members in region_grow(xyz, np.flatnonzero(valve), cfg, 1):
        on_pipe = np.min(pipe_near[members]) <= cfg.valve_pipe_search_m
        # A valve on a run it lies on (as valve_regions takes its candidates), not on the line
        # of a far one.
        if standing[members].any() or (on_pipe and any(
                _near_run(xyz[members], cylinder, cfg)
                and _is_valve(xyz[members], cylinder, cylinders, cfg) for cylinder in cylinders)):
            labels[members] = VALVE
        else:
            labels[members] = shells[members]  # its points on a confirmed pipe's shell: pipe
    labels[standing] = VALVE
    return Segmentation(labels, cylinders)
