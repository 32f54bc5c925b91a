"""Data association in the world frame: gating, confirmation and pairwise consistency.

Numpy only (no graph): the backend hands in world-frame observations with their covariances,
and the extra covariance of the vehicle's drift since a track was last seen.

- Point landmarks, pipe runs and net panels are gated per class by a chi-square test on the
  Mahalanobis distance; the nearest track inside the gate wins.
- A new landmark starts as a *candidate* and enters the graph only once it has been seen in
  ``confirm_count`` keyframes; every ``confirm_check_every`` (K) keyframes, candidates older
  than K keyframes that were seen fewer times are dropped (the validation count of seed
  000's information unification algorithm, K = 5, threshold 2).
- Loop-closing associations are accepted only as a pairwise-consistent set
  (PCM-style maximum clique on the pose corrections they imply).
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field
from functools import cache
from typing import Any

import numpy as np
from scipy.special import chdtri

from frontends.observations import PointKind
from slam.backend_config import AssociationConfig


@cache
def chi2_gate(probability: float, dof: int) -> float:
    """The chi-square quantile of ``probability`` for ``dof`` degrees of freedom."""
    return float(chdtri(dof, 1.0 - probability))


def mahalanobis2(residual: np.ndarray, covariance: np.ndarray) -> float:
    """Squared Mahalanobis norm of ``residual`` under ``covariance``."""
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
    nodes: dict[int, int] = field(default_factory=dict)  # point track id -> run end side (0 or 1)

    def basis(self) -> np.ndarray:
        """(3, 2) two unit vectors across the axis."""
        d = self.direction_world
        helper = np.array([1.0, 0.0, 0.0]) if abs(d[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
        x = np.cross(helper, d)
        x /= np.linalg.norm(x)
        return np.column_stack([x, np.cross(d, x)])

    def extend(self, samples_world: np.ndarray) -> None:
        """Grow the seen extent with new samples."""
        s = (samples_world - self.point_world) @ self.direction_world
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
    across it (Gauss-Newton over the 4 line parameters, from two starts, the better kept). A
    sonar's samples are uncertain by metres in elevation: a plain principal axis would tilt.
    """
    centroid = samples.mean(axis=0)
    _, _, vt = np.linalg.svd(samples - centroid)
    principal = _first_to_last(vt[0], samples)
    if covariances is None:
        return centroid, principal, None
    chord = samples[-1] - samples[0]
    starts = [principal] + ([chord / np.linalg.norm(chord)] if np.linalg.norm(chord) > 0 else [])
    fits = [_line_gauss_newton(samples, covariances, centroid, d, iterations) for d in starts]
    cost, point, direction, direction_cov = min(fits, key=lambda fit: fit[0])
    return point, _first_to_last(direction, samples), direction_cov


def _across(direction: np.ndarray) -> np.ndarray:
    """(3, 2) two unit vectors across ``direction``."""
    helper = np.array([1.0, 0.0, 0.0]) if abs(direction[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = np.cross(helper, direction)
    x /= np.linalg.norm(x)
    return np.column_stack([x, np.cross(direction, x)])


def _line_gauss_newton(
    samples: np.ndarray, covariances: np.ndarray, point: np.ndarray, direction: np.ndarray,
    iterations: int,
) -> tuple[float, np.ndarray, np.ndarray, np.ndarray]:
    """Minimise sum_i |B^T (p_i - c)|^2 under (B^T S_i B) over c (across) and d (tilt).

    To first order, moving c by B dc changes the residual by -dc, tilting d by B dd changes
    it by -s_i dd (s_i the sample's position along the axis).
    """
    normal = np.eye(4)
    cost = np.inf
    for _ in range(iterations):
        basis = _across(direction)
        residual = (samples - point) @ basis
        s = (samples - point) @ direction
        info = np.linalg.inv(np.einsum("ji,njk,kl->nil", basis, covariances, basis))
        jacobian = np.concatenate([-np.tile(np.eye(2), (len(s), 1, 1)), -s[:, None, None] * np.eye(2)], axis=2)
        normal = np.einsum("nji,njk,nkl->il", jacobian, info, jacobian)
        gradient = np.einsum("nji,njk,nk->i", jacobian, info, residual)
        cost = float(np.einsum("ni,nij,nj->", residual, info, residual))
        step = -np.linalg.solve(normal + 1e-9 * np.eye(4), gradient)
        point = point + basis @ step[:2]
        direction = direction + basis @ step[2:]
        direction /= np.linalg.norm(direction)
        # Keep the point at the samples' middle along the axis.
        point = point + direction * float(((samples - point) @ direction).mean())
    basis = _across(direction)
    direction_cov = basis @ np.linalg.inv(normal)[2:, 2:] @ basis.T
    return cost, point, direction, direction_cov


def _first_to_last(direction: np.ndarray, samples: np.ndarray) -> np.ndarray:
    return direction if direction @ (samples[-1] - samples[0]) >= 0.0 else -direction


def cross_offset(
    samples: np.ndarray, covariances: np.ndarray, point: np.ndarray, basis: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Information-weighted mean (2,) of the samples' offsets across an axis, and its covariance."""
    offsets = (samples - point) @ basis
    info = np.linalg.inv(np.einsum("ij,njk,kl->nil", basis.T, covariances, basis))
    covariance = np.linalg.inv(info.sum(axis=0))
    return covariance @ np.einsum("nij,nj->i", info, offsets), covariance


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
    ) -> PointTrack | None:
        """The track of ``kind`` nearest ``p_world`` in Mahalanobis distance inside the gate.

        ``drift(track)`` is the (3, 3) world-position covariance the vehicle accumulated since
        the track was last seen; confirmed tracks win over candidates at equal distance.
        """
        best, best_d2 = None, self._gate(3)
        floor = np.eye(3) * self.config.track_sigma_floor_m**2
        for track in self.points[kind]:
            if track.retired:
                continue
            residual = p_world - track.p_world
            innovation = covariance + track.covariance + floor + drift(track)
            # Cheap reject before solving: farther than 10 sigma of the innovation.
            if residual @ residual > 100.0 * np.trace(innovation):
                continue
            d2 = mahalanobis2(residual, innovation)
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
        self, samples_world: np.ndarray, covariances: np.ndarray, drift: Any
    ) -> RunTrack | None:
        """The run matching a pipe observation by direction, cross-axis distance and overlap.

        ``covariances`` (N, 3, 3) are the world covariances of the samples.
        """
        _, direction, direction_cov = axis_fit(samples_world, covariances)
        best, best_d2 = None, self._gate(4)
        cos_max = np.cos(self.config.pipe_max_angle_rad)
        floor = np.eye(2) * self.config.track_sigma_floor_m**2
        direction_floor = np.eye(2) * self.config.run_direction_sigma_floor_rad**2
        for run in self.runs:
            if run.retired or abs(direction @ run.direction_world) < cos_max:
                continue
            s = (samples_world - run.point_world) @ run.direction_world
            gap = self.config.pipe_max_gap_m
            if s.max() < run.s_min - gap or s.min() > run.s_max + gap:
                continue
            basis = run.basis()
            offset, offset_cov = cross_offset(samples_world, covariances, run.point_world, basis)
            cross = offset_cov + basis.T @ drift(run) @ basis + run.cross_covariance + floor
            # The direction difference across the run's axis (2 dof), sign-aligned.
            aligned = direction if direction @ run.direction_world >= 0.0 else -direction
            tilt = basis.T @ (aligned - run.direction_world)
            tilt_cov = basis.T @ (direction_cov + run.direction_cov) @ basis + direction_floor
            d2 = mahalanobis2(offset, cross) + mahalanobis2(tilt, tilt_cov)
            if d2 < best_d2:
                best, best_d2 = run, d2
        return best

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
        _, run.cross_covariance = cross_offset(samples_world, covariances, centroid, run.basis())
        run.extend(samples_world)
        self.runs.append(run)
        return run

    # ------------------------------------------------------------ planes

    def match_plane(
        self, normal_world: np.ndarray, distance_m: float, covariance: np.ndarray, drift: Any
    ) -> PlaneTrack | None:
        """The panel nearest a plane observation in (normal angle, distance), inside the gate.

        ``covariance`` is (2, 2) over (normal angle, distance).
        """
        best, best_d2 = None, self._gate(2)
        for plane in self.planes:
            if plane.retired:
                continue
            cos = float(np.clip(normal_world @ plane.normal_world, -1.0, 1.0))
            if cos < 0.0:  # same plane seen from its other side
                cos, distance = -cos, -distance_m
            else:
                distance = distance_m
            residual = np.array([np.arccos(cos), distance - plane.distance_m])
            d2 = mahalanobis2(residual, covariance + plane.covariance + drift(plane))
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
        """The validation count check, run every K keyframes: drop unconfirmed, rarely seen tracks."""
        every = self.config.confirm_check_every
        if frame % every:
            return

        def keep(track: Track) -> bool:
            stale = frame - track.first_frame >= every and track.count < self.config.confirm_count
            return track.confirmed or not stale

        for kind, tracks in self.points.items():
            kept = [t for t in tracks if keep(t)]
            self.dropped += len(tracks) - len(kept)
            self.points[kind] = kept
        kept_runs = [r for r in self.runs if keep(r)]
        kept_planes = [p for p in self.planes if keep(p)]
        self.dropped += len(self.runs) - len(kept_runs) + len(self.planes) - len(kept_planes)
        self.runs, self.planes = kept_runs, kept_planes

    def is_loop_closure(self, track: Track, frame: int) -> bool:
        """An association to a confirmed landmark unseen for ``loop_gap_keyframes`` closes a loop."""
        return track.confirmed and frame - track.last_frame >= self.config.loop_gap_keyframes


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
            expand(clique + [vertex], candidates & adjacent[vertex], excluded & adjacent[vertex])
            candidates.remove(vertex)
            excluded.add(vertex)

    expand([], set(range(count)), set())
    return sorted(best)
