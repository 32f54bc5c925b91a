"""The global map from the estimate: point landmarks, the pipe network and net panels.

The backend supplies, for every confirmed track, its estimate (and marginal covariance)
through :class:`MapEstimate`; this module turns tracks + estimates into a
:class:`~landmarks.types.LandmarkMap` (``map.json``): runs with diameters whose ends name
their node points, valves with type votes and an averaged axis, holes with size and panel,
panels with their extent, each with its observation count and covariance.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np

from frontends.observations import PipeEnd, PointKind
from landmarks.association import Associator, PlaneTrack, PointTrack, RunTrack, Track
from landmarks.types import LandmarkMap, MapPoint, NetPanel, PipeRun

_END_OF_KIND = {
    PointKind.ELBOW: PipeEnd.ELBOW,
    PointKind.TEE: PipeEnd.TEE,
    PointKind.VALVE: PipeEnd.VALVE,
    PointKind.PIPE_END: PipeEnd.END,
}


class MapEstimate(Protocol):
    """What the map needs from the backend's estimate."""

    def point(self, track: PointTrack) -> tuple[np.ndarray, np.ndarray | None]:
        """World position and marginal covariance of a point landmark."""

    def run(self, track: RunTrack) -> tuple[np.ndarray, np.ndarray]:
        """``world_T_line`` (4, 4) of a run and every observed axis sample in the world (M, 3)."""

    def plane(self, track: PlaneTrack) -> tuple[np.ndarray, float, np.ndarray | None]:
        """Unit normal, distance and (3, 3) tangent-space marginal covariance of a panel."""


def point_id(track: PointTrack) -> str:
    """The map id of a point track."""
    return f"{track.kind}-{track.id}"


def _point(track: PointTrack, estimate: MapEstimate) -> MapPoint:
    p_world, covariance = estimate.point(track)
    attributes: dict[str, object] = {}
    if track.type_votes:
        attributes["valve_type"] = track.type_votes.most_common(1)[0][0]
        attributes["type_votes"] = dict(track.type_votes)
    if np.linalg.norm(track.axis_sum) > 0.0:
        attributes["axis_world"] = (track.axis_sum / np.linalg.norm(track.axis_sum)).tolist()
    if track.sizes_m:
        attributes["diameter_m"] = float(np.median(track.sizes_m))
    if track.panel is not None:
        attributes["panel"] = f"panel-{track.panel}"
    if track.kind == PointKind.DEFECT and track.subtype is not None:
        attributes["defect_type"] = track.subtype
    return MapPoint(
        point_id(track), track.kind, p_world, covariance, track.observations, attributes
    )


def _run(
    track: RunTrack, estimate: MapEstimate, nodes: dict[int, tuple[PointTrack, MapPoint]]
) -> PipeRun:
    world_T_line, samples_world = estimate.run(track)
    origin, axis = world_T_line[:3, 3], world_T_line[:3, 2]
    s = (samples_world - origin) @ axis
    ends: list[tuple[float, PipeEnd, str | None, np.ndarray | None]] = [
        (float(s.min()), PipeEnd.CUT, None, None),
        (float(s.max()), PipeEnd.CUT, None, None),
    ]
    attached = sorted(
        ((float((nodes[i][1].p_world - origin) @ axis), i) for i in track.nodes if i in nodes),
    )
    if len(attached) == 1:
        s_node, node = attached[0]
        side = 0 if abs(s_node - ends[0][0]) <= abs(s_node - ends[1][0]) else 1
        attached_sides = [(side, s_node, node)]
    else:
        attached_sides = [(0, *attached[0]), (1, *attached[-1])] if attached else []
    for side, s_node, node in attached_sides:
        node_track, node_point = nodes[node]
        ends[side] = (s_node, _END_OF_KIND[node_track.kind], node_point.id, node_point.covariance)
    (s0, end0, node0, cov0), (s1, end1, node1, cov1) = ends
    return PipeRun(
        id=f"run-{track.id}",
        p0_world=origin + s0 * axis,
        p1_world=origin + s1 * axis,
        diameter_m=float(np.median(track.diameters_m)) if track.diameters_m else 0.0,
        end0=end0,
        end1=end1,
        node0=node0,
        node1=node1,
        observations=track.observations,
        covariance0=cov0,
        covariance1=cov1,
    )


def _plane(track: PlaneTrack, estimate: MapEstimate) -> NetPanel:
    normal, distance, covariance = estimate.plane(track)
    center = size = None
    if track.points_world:
        points = np.asarray(track.points_world)
        # Project the seen centres onto the plane and take their extent in an in-plane basis.
        points = points - np.outer(points @ normal - distance, normal)
        center = points.mean(axis=0)
        helper = np.array([0.0, 0.0, 1.0]) if abs(normal[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
        u = np.cross(normal, helper)
        u /= np.linalg.norm(u)
        in_plane = (points - center) @ np.column_stack([u, np.cross(normal, u)])
        size = tuple(float(v) for v in in_plane.max(axis=0) - in_plane.min(axis=0))
    return NetPanel(
        f"panel-{track.id}", normal, distance, covariance, track.observations, center, size
    )


def _mapped(track: Track) -> bool:
    return track.confirmed and not track.retired


def build_map(associator: Associator, estimate: MapEstimate) -> LandmarkMap:
    """The global map of every confirmed track, from the current estimate."""
    point_tracks = [t for ts in associator.points.values() for t in ts if _mapped(t)]
    points = {t.id: (t, _point(t, estimate)) for t in point_tracks}
    runs = [_run(r, estimate, points) for r in associator.runs if _mapped(r)]
    planes = [_plane(p, estimate) for p in associator.planes if _mapped(p)]
    return LandmarkMap(points=[p for _, p in points.values()], pipe_runs=runs, planes=planes)
