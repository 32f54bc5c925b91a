"""The backend: odometry, absolute measurements and landmark observations in; an optimised
trajectory and a global map out.

:class:`Backend` is the library object (the CLI only wraps it). Feed it in time order:
``add_odometry``, ``add_absolute`` and ``add_observation``; ask ``trajectory()`` and ``map()``
at any time; ``finish()`` runs the batch refinement. Per keyframe it:

1. makes the keyframe from DR (``slam.keyframes``) and adds the DR ``BetweenFactorPose3`` and
   the absolute factors (depth, roll/pitch, position fixes) near its stamp;
2. attaches every observation DR now covers to its nearest keyframe, through the
   interpolated DR delta (covariance inflated by the part of the interval it spans);
3. associates each observation in the world frame (``landmarks.association``): a candidate
   until confirmed, a graph factor once confirmed, a pending loop closure (PCM) when it
   re-observes a landmark unseen for long;
4. updates iSAM2 (a run's pipe observations from one keyframe enter as one factor), then
   removes the observations whose residual shows a wrong association.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import cache
from typing import Any

import gtsam
import numpy as np

from eval.trajectory import Trajectory
from frontends.observations import (
    AbsoluteMeasurement,
    AttitudeMeasurement,
    DepthMeasurement,
    LandmarkObservation,
    Odometry,
    PipeEnd,
    PipeObservation,
    PlaneObservation,
    PointKind,
    PointObservation,
    PositionFix,
)
from landmarks.association import (
    Associator,
    PlaneTrack,
    PointTrack,
    RunTrack,
    Track,
    axis_fit,
    chi2_gate,
    consistent_subset,
    extent_on,
    lines_d2,
)
from landmarks.map import build_map, point_id
from landmarks.types import LandmarkMap
from slam import factors
from slam.backend_config import BackendConfig
from slam.graph import FactorRecord, L, N, PartsChi2, R, SlamGraph, X, symbol_chr
from slam.keyframes import Keyframe, KeyframeEdge, Keyframer, compose_covariance

_NODE_KIND = {
    PipeEnd.ELBOW: PointKind.ELBOW,
    PipeEnd.TEE: PointKind.TEE,
    PipeEnd.VALVE: PointKind.VALVE,
    PipeEnd.END: PointKind.PIPE_END,
}
# Weak prior on a landmark whose every measurement was undone, so the graph stays solvable.
_RETIRED_SIGMA = 100.0


def _psd(matrix: np.ndarray) -> np.ndarray:
    """The nearest positive semi-definite matrix (negative eigenvalues clipped)."""
    values, vectors = np.linalg.eigh(0.5 * (matrix + matrix.T))
    return (vectors * np.clip(values, 0.0, None)) @ vectors.T


def _point_jacobian(rotation: np.ndarray, p_local: np.ndarray) -> np.ndarray:
    """d(T p)/d(xi) = R [-[p]x, I], (3, 6) for a point (3,) or (N, 3, 6) for points (N, 3),
    for a right perturbation of ``T`` with rotation ``rotation``."""
    skew = factors.skew(p_local)
    jacobian = np.empty((*skew.shape[:-1], 6))
    np.matmul(rotation, skew, out=jacobian[..., :3])
    jacobian[..., :3] *= -1.0
    jacobian[..., 3:] = rotation
    return jacobian


@dataclass
class _Item:
    """One observation attached to a keyframe, in that keyframe's body frame."""

    frame: int
    observation: LandmarkObservation
    p_kf: np.ndarray  # (3,) a point, (N, 3) pipe samples, or the sensor origin for a plane
    cov_kf: np.ndarray  # (3, 3) or (N, 3, 3)
    plane_kf: gtsam.OrientedPlane3 | None = None
    plane_cov: np.ndarray | None = None
    world_R_sensor: np.ndarray = field(default_factory=lambda: np.eye(3))


@dataclass
class _LoopCandidate:
    track: Track
    item: _Item
    frame: int
    offset: np.ndarray  # implied correction of the vehicle position, world
    covariance: np.ndarray


@dataclass
class BackendResult:
    """What ``finish()`` returns: the final estimate and how it was reached."""

    trajectory: Trajectory
    dr_trajectory: Trajectory
    map: LandmarkMap
    isam2_cost: float
    batch_cost: float
    update_ms: list[float]
    backend_s: float
    stats: dict[str, int]
    backend_cpu_s: float  # process CPU time inside the backend (backend_s is wall time)


class Backend:
    """Incremental landmark SLAM over keyframes (iSAM2), batch-refined at the end."""

    def __init__(
        self,
        config: BackendConfig,
        base_T: Callable[[str], np.ndarray],
        world_T_body0: np.ndarray | None = None,
    ) -> None:
        """``base_T(frame_id)`` gives ``base_T_sensor``; ``world_T_body0`` anchors the first
        keyframe (identity by default, e.g. the first DR pose)."""
        self.config = config
        self._base_T = base_T
        self._extrinsics: dict[str, np.ndarray] = {}
        self.world_T_body0 = np.eye(4) if world_T_body0 is None else np.asarray(world_T_body0)
        self.graph = SlamGraph(config.solver)
        self.associator = Associator(config.association)
        self.keyframer: Keyframer | None = None
        self._observations: list[LandmarkObservation] = []
        self._forced: dict[int, Track] = {}  # id(observation) -> track it is forced onto
        self._absolute: dict[type, AbsoluteMeasurement] = {}
        self._absolute_done: dict[type, int] = {}  # measurement type -> last keyframe given one
        self._pose_cov: dict[int, np.ndarray] = {}
        # track id -> (keyframe, pose covariance) of its last sighting
        self._last_pose_cov: dict[int, tuple[int, np.ndarray]] = {}
        # track id -> (frame, pose covariance gained since the track was last seen); an entry
        # lives until the track is seen again, which changes what it is relative to.
        self._relative_cache: dict[int, tuple[int, np.ndarray]] = {}
        self._run_factors: dict[int, list[FactorRecord]] = {}  # run id -> its pipe factors
        # (run id, keyframe, to be checked) -> the run and its observations from that keyframe,
        # waiting for the next update to enter the graph as one factor
        self._pipe_queue: dict[tuple[int, int, bool], tuple[RunTrack, list[_Item]]] = {}
        self._loops: list[_LoopCandidate] = []
        self._touched: set[int] = set()
        self._final: gtsam.Values | None = None
        self._costs = (float("nan"), float("nan"))
        self._busy_s = 0.0
        self._busy_cpu_s = 0.0
        self.stats = {
            "keyframes": 0,
            "observations": 0,
            "factors_landmark": 0,
            "undone": 0,
            "loop_closures_accepted": 0,
            "loop_closures_rejected": 0,
            "unattached": 0,
            "pipes_unmatched": 0,
            "runs_merged": 0,
        }

    def base_T(self, frame_id: str) -> np.ndarray:
        """``base_T_sensor`` of a frame (cached: extrinsics do not change during a run)."""
        if frame_id not in self._extrinsics:
            self._extrinsics[frame_id] = np.asarray(self._base_T(frame_id), dtype=float)
        return self._extrinsics[frame_id]

    # ------------------------------------------------------------ feeding

    def add_odometry(self, odometry: Odometry) -> None:
        """One DR increment; makes (and optimises) a keyframe when a threshold is crossed."""
        start, start_cpu = time.perf_counter(), time.process_time()
        if self.keyframer is None:
            self.keyframer = Keyframer(self.config.keyframes, self.world_T_body0, odometry.start_ns)
            sigmas = np.asarray(self.config.dead_reckoning.initial_sigmas)
            self.graph.add_value(X(0), gtsam.Pose3(self.world_T_body0))
            self.graph.add(factors.pose_prior(X(0), self.world_T_body0, sigmas))
            self._pose_cov[0] = np.diag(sigmas**2)
            self._add_absolute_factors(self.keyframer.last)
        edge = self.keyframer.add(odometry)
        if edge is not None:
            self._new_keyframe(edge)
        self._busy_s += time.perf_counter() - start
        self._busy_cpu_s += time.process_time() - start_cpu

    def add_absolute(self, measurement: AbsoluteMeasurement) -> None:
        """Depth, roll/pitch or a position fix; attached to the keyframe nearest in time."""
        self._absolute[type(measurement)] = measurement
        if self.keyframer is not None:
            self._add_absolute_factors(self.keyframer.last)

    def add_observation(
        self, observation: LandmarkObservation, landmark: str | None = None
    ) -> None:
        """A landmark observation in its sensor frame; processed once DR covers its stamp.

        ``landmark`` forces the association onto a map landmark id (e.g. an operator's
        correction); the residual check still undoes it if the data disagree.
        """
        self._observations.append(observation)
        if landmark is not None:
            self._forced[id(observation)] = self._track_by_map_id(landmark)

    # ------------------------------------------------------------ keyframes

    def _new_keyframe(self, edge: KeyframeEdge) -> None:
        index = edge.current.index
        prior = self.graph.value(X(edge.previous.index))
        self.graph.add_value(X(index), prior.compose(gtsam.Pose3(edge.previous_T_current)))
        self.graph.add(
            factors.odometry_factor(
                X(edge.previous.index), X(index), edge.previous_T_current, edge.covariance
            )
        )
        self._pose_cov[index] = compose_covariance(
            self._pose_covariance(edge.previous.index), edge.previous_T_current, edge.covariance
        )
        self._add_absolute_factors(edge.current)
        self._process_observations(edge.current.stamp_ns)
        self._finish_keyframe(index)

    def _finish_keyframe(self, index: int) -> None:
        self._review_loops(index)
        self._update()
        self.stats["keyframes"] += 1
        for record in self.graph.due_checks(
            self.config.association.residual_check_delay,
            self.config.association.residual_probability,
        ):
            self._undo(record)
        self._refresh_tracks(full=self.graph.updates % self.config.solver.marginals_every == 0)
        self.associator.prune(index)

    def _update(self) -> None:
        """One iSAM2 update, the queued pipe observations first handed to the graph."""
        for (_, frame, check), (run, items) in self._pipe_queue.items():
            assert run.key is not None
            world_R_line = self.graph.value(run.key).rotation().matrix()
            world_R_kf = self.graph.value(X(frame)).rotation().matrix()
            observations = [
                (
                    item.p_kf,
                    factors.whitening(
                        factors.line_frame_covariances(world_R_kf, world_R_line, item.cov_kf)
                    ),
                )
                for item in items
            ]
            factor = factors.pipe_factor(X(frame), run.key, observations, self.config.factors)
            parts = _pipe_parts(observations, X(frame), run.key)
            record = self.graph.add(factor, tag=(run, items), check=check, parts=parts)
            self._run_factors.setdefault(run.id, []).append(record)
        self._pipe_queue = {}
        self.graph.update()

    def _add_absolute_factors(self, keyframe: Keyframe) -> None:
        cfg = self.config.factors
        tolerance_ns = self.config.dead_reckoning.absolute_tolerance_s * 1e9
        key = X(keyframe.index)
        for kind, measurement in list(self._absolute.items()):
            if self._absolute_done.get(kind) == keyframe.index:
                continue
            if abs(measurement.stamp_ns - keyframe.stamp_ns) > tolerance_ns:
                continue
            if isinstance(measurement, DepthMeasurement) and cfg.use_depth:
                self.graph.add(
                    factors.depth_factor(key, measurement.z_world_m, measurement.sigma_m)
                )
            elif isinstance(measurement, AttitudeMeasurement) and cfg.use_attitude:
                self.graph.add(
                    factors.attitude_factor(
                        key, measurement.roll_rad, measurement.pitch_rad, measurement.sigma_rad
                    )
                )
            elif isinstance(measurement, PositionFix) and cfg.use_position_fixes:
                self.graph.add(
                    factors.position_factor(key, measurement.p_world, measurement.covariance)
                )
            else:
                continue
            self._absolute_done[kind] = keyframe.index

    def _pose_covariance(self, index: int) -> np.ndarray:
        key = X(index)
        if self.graph.isam.valueExists(key):
            return self.graph.marginal(key)
        return self._pose_cov[index]

    # ------------------------------------------------------------ observations

    def _process_observations(self, until_ns: int | None) -> None:
        assert self.keyframer is not None
        ready = [o for o in self._observations if until_ns is None or o.stamp_ns <= until_ns]
        if not ready:
            return
        self._observations = [
            o for o in self._observations if until_ns is not None and o.stamp_ns > until_ns
        ]
        attached: tuple | None = None
        for observation in sorted(ready, key=lambda o: o.stamp_ns):
            # A sensor frame gives several observations at one stamp: interpolate DR once.
            if attached is None or attached[0] != observation.stamp_ns:
                attached = (observation.stamp_ns, *self.keyframer.attach(observation.stamp_ns))
            _, keyframe, kf_T_body, delta_cov = attached
            item = self._attach(observation, keyframe.index, kf_T_body, delta_cov)
            self.stats["observations"] += 1
            forced = self._forced.pop(id(observation), None)
            if isinstance(observation, PointObservation):
                self._associate_point(item, forced)
            elif isinstance(observation, PipeObservation):
                self._associate_pipe(item, forced)
            else:
                self._associate_plane(item, forced)

    def _attach(
        self,
        observation: LandmarkObservation,
        frame: int,
        kf_T_body: np.ndarray,
        delta_cov: np.ndarray,
    ) -> _Item:
        body_T_sensor = self.base_T(observation.frame_id)
        kf_T_sensor = kf_T_body @ body_T_sensor
        world_R_kf = self.graph.value(X(frame)).rotation().matrix()
        world_R_sensor = world_R_kf @ kf_T_sensor[:3, :3]
        if isinstance(observation, PlaneObservation):
            plane_sensor = factors.plane(observation.normal, observation.distance_m)
            plane_kf = plane_sensor.transform(gtsam.Pose3(np.linalg.inv(kf_T_sensor)))
            # DR delta inflation: its rotation tilts the normal, its translation shifts the offset.
            normal_kf = plane_kf.normal().point3()
            inflation = np.diag(
                [
                    delta_cov[0, 0] + delta_cov[1, 1],
                    delta_cov[1, 1] + delta_cov[2, 2],
                    normal_kf @ delta_cov[3:, 3:] @ normal_kf,
                ]
            )
            return _Item(
                frame,
                observation,
                kf_T_sensor[:3, 3],
                np.zeros((3, 3)),
                plane_kf,
                observation.covariance + inflation,
                world_R_sensor,
            )
        if isinstance(observation, PointObservation):
            points, covs = observation.p_sensor[None, :], observation.covariance[None]
        else:
            points, covs = _resample(
                observation.axis_sensor,
                observation.covariances,
                self.config.factors.max_pipe_samples,
            )
        p_body = points @ body_T_sensor[:3, :3].T + body_T_sensor[:3, 3]
        p_kf = p_body @ kf_T_body[:3, :3].T + kf_T_body[:3, 3]
        R_ks = kf_T_sensor[:3, :3]
        cov_kf = R_ks @ covs @ R_ks.T
        # The DR delta's uncertainty moves each point by d(T p)/d(xi).
        jac = _point_jacobian(kf_T_body[:3, :3], p_body)
        cov_kf += jac @ delta_cov @ jac.transpose(0, 2, 1)
        if isinstance(observation, PointObservation):
            return _Item(frame, observation, p_kf[0], cov_kf[0], world_R_sensor=world_R_sensor)
        return _Item(frame, observation, p_kf, cov_kf, world_R_sensor=world_R_sensor)

    def _world(
        self, item: _Item, p_kf: np.ndarray, cov_kf: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        pose = self.graph.value(X(item.frame))
        rotation = pose.rotation().matrix()
        return rotation @ p_kf + np.asarray(pose.translation()), rotation @ cov_kf @ rotation.T

    def _drift(self, item: _Item, p_kf: np.ndarray) -> Callable[[Track], np.ndarray]:
        """World covariance the vehicle accumulated since a track was last seen (at ``p_kf``)."""
        jac = _point_jacobian(self.graph.value(X(item.frame)).rotation().matrix(), p_kf)

        def drift(track: Track) -> np.ndarray:
            return jac @ self._relative_pose_cov(track, item.frame) @ jac.T

        return drift

    def _relative_pose_cov(self, track: Track, frame: int) -> np.ndarray:
        """Pose covariance gained between the track's last sighting and ``frame`` (cached)."""
        cached = self._relative_cache.get(track.id)
        if cached is not None and cached[0] == frame:
            return cached[1]
        now = self._pose_covariance(frame)
        then = self._last_pose_cov.get(track.id)
        if then is None:
            relative = now
        elif then[0] == frame:  # seen in this very keyframe: no drift since
            relative = np.zeros((6, 6))
        else:
            relative = _psd(now - then[1])
        self._relative_cache[track.id] = (frame, relative)
        return relative

    def _seen(self, track: Track, item: _Item) -> None:
        track.seen(item.frame)
        self._last_pose_cov[track.id] = (item.frame, self._pose_covariance(item.frame))
        self._relative_cache.pop(track.id, None)
        self._touched.add(track.id)

    def _route(self, track: Track, item: _Item, offset: np.ndarray | None, cov: np.ndarray) -> None:
        """Confirmed: add the factor (or hold it as a loop closure); candidate: buffer it."""
        if track.confirmed:
            if offset is not None and self.associator.is_loop_closure(track, item.frame):
                self._loops.append(_LoopCandidate(track, item, item.frame, offset, cov))
                return
            self._seen(track, item)
            self._add_factor(track, item)
            return
        self._seen(track, item)
        track.pending.append(item)
        # A long-unconfirmed candidate keeps only its latest observations.
        del track.pending[: -self.config.association.max_pending]
        if isinstance(track, RunTrack):
            self._refit_run(track)
        if track.count >= self.config.association.confirm_count and self._determined(track):
            self._promote(track)

    def _refit_run(self, run: RunTrack) -> None:
        """A candidate run's line from all its buffered observations (current poses)."""
        samples, covs = [], []
        for pending in run.pending:
            pose = self.graph.value(X(pending.frame))
            world_R_kf = pose.rotation().matrix()
            samples.append(pending.p_kf @ world_R_kf.T + np.asarray(pose.translation()))
            covs.append(world_R_kf @ pending.cov_kf @ world_R_kf.T)
        samples_all = np.vstack(samples)
        run.point_world, run.direction_world, run.direction_cov = axis_fit(
            samples_all, np.vstack(covs)
        )
        s_all = (samples_all - run.point_world) @ run.direction_world
        run.s_min, run.s_max = float(s_all.min()), float(s_all.max())

    def _determined(self, track: Track) -> bool:
        """Whether a candidate's geometry is known well enough to enter the graph.

        A run's factors whiten its samples across the axis as estimated when they are made, so
        a run whose tilt is still unknown (a sonar sees no elevation) must wait for a view that
        fixes it (stereo, or another vantage point).
        """
        if not isinstance(track, RunTrack):
            return True
        sigma = float(np.sqrt(np.linalg.eigvalsh(track.direction_cov).max()))
        return sigma <= self.config.association.run_confirm_direction_sigma_rad

    def _associate_point(self, item: _Item, forced: Track | None) -> None:
        observation = item.observation
        assert isinstance(observation, PointObservation)
        p_world, cov_world = self._world(item, item.p_kf, item.cov_kf)
        drift = self._drift(item, item.p_kf)
        subtype = _subtype(observation)
        track = forced or self.associator.match_point(
            observation.kind, p_world, cov_world, drift, item.frame, subtype
        )
        if track is None:
            track = self._new_point(item, p_world, cov_world)
        elif not track.confirmed:
            track.fuse(p_world, cov_world)
        assert isinstance(track, PointTrack)
        if forced is None:
            offset = track.p_world - p_world
            self._route(track, item, offset, cov_world + track.covariance + drift(track))
        else:
            self._seen(track, item)
            self._add_factor(track, item)

    def _new_point(self, item: _Item, p_world: np.ndarray, cov_world: np.ndarray) -> PointTrack:
        observation = item.observation
        assert isinstance(observation, PointObservation)
        track = self.associator.new_point(observation.kind, p_world, cov_world, item.frame)
        track.subtype = _subtype(observation)
        return track

    def _associate_pipe(self, item: _Item, forced: Track | None) -> None:
        pose = self.graph.value(X(item.frame))
        world_R_kf = pose.rotation().matrix()
        samples_world = item.p_kf @ world_R_kf.T + np.asarray(pose.translation())
        covs_world = world_R_kf @ item.cov_kf @ world_R_kf.T
        drift = self._drift(item, item.p_kf.mean(axis=0))
        observation = item.observation
        assert isinstance(observation, PipeObservation)
        run = forced or self.associator.match_run(
            samples_world, covs_world, drift, observation.ends
        )
        if run is None:
            if not self.associator.determined(covs_world):
                self.stats["pipes_unmatched"] += 1
                return
            run = self.associator.new_run(samples_world, covs_world, item.frame)
        assert isinstance(run, RunTrack)
        run.extend(samples_world)
        # Pipes correct the vehicle only across their axis: no PCM, gating alone decides.
        self._route(run, item, None, np.zeros((3, 3)))
        if run.confirmed:
            self._tie_ends(run, item, samples_world, covs_world)
            self._merge_duplicates(run)

    def _associate_plane(self, item: _Item, forced: Track | None) -> None:
        assert item.plane_kf is not None and item.plane_cov is not None
        pose = self.graph.value(X(item.frame))
        plane_world = item.plane_kf.transform(pose.inverse())
        normal, distance = factors.plane_parts(plane_world)
        cov2 = np.diag([0.5 * (item.plane_cov[0, 0] + item.plane_cov[1, 1]), item.plane_cov[2, 2]])

        def drift(track: Track) -> np.ndarray:
            relative = self._relative_pose_cov(track, item.frame)
            rot = np.trace(relative[:3, :3]) / 3.0
            return np.diag([rot, normal @ relative[3:, 3:] @ normal])

        # Where the plane was seen: the sensor's foot point on it.
        sensor_world = pose.transformFrom(item.p_kf)
        seen_world = sensor_world - (sensor_world @ normal - distance) * normal
        plane = forced or self.associator.match_plane(normal, seen_world, cov2, drift)
        if plane is None:
            plane = self.associator.new_plane(normal, distance, cov2, item.frame)
        assert isinstance(plane, PlaneTrack)
        plane.points_world.append(seen_world)
        self._route(plane, item, None, cov2)

    # ------------------------------------------------------------ graph edits

    def _promote(self, track: Track) -> None:
        """A confirmed candidate enters the graph with every buffered observation."""
        if isinstance(track, PointTrack):
            track.key = L(track.id)
            self.graph.add_value(track.key, np.asarray(track.p_world))
        elif isinstance(track, RunTrack):
            track.key = R(track.id)
            pose = factors.line_pose(track.point_world, track.direction_world)
            self.graph.add_value(track.key, pose)
            self.graph.add(factors.run_gauge_prior(track.key, pose, self.config.factors))
        else:
            assert isinstance(track, PlaneTrack)
            track.key = N(track.id)
            self.graph.add_value(track.key, factors.plane(track.normal_world, track.distance_m))
        pending, track.pending = track.pending, []
        for item in pending:
            self._add_factor(track, item)

    def _add_factor(self, track: Track, item: _Item) -> None:
        """A confirmed landmark's observation into the graph (a pipe's at the next update)."""
        cfg = self.config.factors
        pose_key = X(item.frame)
        assert track.key is not None
        track.observations += 1
        self.stats["factors_landmark"] += 1
        if isinstance(track, RunTrack):
            observation = item.observation
            assert isinstance(observation, PipeObservation)
            track.diameters_m.append(observation.diameter_m)
            self._queue_pipe(track, item, check=True)
            return
        if isinstance(track, PointTrack):
            factor = factors.point_factor(pose_key, track.key, item.p_kf, item.cov_kf, cfg)
            observation = item.observation
            assert isinstance(observation, PointObservation)
            track.add_attributes(observation.attributes, item.world_R_sensor)
            if track.kind == PointKind.HOLE and track.panel is None:
                self._tie_hole(track)
        else:
            assert item.plane_kf is not None and item.plane_cov is not None
            factor = factors.plane_factor(pose_key, track.key, item.plane_kf, item.plane_cov)
        self.graph.add(factor, tag=(track, [item]), check=True)

    def _queue_pipe(self, run: RunTrack, item: _Item, check: bool) -> None:
        """Hold a pipe observation for its run's factor from its keyframe (see ``_update``)."""
        self._pipe_queue.setdefault((run.id, item.frame, check), (run, []))[1].append(item)

    def _run_items(self, run_id: int) -> list[_Item]:
        """Every pipe observation of a run: in its factors and queued for the next update (an
        undo requeues the others of the factor it removed, and the map may be asked for
        before that update)."""
        items = [item for record in self._run_factors.get(run_id, []) for item in record.tag[1]]
        for (queued_id, _, _), (_, queued) in self._pipe_queue.items():
            if queued_id == run_id:
                items.extend(queued)
        return items

    def _tie_ends(
        self, run: RunTrack, item: _Item, samples_world: np.ndarray, covs_world: tuple
    ) -> None:
        """Tie the run to the point landmark at each real end of this observation."""
        observation = item.observation
        assert isinstance(observation, PipeObservation) and run.key is not None
        for side, end in enumerate(observation.ends):
            if end == PipeEnd.CUT or len(run.nodes) >= 2:
                continue
            index = 0 if side == 0 else -1
            node = self.associator.match_point(
                _NODE_KIND[end],
                samples_world[index],
                covs_world[index],
                self._drift(item, item.p_kf[index]),
            )
            if node is None or not node.confirmed or node.id in run.nodes:
                continue
            high = run.nearer_high_end(node.p_world)
            if int(high) in run.nodes.values():
                continue  # that end already has its node
            self._tie(run, node, high)

    def _tie(self, run: RunTrack, node: PointTrack, high: bool) -> None:
        """Put ``node`` on ``run``'s axis at its low or high end, which it closes."""
        run.nodes[node.id] = int(high)
        # Beyond a node lies another run (e.g. the next one of a straight line through it).
        if high:
            run.high_closed = True
        else:
            run.low_closed = True
        assert node.key is not None and run.key is not None
        factor = factors.node_on_line_factor(
            node.key, run.key, self.config.factors.node_on_line_sigma_m
        )
        run.ties.append(self.graph.add(factor))

    def _merge_duplicates(self, run: RunTrack) -> None:
        """Merge into the older run any confirmed run found to be the same line: both axes
        inside the chi-square gate of each other where their seen extents overlap.

        Two views of one pipe make two runs when the second cannot be associated when it
        comes (e.g. it reached past where the first was then believed to end); once the runs
        grow into each other, the younger one's factors move to the older one. Checked once
        a run is in iSAM2 and whenever it has grown by ``run_merge_overlap_m`` since.
        """
        cfg = self.config.association
        length = run.s_max - run.s_min
        if run.merge_checked_m and length < run.merge_checked_m + cfg.run_merge_overlap_m:
            return
        own = self._line_covariances(run)
        if own is None:
            return
        run.merge_checked_m = length
        gate = chi2_gate(cfg.gate_probability, 4)
        floors = (cfg.track_sigma_floor_m, cfg.run_direction_sigma_floor_rad)
        for other in self.associator.duplicate_candidates(run):
            theirs = self._line_covariances(other)
            if theirs is None:
                continue
            if lines_d2(run, other, (own, theirs), *floors) < gate:
                keep, gone = (run, other) if run.id < other.id else (other, run)
                self._absorb(keep, gone)
                if gone is run:
                    return

    def _line_covariances(self, run: RunTrack) -> tuple[np.ndarray, np.ndarray] | None:
        """World covariances of a run's axis point and of its direction (None while the run
        is not yet in iSAM2)."""
        assert run.key is not None
        if not self.graph.isam.valueExists(run.key):
            return None
        world_R_line = self.graph.value(run.key).rotation().matrix()
        marginal = self.graph.marginal(run.key)
        # Rotating the line by (a, b, c) about its own axes moves its z axis by (b, -a, 0).
        swap = np.array([[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 0.0]])
        direction = world_R_line @ swap @ marginal[:3, :3] @ swap.T @ world_R_line.T
        return world_R_line @ marginal[3:, 3:] @ world_R_line.T, direction

    def _absorb(self, keep: RunTrack, gone: RunTrack) -> None:
        """Move every factor of ``gone`` onto ``keep`` and retire ``gone``."""
        for record in self._run_factors.pop(gone.id, []):
            self.graph.remove(record)
            for item in record.tag[1]:
                self._add_factor(keep, item)
        for key in [key for key in self._pipe_queue if key[0] == gone.id]:
            for item in self._pipe_queue.pop(key)[1]:
                self._add_factor(keep, item)
        for record in gone.ties:
            self.graph.remove(record)
        low, high = extent_on(keep, gone)
        keep.s_min, keep.s_max = min(keep.s_min, low), max(keep.s_max, high)
        points = self.associator.points
        nodes = [t for kind in _NODE_KIND.values() for t in points[kind] if t.id in gone.nodes]
        for node in nodes:
            if node.id in keep.nodes or len(keep.nodes) >= 2 or not node.confirmed:
                continue
            high = keep.nearer_high_end(node.p_world)
            if int(high) not in keep.nodes.values():
                self._tie(keep, node, high)
        # Its gauge prior alone keeps the retired variable determined.
        gone.observations, gone.retired, gone.ties = 0, True, []
        self.stats["runs_merged"] += 1

    def _tie_hole(self, hole: PointTrack) -> None:
        """Tie a hole to the confirmed panel it lies on (chi-square on the plane distance)."""
        for plane in self.associator.planes:
            if not plane.confirmed:
                continue
            distance = float(plane.normal_world @ hole.p_world - plane.distance_m)
            variance = (
                plane.normal_world @ hole.covariance @ plane.normal_world + plane.covariance[1, 1]
            )
            if distance**2 / variance < chi2_gate(self.config.association.gate_probability, 1):
                hole.panel = plane.id
                self.graph.add(
                    factors.point_on_plane_factor(
                        hole.key, plane.key, self.config.factors.hole_on_plane_sigma_m
                    )
                )
                return

    def _undo(self, record: FactorRecord) -> None:
        """Remove the observations whose residual shows a wrong association (the others of a
        pipe factor go back into the graph in a factor of their own)."""
        track, items = record.tag
        self.graph.remove(record)
        wrong = [items[i] for i in record.failed]
        track.observations -= len(wrong)
        self.stats["undone"] += len(wrong)
        if isinstance(track, RunTrack):
            self._run_factors[track.id].remove(record)
            for i, item in enumerate(items):
                if i not in record.failed:
                    self._queue_pipe(track, item, check=False)
        if track.observations == 0:
            # Every measurement of it was wrong: keep the graph solvable, drop it from the map.
            track.retired = True
            self.graph.add(self._weak_anchor(track, items[0]))
        if isinstance(track, PointTrack):
            # The observation was of something else: it may start its own landmark.
            for item in wrong:
                p_world, cov_world = self._world(item, item.p_kf, item.cov_kf)
                reborn = self._new_point(item, p_world, cov_world)
                reborn.pending.append(item)

    def _weak_anchor(self, track: Track, item: _Item) -> gtsam.NonlinearFactor:
        """A factor holding a retired landmark where it is, with no information to speak of."""
        value = self.graph.value(track.key)
        if isinstance(track, PointTrack):
            noise = gtsam.noiseModel.Isotropic.Sigma(3, _RETIRED_SIGMA)
            return gtsam.PriorFactorPoint3(track.key, value, noise)
        if isinstance(track, RunTrack):
            noise = gtsam.noiseModel.Isotropic.Sigma(6, _RETIRED_SIGMA)
            return gtsam.PriorFactorPose3(track.key, value, noise)
        # GTSAM has no plane prior: a near-zero-information plane measurement from a keyframe.
        seen = value.transform(self.graph.value(X(item.frame)))
        return factors.plane_factor(X(item.frame), track.key, seen, np.eye(3) * _RETIRED_SIGMA**2)

    def _review_loops(self, frame: int) -> None:
        """Accept a pairwise-consistent set of loop closures once it has enough support."""
        if not self._loops:
            return
        cfg = self.config.association
        offsets = np.array([c.offset for c in self._loops])
        covs = np.array([c.covariance for c in self._loops])
        clique = [self._loops[i] for i in consistent_subset(offsets, covs, cfg.pcm_probability)]
        landmarks = {c.track.id for c in clique}
        frames = {c.frame for c in clique}
        if len(landmarks) >= cfg.pcm_min_landmarks or len(frames) >= cfg.pcm_min_frames:
            for candidate in clique:
                self._seen(candidate.track, candidate.item)
                self._add_factor(candidate.track, candidate.item)
            self.stats["loop_closures_accepted"] += len(clique)
            self.stats["loop_closures_rejected"] += len(self._loops) - len(clique)
            self._loops = []
            return
        expired = [c for c in self._loops if frame - c.frame >= cfg.pcm_window_keyframes]
        self.stats["loop_closures_rejected"] += len(expired)
        self._loops = [c for c in self._loops if frame - c.frame < cfg.pcm_window_keyframes]

    def _refresh_tracks(self, full: bool) -> None:
        """Copy the graph estimate into the tracks used for association."""
        tracks = self._all_tracks()
        if not full:
            tracks = [t for t in tracks if t.id in self._touched]
        self._touched = set()
        for track in tracks:
            if not track.confirmed or not self.graph.isam.valueExists(track.key):
                continue
            value = self.graph.value(track.key)
            if isinstance(track, PointTrack):
                track.p_world = np.asarray(value)
            elif isinstance(track, RunTrack):
                point, direction = np.asarray(value.translation()), value.rotation().matrix()[:, 2]
                # Keep the seen extent where it was: it is measured from the run's origin.
                shift = float((track.point_world - point) @ direction)
                track.s_min, track.s_max = track.s_min + shift, track.s_max + shift
                track.point_world, track.direction_world = point, direction
            else:
                track.normal_world, track.distance_m = factors.plane_parts(value)

    def _all_tracks(self) -> list[Track]:
        tracks: list[Track] = [t for ts in self.associator.points.values() for t in ts]
        return tracks + self.associator.runs + self.associator.planes

    def _track_by_map_id(self, landmark: str) -> Track:
        for track in self._all_tracks():
            if isinstance(track, PointTrack):
                map_id = point_id(track)
            elif isinstance(track, RunTrack):
                map_id = f"run-{track.id}"
            else:
                map_id = f"panel-{track.id}"
            if map_id == landmark and track.confirmed:
                return track
        raise ValueError(f"add_observation: no confirmed landmark {landmark!r} in the map")

    # ------------------------------------------------------------ results

    def _value(self, key: int) -> Any:
        if self._final is not None and self._final.exists(key):
            reader = {"x": "Pose3", "r": "Pose3", "l": "Point3", "n": "OrientedPlane3"}
            return getattr(self._final, f"at{reader[symbol_chr(key)]}")(key)
        return self.graph.value(key)

    def trajectory(self) -> Trajectory:
        """The current estimate of every keyframe pose."""
        if self.keyframer is None:
            return Trajectory(np.zeros(0, dtype=np.int64), np.zeros((0, 4, 4)))
        keyframes = self.keyframer.keyframes
        poses = np.array([self._value(X(kf.index)).matrix() for kf in keyframes])
        return Trajectory(np.array([kf.stamp_ns for kf in keyframes]), poses)

    def dr_trajectory(self) -> Trajectory:
        """Dead reckoning at the keyframe stamps."""
        if self.keyframer is None:
            return Trajectory(np.zeros(0, dtype=np.int64), np.zeros((0, 4, 4)))
        keyframes = self.keyframer.keyframes
        return Trajectory(
            np.array([kf.stamp_ns for kf in keyframes]),
            np.array([kf.world_T_body_dr for kf in keyframes]),
        )

    def map(self) -> LandmarkMap:
        """The global map from the current estimate."""
        return build_map(self.associator, _Estimate(self))

    def finish(self) -> BackendResult:
        """Process what is left, then refine with batch Levenberg-Marquardt."""
        start, start_cpu = time.perf_counter(), time.process_time()
        if self.keyframer is not None:
            self._process_observations(None)
            self._review_loops(self.keyframer.last.index)
            self._update()
            # The factors added last get their residual check too, after a few relinearisations.
            for _ in range(self.config.association.residual_check_delay):
                self.graph.relinearise()
            for record in self.graph.due_checks(0, self.config.association.residual_probability):
                self._undo(record)
            self._update()
            self.stats["unattached"] = len(self._observations)
            if self.config.solver.batch_refinement:
                self._final, *costs = self.graph.batch_refine(
                    self.config.solver.batch_max_iterations
                )
                self._costs = (costs[0], costs[1])
            else:
                cost = float(self.graph.active_graph().error(self.graph.estimate()))
                self._costs = (cost, cost)
        self._busy_s += time.perf_counter() - start
        self._busy_cpu_s += time.process_time() - start_cpu
        return BackendResult(
            trajectory=self.trajectory(),
            dr_trajectory=self.dr_trajectory(),
            map=self.map(),
            isam2_cost=self._costs[0],
            batch_cost=self._costs[1],
            update_ms=list(self.graph.update_ms),
            backend_s=self._busy_s,
            stats=dict(self.stats),
            backend_cpu_s=self._busy_cpu_s,
        )

    @property
    def busy_s(self) -> float:
        """Wall time spent inside the backend so far, seconds."""
        return self._busy_s


class _Estimate:
    """The backend's estimate as :class:`landmarks.map.MapEstimate` needs it."""

    def __init__(self, backend: Backend) -> None:
        self.backend = backend

    def _marginal(self, key: int) -> np.ndarray | None:
        try:
            return self.backend.graph.marginal(key)
        except RuntimeError:  # not yet in iSAM2 (queued for the next update)
            return None

    def point(self, track: PointTrack) -> tuple[np.ndarray, np.ndarray | None]:
        return np.asarray(self.backend._value(track.key)), self._marginal(track.key)

    def run(self, track: RunTrack) -> tuple[np.ndarray, np.ndarray]:
        samples = []
        for item in self.backend._run_items(track.id):
            world_T_kf = self.backend._value(X(item.frame)).matrix()
            samples.append(item.p_kf @ world_T_kf[:3, :3].T + world_T_kf[:3, 3])
        return self.backend._value(track.key).matrix(), np.vstack(samples)

    def plane(self, track: PlaneTrack) -> tuple[np.ndarray, float, np.ndarray | None]:
        normal, distance = factors.plane_parts(self.backend._value(track.key))
        return normal, distance, self._marginal(track.key)


def _pipe_parts(
    observations: list[tuple[np.ndarray, np.ndarray]], pose_key: int, run_key: int
) -> PartsChi2:
    """The per-observation check of a :func:`slam.factors.pipe_factor`."""

    def parts(values: gtsam.Values) -> list[tuple[float, int]]:
        return factors.pipe_chi2(observations, values.atPose3(pose_key), values.atPose3(run_key))

    return parts


def _subtype(observation: PointObservation) -> str | None:
    """The class subtype that must agree for two point observations to be one landmark."""
    value = observation.attributes.get("defect_type")
    return None if value is None else str(value)


def _resample(
    axis: np.ndarray, covs: np.ndarray, max_samples: int
) -> tuple[np.ndarray, np.ndarray]:
    """At most ``max_samples`` axis samples, evenly spread and keeping both ends."""
    if axis.shape[0] <= max_samples:
        return axis, covs
    keep = _spread(axis.shape[0], max_samples)
    return axis[keep], covs[keep]


@cache
def _spread(count: int, max_samples: int) -> np.ndarray:
    """Indices of ``max_samples`` of ``count`` samples, evenly spread, both ends kept."""
    return np.unique(np.round(np.linspace(0, count - 1, max_samples)).astype(int))
