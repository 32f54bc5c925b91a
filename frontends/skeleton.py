"""Pipe skeletons of seed 000's IEA: an instance voxelised and flattened into its plane, closed
and opened, thinned (Zhang-Suen) and pruned; chains between ends and junctions; bends."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from frontends.config import StereoConfig

# Weights giving each pixel a code of its 8 neighbours: bit i is neighbour P(i+2) of Zhang and
# Suen, clockwise from north (P2 north, P3 north-east, ..., P9 north-west).
_CODE_WEIGHTS = np.array([[128, 1, 2], [64, 0, 4], [32, 16, 8]])


def _removal_tables() -> tuple[np.ndarray, np.ndarray]:
    """For every neighbour code, whether the first / second Zhang-Suen sub-iteration removes
    the pixel: 2-6 neighbours, one 0 -> 1 transition round the ring, and the sub-iteration's
    two neighbour triples not all set."""
    bits = (np.arange(256)[:, None] >> np.arange(8)) & 1
    count = bits.sum(1)
    transitions = ((1 - bits) & np.roll(bits, -1, axis=1)).sum(1)
    base = (count >= 2) & (count <= 6) & (transitions == 1)
    p2, p4, p6, p8 = bits[:, 0], bits[:, 2], bits[:, 4], bits[:, 6]
    first = base & ~((p2 & p4 & p6) | (p4 & p6 & p8)).astype(bool)
    second = base & ~((p2 & p4 & p8) | (p2 & p6 & p8)).astype(bool)
    return first, second


_REMOVE_FIRST, _REMOVE_SECOND = _removal_tables()


def thin(image: np.ndarray) -> np.ndarray:
    """Zhang-Suen thinning of a boolean image to a one-pixel-wide skeleton (each sub-iteration
    one neighbour-code correlation and a table look-up)."""
    skeleton = image.astype(bool)
    while True:
        changed = False
        for table in (_REMOVE_FIRST, _REMOVE_SECOND):
            code = ndimage.correlate(skeleton.astype(np.int32), _CODE_WEIGHTS, mode="constant")
            remove = skeleton & table[code]
            if remove.any():
                skeleton = skeleton & ~remove
                changed = True
        if not changed:
            return skeleton


def prune(skeleton: np.ndarray, length: int) -> np.ndarray:
    """Remove spurs up to ``length`` pixels (thinning a noisy region sprouts them): strip end
    pixels ``length`` times, then regrow the surviving ends along the original skeleton."""
    kernel = np.ones((3, 3), int)

    def ends(image: np.ndarray) -> np.ndarray:
        count = ndimage.convolve(image.astype(int), kernel, mode="constant") - 1
        return image & (count <= 1)

    stripped = skeleton.copy()
    for _ in range(length):
        stripped &= ~ends(stripped)
    # The ``length`` regrowing dilations in one call, each kept on the skeleton (``mask``:
    # pixels off it stay off). ``iterations=0`` would mean until nothing changes; with
    # ``length`` 0 nothing was stripped, and one dilation adds nothing.
    grown = ndimage.binary_dilation(ends(stripped), kernel.astype(bool),
                                    iterations=max(length, 1), mask=skeleton)
    return stripped | grown


_NEIGHBOURS = [(dy, dx) for dy in (-1, 0, 1) for dx in (-1, 0, 1) if (dy, dx) != (0, 0)]


def skeleton_chains(skeleton: np.ndarray, min_len: int) -> tuple[list[np.ndarray], np.ndarray]:
    """Chains of pixels (each (K, 2) row, col, ordered) between end and junction pixels, and
    the junction pixels (J, 2) (>= 3 skeleton neighbours: connections between pipes)."""
    # A junction has three or more separate branches around it: count the 0 -> 1 transitions
    # around its 8-neighbour ring (a staircase pixel with 3 touching neighbours has one).
    padded = np.pad(skeleton, 1)
    ring = [padded[1 + dy:padded.shape[0] - 1 + dy, 1 + dx:padded.shape[1] - 1 + dx]
            for dy, dx in ((-1, 0), (-1, 1), (0, 1), (1, 1), (1, 0), (1, -1), (0, -1), (-1, -1))]
    transitions = sum((~ring[i] & ring[(i + 1) % 8]).astype(int) for i in range(8))
    junction = skeleton & (transitions >= 3)
    plain = skeleton & ~junction
    visited = np.zeros_like(skeleton)
    chains = []
    height, width = skeleton.shape

    def plain_neighbours(r: int, c: int) -> list[tuple[int, int]]:
        return [(r + dy, c + dx) for dy, dx in _NEIGHBOURS
                if 0 <= r + dy < height and 0 <= c + dx < width and plain[r + dy, c + dx]]

    # Start from chain ends (<= 1 plain neighbour), then from whatever is left (loops).
    count = ndimage.convolve(plain.astype(np.int32), np.ones((3, 3), np.int32), mode="constant")
    starts = [tuple(p) for p in np.argwhere(plain & (count <= 2))]
    starts += [tuple(p) for p in np.argwhere(plain)]
    for start in starts:
        if visited[start]:
            continue
        chain = [start]
        visited[start] = True
        while True:
            nxt = [q for q in plain_neighbours(*chain[-1]) if not visited[q]]
            if not nxt:
                break
            # Prefer 4-connected steps so a diagonal shortcut does not skip a pixel.
            nxt.sort(key=lambda q: abs(q[0] - chain[-1][0]) + abs(q[1] - chain[-1][1]))
            chain.append(nxt[0])
            visited[nxt[0]] = True
        if len(chain) >= min_len:
            chains.append(np.array(chain))
    return chains, np.argwhere(junction)


@dataclass
class _Flat:
    """A pipe instance voxelised and flattened into its principal plane."""

    cell_rc: np.ndarray  # (n, 2) pixel of every instance point
    image: np.ndarray  # occupancy after closing and opening
    mean_xyz: np.ndarray  # (H, W, 3) mean 3-D point of the points under and around each pixel

    def pixel_points(self, rc: np.ndarray) -> np.ndarray:
        """Mean 3-D points of the pixels ``rc`` (K, 2)."""
        return self.mean_xyz[rc[:, 0], rc[:, 1]]


def flatten(xyz: np.ndarray, cfg: StereoConfig, voxel_m: float, reach: int = 1) -> _Flat:
    """Voxelise an instance (``voxel_m``), flatten it into its principal plane, close and open
    the occupancy, and keep for every pixel the mean of the points within ``reach`` pixels (a
    pixel with none, filled by the closing, takes its nearest pixel's)."""
    origin = xyz.mean(0)
    axes = np.linalg.svd(xyz - origin, full_matrices=False)[2][:2]
    plane = (xyz - origin) @ axes.T
    pad = cfg.closing_size
    lo = plane.min(0) - pad * voxel_m
    rc = np.floor((plane - lo) / voxel_m).astype(int)
    shape = tuple(int(s) for s in rc.max(0) + pad + 1)
    cell = rc[:, 0] * shape[1] + rc[:, 1]
    size = shape[0] * shape[1]
    count = np.bincount(cell, minlength=size).reshape(shape).astype(float)
    image = ndimage.binary_closing(count > 0, np.ones((cfg.closing_size,) * 2, bool))
    image = ndimage.binary_opening(image, np.ones((cfg.opening_size,) * 2, bool))
    window = np.ones((2 * reach + 1,) * 2)
    sums = np.stack([ndimage.convolve(np.bincount(cell, xyz[:, k], minlength=size)
                                      .reshape(shape), window, mode="constant")
                     for k in range(3)], axis=-1)
    count = ndimage.convolve(count, window, mode="constant")
    rows, cols = ndimage.distance_transform_edt(count == 0, return_distances=False,
                                                return_indices=True)
    mean_xyz = sums[rows, cols] / count[rows, cols][..., None]
    return _Flat(rc, image, mean_xyz)


def bends(chain3d: np.ndarray, lookahead: int, angle_deg: float) -> list[int]:
    """Chain indices of bends sharper than ``angle_deg`` over ``lookahead`` points each side
    (one index, the sharpest, per bend)."""
    n = len(chain3d)
    if n < 2 * lookahead + 1:
        return []
    i = np.arange(lookahead, n - lookahead)
    before = chain3d[i] - chain3d[i - lookahead]
    after = chain3d[i + lookahead] - chain3d[i]
    cos = np.einsum("ij,ij->i", before, after) / np.maximum(
        np.linalg.norm(before, axis=1) * np.linalg.norm(after, axis=1), 1e-12
    )
    angle = np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))
    sharp = angle > angle_deg
    bends = []
    labels, count = ndimage.label(sharp)
    for k in range(1, count + 1):
        members = np.flatnonzero(labels == k)
        bends.append(int(i[members[np.argmax(angle[members])]]))
    return bends
