"""Data association in the world frame: gating, confirmation and pairwise consistency.

Numpy only (no graph): the backend hands in world-frame observations with their covariances,
and the extra covariance of the vehicle's drift since a track was last seen.

- Point landmarks, pipe runs and net panels are gated per class by a chi-square test on the
  Mahalanobis distance; the nearest track inside the gate wins.
- A new landmark starts as a *candidate* and enters the graph only once it has been seen in
  ``confirm_count`` keyframes; every ``confirm_check_every`` (K) keyframes, candidates older
  than K keyframes that were seen fewer times are dropped (the validation count of seed
  000's information unification algorithm, K = 5, threshold 2).
- A pipe observation reaching past a run's end joins it unless a node is tied there or the
  observation itself starts there with a real end (a junction); two confirmed runs that
  turn out to be one line (:func:`lines_d2`, overlapping extents) are merged by the backend.
- Loop-closing associations are accepted only as a pairwise-consistent set
  (PCM-style maximum clique on the pose corrections they imply).
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass, field
from functools import cache
from typing import Any

import numpy as np
from scipy.special import chdtri

from frontends.observations import PipeEnd, PointKind
from slam.backend_config import AssociationConfig

# Runs more than this far from parallel (about 26 degrees) are never duplicates of each other.
_MERGE_MIN_COS = 0.9


@cache
def chi2_gate(probability: float, dof: int) -> float:
    """The chi-square quantile of ``probability`` for ``dof`` degrees of freedom."""
    return float(chdtri(dof, 1.0 - probability))


def mahalanobis2(residual: np.ndarray, covariance: np.ndarray) -> float:
    """Squared Mahalanobis norm of ``residual`` under ``covariance``."""
    if residual.shape[0] == 2:  # closed form: the general solver's overhead dominates here
        (a, b), (c, d) = covariance
        x, y = residual
        return float((d * x * x - (b + c) * x * y + a * y * y) / (a * d - b * c))
    return float(residual @ np.linalg.solve(covariance, residual))


@dataclass
class Track:
    """A landmark hypothesis: a candidate until confirmed, then a graph variable (``key``)."""

    id: int
    first_frame: int
    last_frame: int
    count: int = 1  # distinct keyframes it was seen in (the validation count)
    observations: int = 0  # factors in the graph from this track's observations
    key: int | None = None
    retired: bool = False  # every measurement was undone: out of the map and of association
    pending: list[Any] = field(default_factory=list)  # observations buffered until confirmed

    @property
    def confirmed(self) -> bool:
        """Whether the track is a graph variable."""
        return self.key is not None

    def seen(self, frame: int) -> None:
        """Count a sighting in keyframe ``frame`` (once per keyframe)."""
        if frame != self.last_frame:
            self.count += 1
            self.last_frame = frame


@dataclass
class PointTrack(Track):
    """A valve, elbow, tee, pipe end, hole or defect."""

    kind: PointKind = PointKind.VALVE
    p_world: np.ndarray = field(default_factory=lambda: np.zeros(3))
    covariance: np.ndarray = field(default_factory=lambda: np.eye(3))  # of the fused measurements
    type_votes: Counter = field(default_factory=Counter)
    axis_sum: np.ndarray = field(default_factory=lambda: np.zeros(3))
    sizes_m: list[float] = field(default_factory=list)
    panel: int | None = None  # the plane track a hole is tied to
    subtype: str | None = None  # e.g. a defect's type: tracks of different subtypes never merge

    def fuse(self, p_world: np.ndarray, covariance: np.ndarray) -> None:
        """Information-weighted fusion of a new world-frame measurement (candidates' estimate)."""
        info = np.linalg.inv(self.covariance)
        info_new = np.linalg.inv(covariance)
        self.covariance = np.linalg.inv(info + info_new)
        self.p_world = self.covariance @ (info @ self.p_world + info_new @ p_world)

    def add_attributes(self, attributes: dict[str, Any], world_R_sensor: np.ndarray) -> None:
        """Accumulate class attributes: valve type votes and axis, hole size."""
        if "valve_type" in attributes:
            self.type_votes[str(attributes["valve_type"])] += 1
        if "axis" in attributes:
            axis = world_R_sensor @ np.asarray(attributes["axis"], dtype=float)
            # A valve axis has no sign: align it with the running sum before adding.
            self.axis_sum += axis if axis @ self.axis_sum >= 0.0 else -axis
        if "diameter_m" in attributes:
            self.sizes_m.append(float(attributes["diameter_m"]))


@dataclass
class RunTrack(Track):
    """A straight pipe run: a point on its axis, the axis direction and its seen extent."""

    point_world: np.ndarray = field(default_factory=lambda: np.zeros(3))
    direction_world: np.ndarray = field(default_factory=lambda: np.array([1.0, 0.0, 0.0]))
    s_min: float = 0.0
    s_max: float = 0.0
    diameters_m: list[float] = field(default_factory=list)
    cross_covariance: np.ndarray = field(default_factory=lambda: np.eye(2) * 1e-4)
    direction_cov: np.ndarray = field(default_factory=lambda: np.eye(3))  # of direction_world
    nodes: dict[int, int] = field(default_factory=dict)  # point track id -> end (0 low, 1 high s)
    ties: list[Any] = field(default_factory=list)  # the graph's node-on-line factors (records)
    merge_checked_m: float = 0.0  # the run's length when it was last checked for a duplicate
    low_closed: bool = False  # the low-s end is tied to a node (elbow, tee, valve, end)
    high_closed: bool = False

    def basis(self) -> np.ndarray:
        """(3, 2) two unit vectors across the axis."""
        return _across(self.direction_world)

    def along(self, p_world: np.ndarray) -> Any:
        """Position s of points (..., 3) projected on the axis, m (a float for one point)."""
        return (p_world - self.point_world) @ self.direction_world

    def nearer_high_end(self, p_world: np.ndarray) -> bool:
        """Whether ``p_world`` projects nearer the high-s end of the seen extent than the low."""
        s = float(self.along(p_world))
        return abs(s - self.s_max) < abs(s - self.s_min)

    def extend(self, samples_world: np.ndarray) -> None:
        """Grow the seen extent with new samples."""
        s = self.along(samples_world)
        self.s_min, self.s_max = min(self.s_min, float(s.min())), max(self.s_max, float(s.max()))


@dataclass
class PlaneTrack(Track):
    """A net panel ``normal . p = distance``."""

    normal_world: np.ndarray = field(default_factory=lambda: np.array([0.0, 0.0, 1.0]))
    distance_m: float = 0.0
    covariance: np.ndarray = field(default_factory=lambda: np.eye(2) * 1e-2)  # (angle, distance)
    points_world: list[np.ndarray] = field(default_factory=list)  # hole/obs centres, for extent


def axis_fit(
    samples: np.ndarray, covariances: np.ndarray | None = None, iterations: int = 8
) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """A point on the line through (N, 3) samples, its unit direction (first to last sample)
    and, with ``covariances``, the (3, 3) covariance of that direction.

    With ``covariances`` (N, 3, 3) the line minimises the samples' Mahalanobis distances
    across it (Gauss-Newton over the 4 line parameters from the principal axis). A sonar's
    samples are uncertain by metres in elevation: a plain principal axis would tilt.
    """
    centroid = samples.mean(axis=0)
    _, _, vt = np.linalg.svd(samples - centroid)
    principal = _first_to_last(vt[0], samples)
    if covariances is None:
        return centroid, principal, None
    point, direction, direction_cov = _line_gauss_newton(
        samples, covariances, centroid, principal, iterations
    )
    return point, _first_to_last(direction, samples), direction_cov


def _across(direction: np.ndarray) -> np.ndarray:
    """(3, 2) two unit vectors across ``direction``."""
    dx, dy, dz = direction.tolist()  # plain floats: this runs for every gated run
    # x = helper cross direction, with the helper the axis least aligned with it.
    x0, x1, x2 = (0.0, -dz, dy) if abs(dx) < 0.9 else (dz, 0.0, -dx)
    norm = math.sqrt(x0 * x0 + x1 * x1 + x2 * x2)
    x0, x1, x2 = x0 / norm, x1 / norm, x2 / norm
    y0, y1, y2 = dy * x2 - dz * x1, dz * x0 - dx * x2, dx * x1 - dy * x0
    return np.array([[x0, y0], [x1, y1], [x2, y2]])


def _inverse_2x2(m: np.ndarray) -> np.ndarray:
    """Inverses of a stack (N, 2, 2) of symmetric positive-definite matrices."""
    det = m[:, 0, 0] * m[:, 1, 1] - m[:, 0, 1] * m[:, 1, 0]
    inverse = np.empty_like(m)
    inverse[:, 0, 0], inverse[:, 1, 1] = m[:, 1, 1] / det, m[:, 0, 0] / det
    inverse[:, 0, 1], inverse[:, 1, 0] = -m[:, 0, 1] / det, -m[:, 1, 0] / det
    return inverse


def _line_gauss_newton(
    samples: np.ndarray,
    covariances: np.ndarray,
    point: np.ndarray,
    direction: np.ndarray,
    iterations: int,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Minimise sum_i |B^T (p_i - c)|^2 under (B^T S_i B) over c (across) and d (tilt).

    To first order, moving c by B dc changes residual i by -dc and tilting d by B dd changes
    it by -s_i dd (s_i the sample's position along the axis), so the normal equations are
    sums of W_i, s_i W_i and s_i^2 W_i.
    """
    normal = np.eye(4)
    for _ in range(iterations):
        basis = _across(direction)
        offsets = samples - point
        residual = offsets @ basis
        s = offsets @ direction
        W = _inverse_2x2(basis.T @ covariances @ basis)
        Wr = (W @ residual[:, :, None])[:, :, 0]
        # Moments sum_i s_i^k W_i (k = 0, 1, 2) and sum_i s_i^k W_i r_i (k = 0, 1) in two
        # products (np.block and per-moment sums cost more than the arithmetic here).
        powers = np.stack([np.ones_like(s), s, s * s])
        moments = np.tensordot(powers, W, axes=1)
        normal = np.empty((4, 4))
        normal[:2, :2], normal[2:, 2:] = moments[0], moments[2]
        normal[:2, 2:] = normal[2:, :2] = moments[1]
        gradient = -(powers[:2] @ Wr).reshape(4)
        # Regularised: samples with no spread along the axis (a zero-length view) leave the
        # tilt free, and the direction then comes out unknown rather than singular.
        normal += 1e-9 * np.eye(4)
        step = -np.linalg.solve(normal, gradient)
        point = point + basis @ step[:2]
        direction = direction + basis @ step[2:]
        direction /= np.sqrt(direction @ direction)
        # Keep the point at the samples' middle along the axis.
        point = point + direction * float(((samples - point) @ direction).mean())
        if step @ step < 1e-12:
            break
    basis = _across(direction)
    direction_cov = basis @ np.linalg.inv(normal)[2:, 2:] @ basis.T
    return point, direction, direction_cov


def _first_to_last(direction: np.ndarray, samples: np.ndarray) -> np.ndarray:
    return direction if direction @ (samples[-1] - samples[0]) >= 0.0 else -direction


def cross_offsets(
    samples: np.ndarray, covariances: np.ndarray, points: np.ndarray, bases: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Information-weighted mean offsets of the samples across several axes at once.

    ``samples`` (N, 3) with ``covariances`` (N, 3, 3); axis r passes through ``points[r]``
    with ``bases[r]`` (3, 2) across it. Returns the mean offsets (R, 2) and their
    covariances (R, 2, 2).
    """
    offsets = (
        np.einsum("nj,rjk->rnk", samples, bases) - np.einsum("rj,rjk->rk", points, bases)[:, None]
    )
    across = bases.transpose(0, 2, 1)[:, None] @ covariances[None] @ bases[:, None]  # (R, N, 2, 2)
    info = _inverse_2x2(across.reshape(-1, 2, 2)).reshape(across.shape)
    covariance = _inverse_2x2(info.sum(axis=1))
    mean = np.einsum("rij,rj->ri", covariance, np.einsum("rnij,rnj->ri", info, offsets))
    return mean, covariance


class Associator:
    """Tracks of every class and the association rules between observations and tracks."""

    def __init__(self, config: AssociationConfig) -> None:
        self.config = config
        self.points: dict[PointKind, list[PointTrack]] = {kind: [] for kind in PointKind}
        self.runs: list[RunTrack] = []
        self.planes: list[PlaneTrack] = []
        self._next_id = 0
        self.dropped = 0  # candidates removed by the validation count check

    def new_id(self) -> int:
        """A fresh track id."""
        self._next_id += 1
        return self._next_id - 1

    def _gate(self, dof: int) -> float:
        return chi2_gate(self.config.gate_probability, dof)

    # ------------------------------------------------------------ points

    def match_point(
        self,
        kind: PointKind,
        p_world: np.ndarray,
        covariance: np.ndarray,
        drift: Any,
        frame: int | None = None,
        subtype: str | None = None,
    ) -> PointTrack | None:
        """The track of ``kind`` nearest ``p_world`` in Mahalanobis distance inside the gate.

        ``drift(track)`` is the (3, 3) world-position covariance the vehicle accumulated since
        the track was last seen; confirmed tracks win over candidates at equal distance. With
        ``frame``, a loop-closing match gets the wider ``loop_gate_probability`` gate: DR
        covariances are optimistic over long loops, and PCM checks those matches afterwards.
        """
        best, best_d2 = None, np.inf
        gate, loop_gate = self._gate(3), chi2_gate(self.config.loop_gate_probability, 3)
        floor = np.eye(3) * self.config.track_sigma_floor_m**2
        for track in self.points[kind]:
            if track.retired or (subtype and track.subtype and subtype != track.subtype):
                continue
            residual = p_world - track.p_world
            if residual @ residual > self.config.search_radius_m**2:
                continue
            innovation = covariance + track.covariance + floor + drift(track)
            # Cheap reject before solving: farther than 10 sigma of the innovation.
            if residual @ residual > 100.0 * np.trace(innovation):
                continue
            d2 = mahalanobis2(residual, innovation)
            closing = frame is not None and self.is_loop_closure(track, frame)
            if d2 >= (loop_gate if closing else gate):
                continue
            if d2 < best_d2 or (d2 == best_d2 and track.confirmed):
                best, best_d2 = track, d2
        return best

    def new_point(
        self, kind: PointKind, p_world: np.ndarray, covariance: np.ndarray, frame: int
    ) -> PointTrack:
        """Start a candidate point track."""
        track = PointTrack(
            id=self.new_id(),
            first_frame=frame,
            last_frame=frame,
            kind=kind,
            p_world=p_world.copy(),
            covariance=covariance.copy(),
        )
        self.points[kind].append(track)
        return track

    # ------------------------------------------------------------ pipes

    def match_run(
        self,
        samples_world: np.ndarray,
        covariances: np.ndarray,
        drift: Any,
        ends: tuple[PipeEnd, PipeEnd] = (PipeEnd.CUT, PipeEnd.CUT),
    ) -> RunTrack | None:
        """The run matching a pipe observation by direction, cross-axis distance and overlap.

        ``covariances`` (N, 3, 3) are the world covariances of the samples; ``ends`` what the
        observation says terminates its first and last sample.
        """
        fit: tuple | None = None  # the observation's own axis, fitted only when needed
        best, best_d2 = None, self._gate(4)
        floor = np.eye(2) * self.config.track_sigma_floor_m**2
        direction_floor = np.eye(2) * self.config.run_direction_sigma_floor_rad**2
        candidates = self._run_candidates(samples_world, ends)
        if not candidates:
            return None
        bases = np.array([run.basis() for run in candidates])
        points = np.array([run.point_world for run in candidates])
        offsets, offset_covs = cross_offsets(samples_world, covariances, points, bases)
        drifts = np.array([drift(run) for run in candidates])
        cross = (
            offset_covs
            + bases.transpose(0, 2, 1) @ drifts @ bases
            + np.array([run.cross_covariance for run in candidates])
            + floor
        )
        offset_d2 = np.einsum("ri,rij,rj->r", offsets, _inverse_2x2(cross), offsets)
        determined = bool((offset_d2 < best_d2).any()) and self.determined(covariances)
        for run, basis, d2 in zip(candidates, bases, offset_d2.tolist(), strict=True):
            if d2 >= best_d2:
                continue
            if not determined:
                # Its own axis is unknown (e.g. sonar elevation): gate on the offset alone.
                best, best_d2 = run, d2
                continue
            if fit is None:
                fit = axis_fit(samples_world, covariances)
            _, direction, direction_cov = fit
            # The direction difference across the run's axis (2 dof), sign-aligned.
            aligned = direction if direction @ run.direction_world >= 0.0 else -direction
            tilt = basis.T @ (aligned - run.direction_world)
            tilt_cov = basis.T @ (direction_cov + run.direction_cov) @ basis + direction_floor
            d2 += mahalanobis2(tilt, tilt_cov)
            if d2 < best_d2:
                best, best_d2 = run, d2
        return best

    def _run_candidates(
        self, samples_world: np.ndarray, ends: tuple[PipeEnd, PipeEnd]
    ) -> list[RunTrack]:
        """The runs near enough a pipe observation to be gated, in one vectorised pass.

        Near: the observation's centre within the search radius of the run's axis, overlapping
        its seen extent up to ``pipe_max_gap_m``, and not reaching past a run end by more than
        ``pipe_end_gap_m`` where beyond lies another run (e.g. the next one of a straight line
        through a valve): an end tied to a node, or one the observation meets with a real end
        of its own (it starts where the run stops, and says a pipe ends there). One frontend's
        claim of a real end is no reason on its own: a sonar claims one on half its traces
        where the pipe goes on (default mission), so the next view past it would start a
        duplicate run.
        """
        runs = [r for r in self.runs if not r.retired]
        if not runs:
            return []
        # Stacked from the arrays themselves: unpacking them into tuples of numpy scalars took
        # twice as long, and this runs for every pipe observation.
        points = np.array([r.point_world for r in runs])
        directions = np.array([r.direction_world for r in runs])
        run_low, run_high, low_closed, high_closed = np.array(
            [(r.s_min, r.s_max, r.low_closed, r.high_closed) for r in runs], dtype=float
        ).T
        to_centre = samples_world.mean(axis=0) - points
        along = np.einsum("ij,ij->i", to_centre, directions)
        off_axis2 = np.einsum("ij,ij->i", to_centre, to_centre) - along**2
        near = off_axis2 <= self.config.search_radius_m**2
        s = samples_world @ directions.T - np.einsum("ij,ij->i", points, directions)  # (N, runs)
        s_low, s_high = s.min(axis=0), s.max(axis=0)
        gap, end_gap = self.config.pipe_max_gap_m, self.config.pipe_end_gap_m
        overlap = (s_high >= run_low - gap) & (s_low <= run_high + gap)
        closed_low, closed_high = low_closed > 0, high_closed > 0
        real_first, real_last = (end != PipeEnd.CUT for end in ends)
        if real_first or real_last:  # else the observation meets no run at a junction
            # The observation's ends in each run's order along the axis, and whether real.
            first_low = s[0] <= s[-1]
            low_end = np.where(first_low, s[0], s[-1])
            high_end = np.where(first_low, s[-1], s[0])
            real_low = np.where(first_low, real_first, real_last)
            real_high = np.where(first_low, real_last, real_first)
            tolerance = self.config.pipe_junction_tolerance_m
            closed_low = closed_low | (real_high & (high_end < run_low + tolerance))
            closed_high = closed_high | (real_low & (low_end > run_high - tolerance))
        past_end = (closed_low & (s_low < run_low - end_gap)) | (
            closed_high & (s_high > run_high + end_gap)
        )
        return [runs[i] for i in np.flatnonzero(near & overlap & ~past_end)]

    def duplicate_candidates(self, run: RunTrack) -> list[RunTrack]:
        """Other confirmed runs nearly along ``run``'s axis whose seen extents overlap it by at
        least ``run_merge_overlap_m`` (a cheap geometric filter before :func:`lines_d2`), and
        that do not meet it at a node (two runs either side of a valve or a tee)."""
        found = []
        for other in self.runs:
            if other is run or not other.confirmed or other.retired or _meet_at_node(run, other):
                continue
            cos = abs(float(other.direction_world @ run.direction_world))
            if cos < _MERGE_MIN_COS or run_overlap(run, other) < self.config.run_merge_overlap_m:
                continue
            offset = other.point_world - run.point_world
            lateral = offset - (offset @ run.direction_world) * run.direction_world
            if lateral @ lateral <= self.config.search_radius_m**2:
                found.append(other)
        return found

    def determined(self, covariances: np.ndarray) -> bool:
        """Whether a pipe observation fixes its own axis: every sample precise in 3-D.

        A forward-looking sonar's samples are uncertain by up to metres in elevation, so on
        its own it cannot tell a pipe's tilt: such observations join runs but start none.
        """
        limit = self.config.run_seed_max_sigma_m**2
        # The largest eigenvalue lies between the largest diagonal entry and the trace: most
        # observations are decided by those bounds without an eigendecomposition.
        diagonals = np.diagonal(covariances, axis1=1, axis2=2)
        if diagonals.max() > limit:
            return False
        if diagonals.sum(axis=1).max() <= limit:
            return True
        return float(np.linalg.eigvalsh(covariances).max()) <= limit

    def new_run(self, samples_world: np.ndarray, covariances: np.ndarray, frame: int) -> RunTrack:
        """Start a candidate run from one observation."""
        centroid, direction, direction_cov = axis_fit(samples_world, covariances)
        run = RunTrack(
            id=self.new_id(),
            first_frame=frame,
            last_frame=frame,
            point_world=centroid,
            direction_world=direction,
            direction_cov=direction_cov,
        )
        _, covariance = cross_offsets(samples_world, covariances, centroid[None], run.basis()[None])
        run.cross_covariance = covariance[0]
        run.extend(samples_world)
        self.runs.append(run)
        return run

    # ------------------------------------------------------------ planes

    def match_plane(
        self, normal_world: np.ndarray, point_world: np.ndarray, covariance: np.ndarray, drift: Any
    ) -> PlaneTrack | None:
        """The panel nearest a plane observation in (normal angle, offset), inside the gate.

        ``point_world`` is a point of the observed plane where it was seen; the offset is its
        distance from the panel's plane (a plane's distance from the far origin would mix in
        the normal's noise times the lever arm). ``covariance`` is (2, 2) over (angle, offset).
        """
        best, best_d2 = None, self._gate(2)
        floor = np.diag(
            [self.config.run_direction_sigma_floor_rad, self.config.track_sigma_floor_m]
        )
        for plane in self.planes:
            if plane.retired:
                continue
            cos = abs(float(np.clip(normal_world @ plane.normal_world, -1.0, 1.0)))
            offset = float(plane.normal_world @ point_world - plane.distance_m)
            residual = np.array([np.arccos(cos), offset])
            d2 = mahalanobis2(residual, covariance + plane.covariance + drift(plane) + floor**2)
            if d2 < best_d2:
                best, best_d2 = plane, d2
        return best

    def new_plane(
        self, normal_world: np.ndarray, distance_m: float, covariance: np.ndarray, frame: int
    ) -> PlaneTrack:
        """Start a candidate panel."""
        plane = PlaneTrack(
            id=self.new_id(),
            first_frame=frame,
            last_frame=frame,
            normal_world=normal_world.copy(),
            distance_m=float(distance_m),
            covariance=covariance.copy(),
        )
        self.planes.append(plane)
        return plane

    # ------------------------------------------------------------ confirmation

    def prune(self, frame: int) -> None:
        """The validation count check, run every K keyframes: drop rarely seen candidates."""
        every = self.config.confirm_check_every
        if frame % every:
            return

        def keep(track: Track) -> bool:
            stale = frame - track.first_frame >= every and track.count < self.config.confirm_count
            # A candidate that never becomes determined (e.g. a run only a sonar saw) and was
            # not seen for a while is dropped too.
            lost = frame - track.last_frame >= self.config.candidate_timeout_keyframes
            return track.confirmed or not (stale or lost)

        for kind, tracks in self.points.items():
            kept = [t for t in tracks if keep(t)]
            self.dropped += len(tracks) - len(kept)
            self.points[kind] = kept
        kept_runs = [r for r in self.runs if keep(r)]
        kept_planes = [p for p in self.planes if keep(p)]
        self.dropped += len(self.runs) - len(kept_runs) + len(self.planes) - len(kept_planes)
        self.runs, self.planes = kept_runs, kept_planes

    def is_loop_closure(self, track: Track, frame: int) -> bool:
        """Whether matching a confirmed landmark unseen for ``loop_gap_keyframes`` closes a loop."""
        return track.confirmed and frame - track.last_frame >= self.config.loop_gap_keyframes


def _meet_at_node(a: RunTrack, b: RunTrack) -> bool:
    """Whether two runs share a node with each reaching away from it on its own side."""
    flip = b.direction_world @ a.direction_world < 0.0
    return any(
        a.nodes[n] != (1 - b.nodes[n] if flip else b.nodes[n])
        for n in a.nodes.keys() & b.nodes.keys()
    )


def extent_on(a: RunTrack, b: RunTrack) -> tuple[float, float]:
    """``b``'s seen extent projected on ``a``'s axis (low, high), m."""
    ends = b.point_world + np.outer([b.s_min, b.s_max], b.direction_world)
    s = a.along(ends)
    return float(s.min()), float(s.max())


def run_overlap(a: RunTrack, b: RunTrack) -> float:
    """Length along ``a``'s axis over which the seen extents of two runs overlap (negative: the
    gap between them), m."""
    low, high = extent_on(a, b)
    return min(a.s_max, high) - max(a.s_min, low)


def lines_d2(
    a: RunTrack,
    b: RunTrack,
    covariances: tuple[tuple[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]],
    floor_m: float,
    floor_rad: float,
) -> float:
    """Squared Mahalanobis distance (4 dof) between the axes of two runs, at their overlap.

    ``covariances`` holds, for ``a`` then ``b``, the world covariances of the axis point
    (3, 3) and of the unit direction (3, 3); ``floor_m`` and ``floor_rad`` are added across.
    The offset is that of ``b``'s axis from ``a``'s at the middle of their overlap, the tilt
    that of their directions (sign-aligned), both across ``a``'s axis.
    """
    (point_a, direction_a), (point_b, direction_b) = covariances
    low, high = extent_on(a, b)
    s_mid = 0.5 * (max(a.s_min, low) + min(a.s_max, high))
    on_a = a.point_world + s_mid * a.direction_world
    lever_b = float(b.along(on_a))
    on_b = b.point_world + lever_b * b.direction_world
    basis = a.basis()
    floor = np.eye(2)
    offset_cov = (
        basis.T @ (point_a + s_mid**2 * direction_a + point_b + lever_b**2 * direction_b) @ basis
        + floor * floor_m**2
    )
    sign = 1.0 if b.direction_world @ a.direction_world >= 0.0 else -1.0
    tilt = basis.T @ (sign * b.direction_world - a.direction_world)
    tilt_cov = basis.T @ (direction_a + direction_b) @ basis + floor * floor_rad**2
    return mahalanobis2(basis.T @ (on_b - on_a), offset_cov) + mahalanobis2(tilt, tilt_cov)


def consistent_subset(
    offsets: np.ndarray, covariances: np.ndarray, probability: float
) -> list[int]:
    """The largest set of mutually consistent loop closures (PCM-style maximum clique).

    Each loop closure i implies a correction ``offsets[i]`` (3,) of the vehicle position with
    covariance ``covariances[i]``; two are consistent when their difference passes the
    chi-square test. Returns indices of a maximum clique of the consistency graph.
    """
    count = len(offsets)
    threshold = chi2_gate(probability, 3)
    adjacent = [set() for _ in range(count)]
    for i in range(count):
        for j in range(i + 1, count):
            d2 = mahalanobis2(offsets[i] - offsets[j], covariances[i] + covariances[j])
            if d2 < threshold:
                adjacent[i].add(j)
                adjacent[j].add(i)
    best: list[int] = []

    def expand(clique: list[int], candidates: set[int], excluded: set[int]) -> None:
        nonlocal best
        if not candidates and not excluded:
            if len(clique) > len(best):
                best = list(clique)
            return
        for vertex in list(candidates):
            expand([*clique, vertex], candidates & adjacent[vertex], excluded & adjacent[vertex])
            candidates.remove(vertex)
            excluded.add(vertex)

    expand([], set(range(count)), set())
    return sorted(best)
