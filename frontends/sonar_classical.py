"""Classical pipe detection in forward-looking sonar fans (seed 004, Schild et al.).

1. The seabed band: the per-bin (per range row) standard deviation across beams, smoothed by a
   Savitzky-Golay filter of order 2; water before the seabed is dark and uniform (std ~ 0), the
   seabed speckles. The band runs from the first to the last bin whose smoothed std exceeds a
   fraction of its peak, intersected with the ranges where the flat seabed is reachable.
2. An intensity threshold keeps the bright returns of the band (after a small mean filter
   against speckle; the threshold sits above the local background, a median over cells of a
   few decimetres, so gain changes, the TVG slope and relief facing the sonar do not move it).
3. The returns, projected onto the pipe's axis (flat seabed, altitude; half a diameter
   beyond the echo along its ray, see :meth:`FlatSeabed.project_axis`), pass a statistical
   and then a radius outlier removal (k-d tree).
4. RANSAC line fits with the target width of a pipe of the nominal diameter seen from this
   altitude; a segment needs a minimum support (seed 004: 600 points at Gemini 720is
   resolution, scaled by the ratio of pixel sizes to this fan's) and length; a second RANSAC
   on the rest finds a branch. A segment that mostly follows the seabed's leading edge (its
   bright first return, an arc across the beams) is not a pipe, nor one whose returns fill
   the corridor evenly (clutter) instead of gathering along its axis, nor one that casts no
   acoustic shadow where the seabed behind it is visible (:func:`shadow_depth`: a line of
   echoes in the water, such as a net panel's lower edge, or the seabed's own first return).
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

# Seed 004's Gemini 720is: range resolution 8 mm and 0.25 deg effective beam spacing
# (Tritech datasheet). Its 600-point support is a seabed area; our pixels are larger.
GEMINI_720IS_BIN_M = 0.008
GEMINI_720IS_BEAM_RAD = np.radians(0.25)


@dataclass(frozen=True)
class LineSegment:
    """A straight pipe segment in the levelled plane of the pipe axis (metres, sonar origin).

    ``start``/``end`` are the extreme inlier projections on the fitted line; ``support`` the
    returns of the image behind the inliers (inliers times the candidate cap's stride);
    ``residual_m`` their RMS distance to the line; ``t_inliers`` their positions along the line
    (for the fit's standard error); ``pixels`` their (bin, beam) indices.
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
    # Means over groups of ``every`` beams (an area resize), then over 15 range bins.
    n_bins, n_beams = intensity.shape
    groups = cv2.resize(intensity, (n_beams // every, n_bins), interpolation=cv2.INTER_AREA)
    smooth = cv2.blur(groups, (1, 15))
    water = np.median(smooth[: max(1, len(smooth) // 10)], axis=0)
    seabed = np.percentile(smooth, 90.0, axis=0)
    above = smooth > 0.5 * (water + seabed)
    front = np.where(above.any(axis=0), np.argmax(above, axis=0), n_bins)
    centres = (np.arange(groups.shape[1]) + 0.5) * (n_beams / groups.shape[1]) - 0.5
    return np.interp(np.arange(n_beams), centres, front)


def on_seabed_front(
    pixels: np.ndarray, front: np.ndarray, ranges_m: np.ndarray, cfg: SonarConfig
) -> np.ndarray:
    """Mask of the (bin, beam) ``pixels`` within ``edge_guard_m`` of their beam's seabed front."""
    guard_bins = cfg.edge_guard_m / float(np.median(np.abs(np.diff(ranges_m))))
    return np.abs(pixels[:, 0] - front[pixels[:, 1]]) <= guard_bins


def min_support(ranges_m: np.ndarray, azimuths_rad: np.ndarray, cfg: SonarConfig) -> int:
    """Seed 004's minimum RANSAC support scaled from Gemini 720is resolution to this fan's:
    the same pipe covers fewer of our (range bin x beam) pixels by the ratio of pixel sizes.
    (Scaling by the pixel count instead would take the Gemini's 6032 bins to span our range,
    1.7 mm bins for a 10 m fan: five times finer than that sonar resolves.)"""
    bin_m = float(np.median(np.abs(np.diff(ranges_m))))
    beam_rad = float(np.median(np.abs(np.diff(azimuths_rad))))
    scale = (GEMINI_720IS_BIN_M / bin_m) * (GEMINI_720IS_BEAM_RAD / beam_rad)
    return max(10, round(cfg.min_support_gemini * scale))


def local_median(image: np.ndarray, ranges_m: np.ndarray, cell_m: float) -> np.ndarray:
    """Background of ``image[bin, beam]``: the median of the 5 x 5 neighbourhood of square cells
    of about ``cell_m`` (mean over each cell), interpolated back to every pixel."""
    bins_per_cell = max(1, round(cell_m / float(np.median(np.abs(np.diff(ranges_m))))))
    n_bins, n_beams = image.shape
    coarse = cv2.resize(
        image,
        (max(1, n_beams // bins_per_cell), max(1, n_bins // bins_per_cell)),
        interpolation=cv2.INTER_AREA,
    )
    coarse = cv2.medianBlur(coarse, 5)
    return cv2.resize(coarse, (n_beams, n_bins), interpolation=cv2.INTER_LINEAR)


def candidate_returns(
    intensity: np.ndarray,
    ranges_m: np.ndarray,
    azimuths_rad: np.ndarray,
    seabed: FlatSeabed,
    band_bins: tuple[int, int],
    cfg: SonarConfig,
) -> tuple[np.ndarray, np.ndarray, int]:
    """Bright returns of the seabed band (first, last bin) on the pipe-axis plane:
    ``(xy (N, 2), pixels (N, 2), stride)`` after the statistical and radius outlier removal;
    each kept return stands for ``stride`` returns of the image (the cap's subsampling).
    ``intensity`` is 0..1."""
    first, last = band_bins
    # Speckle reduction: a small mean filter (bins x beams) before the threshold; a pipe echo
    # spans several beams (the beam width) and bins, independent speckle does not.
    kernel_bins, kernel_beams = cfg.despeckle_kernel
    band = cv2.blur(intensity[first : last + 1], (kernel_beams, kernel_bins))
    # A return must stand out of its own neighbourhood by threshold_sigmas: the background is
    # a local median (over cells of background_cell_m, so a pipe, a few bins thick, does not
    # raise its own), which follows the gain along the range (TVG residuals), between sonars
    # and settings, and across the beams where relief turns the seabed towards the sonar; the
    # spread is the robust (1.4826 MAD) spread of what is left, per range bin, smoothed.
    background = local_median(band, ranges_m, cfg.background_cell_m)
    residual = band - background
    sub = residual[::2, ::8]  # every 2nd bin and 8th beam: the statistics vary slowly
    spread = 1.4826 * np.median(np.abs(sub), axis=1)
    window = min(cfg.savgol_window_bins // 2 * 2 + 1, len(spread))
    rows_all = np.arange(len(band))
    spread = np.interp(rows_all, rows_all[::2], median_filter(spread, window // 2 + 1))[:, None]
    level = np.maximum(
        np.float32(cfg.intensity_threshold) - background,
        (cfg.threshold_sigmas * spread).astype(np.float32),
    )
    # Flat indices then divmod: faster than a 2-D nonzero on an image this size.
    rows, cols = np.divmod(np.flatnonzero(residual > level), residual.shape[1])
    # A cap bounds the k-d tree work; an even stride keeps the candidates spread over the
    # image (the brightest would favour the near range, where a pipe fills more pixels).
    stride = max(1, int(np.ceil(rows.size / cfg.max_candidates)))
    rows, cols = rows[::stride], cols[::stride]
    rows = rows + first
    _, p_level, valid = seabed.project_axis(
        ranges_m[rows], azimuths_rad[cols], cfg.pipe_diameter_m
    )
    xy = p_level[valid, :2]
    pixels = np.column_stack([rows, cols])[valid]
    if len(xy) <= max(cfg.sor_neighbours, cfg.ror_min_neighbours):
        return xy[:0], pixels[:0], stride
    # One k-nearest-neighbour query serves both filters (column 0 is the point itself). The
    # radius filter then counts neighbours among all candidates, not only those the
    # statistical filter kept: the statistical filter removes isolated points, which are
    # seldom among the nearest neighbours of the points that survive it.
    k = max(cfg.sor_neighbours, cfg.ror_min_neighbours)
    distances, _ = cKDTree(xy).query(xy, k=k + 1)
    # Statistical outlier removal: mean distance to the k nearest neighbours.
    mean_knn = distances[:, 1 : cfg.sor_neighbours + 1].mean(axis=1)
    keep = mean_knn <= mean_knn.mean() + cfg.sor_std_ratio * mean_knn.std()
    # Radius outlier removal: at least m neighbours within the radius, i.e. the m-th nearest
    # neighbour no farther than the radius.
    keep &= distances[:, cfg.ror_min_neighbours] <= cfg.ror_radius_m
    return xy[keep], pixels[keep], stride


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


def water_level(intensity: np.ndarray) -> float:
    """The fan's darkest level: the lowest per-bin median across beams (every 4th beam),
    smoothed over 15 bins; the water column before the seabed, or, when the seabed fills the
    fan from its first bin, the dim far field (a higher level: shadows then count less)."""
    profile = np.median(intensity[:, ::4], axis=1)
    window = min(15, len(profile))
    return float(np.convolve(profile, np.ones(window) / window, mode="valid").min())


def shadow_depth(
    intensity: np.ndarray,
    ranges_m: np.ndarray,
    pixels: np.ndarray,
    seabed: FlatSeabed,
    water: float,
    cfg: SonarConfig,
) -> tuple[float, float]:
    """How dark the acoustic shadow behind the echo ``pixels`` (N, 2: bin, beam) is:
    ``(depth, contrast)``, medians over the beams, NaN when fewer than five beams can be
    measured.

    A pipe of diameter D on a flat seabed, its echo ending at slant range r, hides the seabed
    for ``D g / (H - D)`` beyond its ground range g (sonar height H). Per beam the shadow is
    the mean over the first half of that length (after two bins of echo tail); the seabed
    reference the brighter (median over the beams) of as many bins just before the echo and
    just past the shadow (a quarter length of margin for relief).
    ``depth = (reference - shadow) / contrast`` with ``contrast = reference - water``: about
    0.5 for the pipes of simulated pings (the shadow is as dark as the water only where the
    speckle allows), near 0 for a line of echoes with the seabed visible behind it.
    """
    bin_m = float(np.median(np.abs(np.diff(ranges_m))))
    n_bins = intensity.shape[0]
    beams, index = np.unique(pixels[:, 1], return_inverse=True)
    far = np.zeros(len(beams), int)
    near = np.full(len(beams), n_bins)
    np.maximum.at(far, index, pixels[:, 0])
    np.minimum.at(near, index, pixels[:, 0])
    height, diameter = seabed.altitude_m, cfg.pipe_diameter_m
    echo_end_m = ranges_m[far]
    ground = np.sqrt(np.maximum(echo_end_m**2 - height**2, 1e-6))
    hidden = ground * diameter / max(height - diameter, 0.05)
    length = (np.hypot(ground + hidden, height) - echo_end_m) / bin_m  # shadow, bins
    count = np.maximum(3, (0.5 * length).astype(int))
    start = far + 2
    past = (far + 2 + 1.25 * length).astype(int)
    before = near - 2 - count
    # Window means from cumulative sums down each touched beam.
    sums = np.vstack([np.zeros((1, len(beams))), np.cumsum(intensity[:, beams], axis=0)])
    columns = np.arange(len(beams))

    def window_mean(first: np.ndarray) -> np.ndarray:
        inside = (first >= 0) & (first + count <= n_bins)
        lo, hi = np.clip(first, 0, n_bins), np.clip(first + count, 0, n_bins)
        means = (sums[hi, columns] - sums[lo, columns]) / count
        return np.where(inside, means, np.nan)

    shadow = window_mean(start)
    valid = np.isfinite(shadow)
    # The brighter side's median over the beams (the median of per-beam maxima would favour
    # the speckle: a maximum of two noisy means is biased up).
    references = [window_mean(first)[valid] for first in (past, before)]
    levels = [np.median(side[np.isfinite(side)]) for side in references
              if np.isfinite(side).sum() >= 5]
    if valid.sum() < 5 or not levels:
        return np.nan, np.nan
    shadow_level, reference_level = np.median(shadow[valid]), max(levels)
    contrast = float(reference_level - water)
    return float(reference_level - shadow_level) / max(contrast, 1e-6), contrast


def _line_distances(xy: np.ndarray, origin: np.ndarray, direction: np.ndarray) -> np.ndarray:
    offset = xy - origin
    return np.abs(offset[:, 0] * direction[1] - offset[:, 1] * direction[0])


def _principal_line(xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Centroid and unit direction of the total-least-squares line (principal axis of the 2 x 2
    scatter matrix: the SVD's answer at a fraction of its cost for thousands of points)."""
    centre = xy.mean(axis=0)
    offset = xy - centre
    sxx, syy = float(offset[:, 0] @ offset[:, 0]), float(offset[:, 1] @ offset[:, 1])
    sxy = float(offset[:, 0] @ offset[:, 1])
    angle = 0.5 * np.arctan2(2.0 * sxy, sxx - syy)
    return centre, np.array([np.cos(angle), np.sin(angle)])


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
    # Distance of point p to line (o, d) is |p . n - o . n| with the normal n: one matrix
    # product scores every hypothesis against every point.
    normals = np.column_stack([-directions[:, 1], directions[:, 0]])
    distances = np.abs(scored @ normals.T - np.einsum("ij,ij->i", origins, normals))
    best = int(np.argmax((distances < half_width).sum(axis=0)))
    inliers = _line_distances(xy, origins[best], directions[best]) < half_width
    for _ in range(2):  # least-squares refinement, as the seed's blue line
        if inliers.sum() < 2:
            break
        centre, direction = _principal_line(xy[inliers])
        inliers = _line_distances(xy, centre, direction) < half_width
    return inliers


def casts_shadow(
    intensity: np.ndarray,
    ranges_m: np.ndarray,
    pixels: np.ndarray,
    seabed: FlatSeabed,
    water: float,
    cfg: SonarConfig,
) -> bool:
    """Whether the echo ``pixels`` may be a pipe by its shadow: its shadow is at least
    ``shadow_min_depth`` deep, or the seabed behind it is too dim (``shadow_min_contrast``)
    or too little of it is in the fan for a shadow to show."""
    depth, contrast = shadow_depth(intensity, ranges_m, pixels, seabed, water, cfg)
    if not np.isfinite(depth) or contrast < cfg.shadow_min_contrast:
        return True
    return depth >= cfg.shadow_min_depth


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
    xy, pixels, stride = candidate_returns(
        intensity, ranges_m, azimuths_rad, seabed, band_bins, cfg
    )
    front = seabed_front(intensity)
    water = water_level(intensity)
    # The minimum support counts returns of the image; the cap kept one in ``stride``.
    needed = int(np.ceil(min_support(ranges_m, azimuths_rad, cfg) / stride))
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
            residual = _line_distances(xy[members], centre, direction)
            rms = float(np.sqrt(np.mean(residual**2)))
            # A pipe's echo gathers along its axis, inside the corridor (which also takes the
            # lay-over and the beam blur); clutter (speckle on a bright slope, a row of rocks)
            # fills the corridor evenly, RMS = half width / sqrt(3).
            if (
                np.ptp(t) >= cfg.min_length_m
                and along_front <= cfg.max_front_share
                and rms <= cfg.max_residual_ratio * half_width
                and casts_shadow(intensity, ranges_m, pixels[members], seabed, water, cfg)
            ):
                segments.append(
                    LineSegment(
                        start=centre + t.min() * direction,
                        end=centre + t.max() * direction,
                        support=int(members.size) * stride,
                        residual_m=rms,
                        t_inliers=t - t.min(),
                        pixels=pixels[members],
                    )
                )
        # The whole inlier corridor leaves, found or not: the next RANSAC looks elsewhere.
        xy, pixels = xy[~inliers], pixels[~inliers]
    return segments
