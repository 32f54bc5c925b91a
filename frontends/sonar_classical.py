"""Classical pipe detection in forward-looking sonar fans (seed 004, Schild et al.).

1. The seabed band: the per-bin (per range row) standard deviation across beams, smoothed by a
   Savitzky-Golay filter of order 2; water before the seabed is dark and uniform (std ~ 0), the
   seabed speckles. The band runs from the first to the last bin whose smoothed std exceeds a
   fraction of its peak, intersected with the ranges where the flat seabed is reachable.
2. An intensity threshold keeps the bright returns of the band (after a small mean filter
   against speckle; the threshold adapts to each range bin's statistics, so gain changes and
   the TVG slope do not move it).
3. The returns, projected onto the plane of the pipe axis (flat seabed, altitude), pass a
   statistical and then a radius outlier removal (k-d tree).
4. RANSAC line fits with the target width of a pipe of the nominal diameter seen from this
   altitude; a segment needs a minimum support (seed 004: 600 points at Gemini 720is
   resolution, scaled to this image's pixel count) and length; a second RANSAC on the rest
   finds a branch. A segment that mostly follows the seabed's leading edge (its bright first
   return, an arc across the beams) is not a pipe.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from scipy.ndimage import median_filter
from scipy.signal import savgol_filter
from scipy.spatial import cKDTree

from frontends.config import SonarConfig
from frontends.sonar_geometry import FlatSeabed

GEMINI_720IS_PIXELS = 512 * 6032  # beams x bins of seed 004's sonar


@dataclass(frozen=True)
class LineSegment:
    """A straight pipe segment in the levelled plane of the pipe axis (metres, sonar origin).

    ``start``/``end`` are the extreme inlier projections on the fitted line; ``support`` the
    inlier count; ``residual_m`` their RMS distance to the line; ``t_inliers`` their positions
    along the line (for the fit's standard error); ``pixels`` their (bin, beam) indices.
    """

    start: np.ndarray  # (2,)
    end: np.ndarray  # (2,)
    support: int
    residual_m: float
    t_inliers: np.ndarray
    pixels: np.ndarray  # (N, 2) int: range bin, beam

    @property
    def direction(self) -> np.ndarray:
        """Unit direction from ``start`` to ``end``."""
        delta = self.end - self.start
        return delta / np.linalg.norm(delta)

    @property
    def length_m(self) -> float:
        """Distance from ``start`` to ``end``."""
        return float(np.linalg.norm(self.end - self.start))


def seabed_band(intensity: np.ndarray, cfg: SonarConfig) -> tuple[int, int]:
    """First and last range bin (inclusive) of the seabed band from the per-bin std; (0, -1)
    when the image has no band (flat)."""
    std = intensity[:, ::4].std(axis=1)  # every 4th beam: the statistics, at a quarter of the cost
    window = min(cfg.savgol_window_bins, std.size - (1 - std.size % 2))
    smooth = savgol_filter(std, window, 2, mode="nearest") if window > 2 else std
    peak = smooth.max()
    if peak <= 1e-6:
        return 0, -1
    above = np.flatnonzero(smooth > cfg.band_threshold * peak)
    return int(above[0]), int(above[-1])


def seabed_front(intensity: np.ndarray, every: int = 8) -> np.ndarray:
    """Range bin of the seabed's leading edge in each beam: the first bin where the smoothed
    profile crosses halfway from the water (the first tenth of the ranges, always in the water
    column above the seabed) to the seabed (its 90th percentile). The seabed's first return is
    a bright ridge along this edge, which a line fit would take for a pipe across the beams."""
    smooth = cv2.blur(intensity, (9, 15))[:, ::every]
    water = np.median(smooth[: max(1, len(smooth) // 10)], axis=0)
    seabed = np.percentile(smooth, 90.0, axis=0)
    above = smooth > 0.5 * (water + seabed)
    front = np.where(above.any(axis=0), np.argmax(above, axis=0), intensity.shape[0])
    beams = np.arange(intensity.shape[1])
    return np.interp(beams, beams[::every], front)


def on_seabed_front(
    pixels: np.ndarray, front: np.ndarray, ranges_m: np.ndarray, cfg: SonarConfig
) -> np.ndarray:
    """Mask of the (bin, beam) ``pixels`` within ``edge_guard_m`` of their beam's seabed front."""
    guard_bins = cfg.edge_guard_m / float(np.median(np.abs(np.diff(ranges_m))))
    return np.abs(pixels[:, 0] - front[pixels[:, 1]]) <= guard_bins


def min_support(n_bins: int, n_beams: int, cfg: SonarConfig) -> int:
    """Seed 004's minimum RANSAC support scaled from Gemini 720is resolution to this image."""
    return max(10, round(cfg.min_support_gemini * n_bins * n_beams / GEMINI_720IS_PIXELS))


def candidate_returns(
    intensity: np.ndarray,
    ranges_m: np.ndarray,
    azimuths_rad: np.ndarray,
    seabed: FlatSeabed,
    band_bins: tuple[int, int],
    cfg: SonarConfig,
) -> tuple[np.ndarray, np.ndarray]:
    """Bright returns of the seabed band (first, last bin) on the pipe-axis plane:
    ``(xy (N, 2), pixels (N, 2))`` after the statistical and radius outlier removal.
    ``intensity`` is 0..1."""
    first, last = band_bins
    # Speckle reduction: a small mean filter (bins x beams) before the threshold; a pipe echo
    # spans several beams (the beam width) and bins, independent speckle does not.
    kernel_bins, kernel_beams = cfg.despeckle_kernel
    band = cv2.blur(intensity[first : last + 1], (kernel_beams, kernel_bins))
    # The threshold follows the gain along the range (TVG residuals) and between sonars and
    # settings: a return must stand out of the seabed and noise statistics at its range by
    # threshold_sigmas. Robust statistics (median, MAD over a subsample, then a running
    # median over range) so that a pipe crossing the beams, which fills much of a few range
    # bins, does not raise its own threshold.
    sub = band[::2, ::8]  # every 2nd bin and 8th beam: the statistics vary slowly
    centre = np.median(sub, axis=1)
    spread = 1.4826 * np.median(np.abs(sub - centre[:, None]), axis=1)
    window = min(cfg.savgol_window_bins // 2 * 2 + 1, len(centre))
    rows_all = np.arange(len(band))
    centre = np.interp(rows_all, rows_all[::2], median_filter(centre, window // 2 + 1))[:, None]
    spread = np.interp(rows_all, rows_all[::2], median_filter(spread, window // 2 + 1))[:, None]
    level = np.maximum(cfg.intensity_threshold, centre + cfg.threshold_sigmas * spread)
    level = level.astype(np.float32)  # compare in the image's own precision
    rows, cols = np.nonzero(band > level)
    if rows.size > cfg.max_candidates:
        # A cap bounds the k-d tree work; an even stride keeps the candidates spread over the
        # image (the brightest would favour the near range, where a pipe fills more pixels).
        stride = int(np.ceil(rows.size / cfg.max_candidates))
        rows, cols = rows[::stride], cols[::stride]
    rows = rows + first
    _, p_level, valid = seabed.project(
        ranges_m[rows], azimuths_rad[cols], 0.5 * cfg.pipe_diameter_m
    )
    xy = p_level[valid, :2]
    pixels = np.column_stack([rows, cols])[valid]
    if len(xy) <= cfg.sor_neighbours:
        return xy[:0], pixels[:0]
    tree = cKDTree(xy)
    # Statistical outlier removal: mean distance to the k nearest neighbours.
    distances, _ = tree.query(xy, k=cfg.sor_neighbours + 1)
    mean_knn = distances[:, 1:].mean(axis=1)
    keep = mean_knn <= mean_knn.mean() + cfg.sor_std_ratio * mean_knn.std()
    xy, pixels = xy[keep], pixels[keep]
    if len(xy) <= cfg.ror_min_neighbours:
        return xy[:0], pixels[:0]
    # Radius outlier removal: at least m neighbours within the radius, i.e. the m-th nearest
    # neighbour (column 0 is the point itself) no farther than the radius.
    distances, _ = cKDTree(xy).query(xy, k=cfg.ror_min_neighbours + 1)
    keep = distances[:, -1] <= cfg.ror_radius_m
    return xy[keep], pixels[keep]


def target_half_width(xy: np.ndarray, seabed: FlatSeabed, cfg: SonarConfig) -> float:
    """Half the band a pipe's echo fills on the axis plane at the points' median ground range.

    A pipe of diameter D seen from altitude H at ground range g lays over towards the sonar by
    about ``H D / g`` (its top returns at a shorter slant range than the seabed beneath it);
    the beam width blurs it by ``g * sigma_theta`` either side.
    """
    ground = float(np.median(np.linalg.norm(xy, axis=1)))
    return 0.5 * cfg.pipe_diameter_m * (1.0 + seabed.altitude_m / ground) + (
        ground * cfg.azimuth_sigma_rad
    )


def _line_distances(xy: np.ndarray, origin: np.ndarray, direction: np.ndarray) -> np.ndarray:
    offset = xy - origin
    return np.abs(offset[:, 0] * direction[1] - offset[:, 1] * direction[0])


def _principal_line(xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    centre = xy.mean(axis=0)
    _, _, vt = np.linalg.svd(xy - centre, full_matrices=False)
    return centre, vt[0]


def ransac_line(
    xy: np.ndarray,
    half_width: float,
    iterations: int,
    rng: np.random.Generator,
    max_scored: int = 400,
) -> np.ndarray:
    """Inlier mask of the best line (most points within ``half_width``), refined by least
    squares on its inliers. All hypotheses are scored at once (vectorised) on a random subset of
    at most ``max_scored`` points, which ranks lines as the full set would, at a fixed cost."""
    n = len(xy)
    pairs = rng.integers(0, n, size=(iterations, 2))
    pairs = pairs[pairs[:, 0] != pairs[:, 1]]
    if len(pairs) == 0:
        return np.zeros(n, bool)
    scored = xy[rng.choice(n, max_scored, replace=False)] if n > max_scored else xy
    origins = xy[pairs[:, 0]]
    directions = xy[pairs[:, 1]] - origins
    directions /= np.maximum(np.linalg.norm(directions, axis=1, keepdims=True), 1e-12)
    offsets = scored[None, :, :] - origins[:, None, :]
    distances = np.abs(
        offsets[..., 0] * directions[:, None, 1] - offsets[..., 1] * directions[:, None, 0]
    )
    best = int(np.argmax((distances < half_width).sum(axis=1)))
    inliers = _line_distances(xy, origins[best], directions[best]) < half_width
    for _ in range(2):  # least-squares refinement, as the seed's blue line
        if inliers.sum() < 2:
            break
        centre, direction = _principal_line(xy[inliers])
        inliers = _line_distances(xy, centre, direction) < half_width
    return inliers


def _longest_run(t: np.ndarray, max_gap: float) -> np.ndarray:
    """Mask of the largest group of positions ``t`` with no gap above ``max_gap``."""
    order = np.argsort(t)
    breaks = np.flatnonzero(np.diff(t[order]) > max_gap) + 1
    groups = np.split(order, breaks)
    largest = max(groups, key=len)
    mask = np.zeros(t.size, bool)
    mask[largest] = True
    return mask


def detect_lines(
    intensity: np.ndarray,
    ranges_m: np.ndarray,
    azimuths_rad: np.ndarray,
    seabed: FlatSeabed,
    band_bins: tuple[int, int],
    cfg: SonarConfig,
) -> list[LineSegment]:
    """Up to ``cfg.max_segments`` pipe segments of a fan (``intensity[bin, beam]`` in 0..1)
    within the seabed band ``band_bins`` (see :func:`seabed_band`)."""
    xy, pixels = candidate_returns(intensity, ranges_m, azimuths_rad, seabed, band_bins, cfg)
    front = seabed_front(intensity)
    needed = min_support(*intensity.shape, cfg)
    rng = np.random.default_rng(cfg.random_seed)
    segments: list[LineSegment] = []
    for _ in range(2 * cfg.max_segments):  # a rejected corridor costs one attempt
        if len(segments) == cfg.max_segments or len(xy) < needed:
            break
        half_width = target_half_width(xy, seabed, cfg)
        inliers = ransac_line(xy, half_width, cfg.ransac_iterations, rng)
        if inliers.sum() < needed:
            break
        centre, direction = _principal_line(xy[inliers])
        t = (xy[inliers] - centre) @ direction
        run = _longest_run(t, cfg.max_gap_m)
        members = np.flatnonzero(inliers)[run]
        if run.sum() >= needed:
            centre, direction = _principal_line(xy[members])
            t = (xy[members] - centre) @ direction
            along_front = on_seabed_front(pixels[members], front, ranges_m, cfg).mean()
            if np.ptp(t) >= cfg.min_length_m and along_front <= cfg.max_front_share:
                residual = _line_distances(xy[members], centre, direction)
                segments.append(
                    LineSegment(
                        start=centre + t.min() * direction,
                        end=centre + t.max() * direction,
                        support=int(members.size),
                        residual_m=float(np.sqrt(np.mean(residual**2))),
                        t_inliers=t - t.min(),
                        pixels=pixels[members],
                    )
                )
        # The whole inlier corridor leaves, found or not: the next RANSAC looks elsewhere.
        xy, pixels = xy[~inliers], pixels[~inliers]
    return segments
