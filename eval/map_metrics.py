"""Map accuracy: an estimated :class:`LandmarkMap` against a ground-truth one.

Matching is one-to-one per class by Hungarian assignment (``scipy.optimize.
linear_sum_assignment``) on a cost that is infinite outside a gate
(:class:`eval.config.EvaluationConfig` ``map_gate_m`` per class, ``map_angle_gate_rad``):

- point landmarks (valve, elbow, tee, pipe_end, hole, defect): Euclidean distance;
- pipe runs: the mean distance of the estimated run's two ends to the ground-truth run's
  axis line plus the gate times the part of the shorter run that does not overlap the other
  along the true axis; gated also on the angle between the axes and on an overlap of at
  least :data:`MIN_RUN_OVERLAP` of the shorter run;
- net panels: the distance of the ground-truth panel's centre (or, without an extent, its
  plane point nearest the origin) from the estimated plane plus the angle between the normals
  in radians, gated on both (normals oriented alike: ``(n, d)`` and ``(-n, -d)`` are one
  plane).

Per class: precision, recall, F1 (matched = true positive), error statistics of the matched
pairs, and map consistency: ``duplicates`` counts unmatched estimated landmarks that fall
inside the gate of a ground-truth landmark already matched (the same object mapped twice);
``nees_mean`` is the mean normalised estimation error squared ``e^T P^-1 e`` of matched
landmarks that carry a covariance (3 for a consistent 3-D estimate); ``sigma_median_m`` is the
median ``sqrt(trace P)`` and ``observations_mean`` the mean observation count, the spread
and support of the re-observations as far as the map records them.

Pipe-run length errors are computed only for pairs whose four ends (both runs, both ends)
are real ends (not ``cut``): a cut end's position along the axis is only a lower bound.

:func:`seed000_table` lays the numbers out with the columns of tables 5 and 6 of the stereo
pipe/valve paper (seed 000) so they compare with its published values.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import replace
from typing import Any

import numpy as np
from scipy.optimize import linear_sum_assignment

from eval.config import EvaluationConfig
from eval.detection_metrics import prf_from_counts
from eval.metrics import ErrorStats
from frontends.observations import PipeEnd, PointKind
from landmarks.export import panel_anchor, sigma_m
from landmarks.types import LandmarkMap, MapPoint, NetPanel, PipeRun

MIN_RUN_OVERLAP = 0.5  # fraction of the shorter run; collinear neighbours only touch
_STAT_KEYS = ("rmse", "mean", "median", "std", "min", "max")
# Costs outside the gate; finite, because linear_sum_assignment rejects infeasible rows.
_BLOCKED = 1e12


def error_stats(values: Iterable[float]) -> dict[str, float | int | None]:
    """evo-style statistics (:class:`eval.metrics.ErrorStats` without sse) of errors; the
    values are None when there are no errors."""
    array = np.asarray(list(values), dtype=float)
    if array.size == 0:
        return {"count": 0, **dict.fromkeys(_STAT_KEYS)}
    stats = ErrorStats.of(array).to_json()
    return {"count": stats["count"], **{key: stats[key] for key in _STAT_KEYS}}


def prf(tp: int, n_est: int, n_gt: int) -> dict[str, float | int]:
    """Precision, recall and F1 from a match count and the sizes of both sides."""
    return prf_from_counts(tp, n_est - tp, n_gt - tp)


def gated_assignment(cost: np.ndarray, gated: np.ndarray) -> list[tuple[int, int]]:
    """Minimum-cost one-to-one pairs (row, col) among the cells where ``gated`` is True."""
    if cost.size == 0 or not gated.any():
        return []
    rows, cols = linear_sum_assignment(np.where(gated, cost, _BLOCKED))
    return [(int(r), int(c)) for r, c in zip(rows, cols, strict=True) if gated[r, c]]


def _duplicates(gated: np.ndarray, pairs: list[tuple[int, int]]) -> int:
    matched_est = {r for r, _ in pairs}
    matched_gt = sorted({c for _, c in pairs})
    unmatched = [r for r in range(gated.shape[0]) if r not in matched_est]
    if not unmatched or not matched_gt:
        return 0
    return int(gated[np.ix_(unmatched, matched_gt)].any(axis=1).sum())


def _angle_deg(a: np.ndarray, b: np.ndarray, oriented: bool = True) -> float:
    """Angle between two vectors; between two lines (sign-free) when not ``oriented``."""
    cosine = float(np.dot(a, b) / max(np.linalg.norm(a) * np.linalg.norm(b), 1e-12))
    if not oriented:
        cosine = abs(cosine)
    return float(np.degrees(np.arccos(np.clip(cosine, -1.0, 1.0))))


def _consistency(
    est: Sequence[MapPoint], errors: Sequence[np.ndarray], pairs: list[tuple[int, int]]
) -> dict[str, Any]:
    """NEES of matched landmarks with a covariance, sigma and observation counts of all."""
    nees = [
        float(err @ np.linalg.solve(est[r].covariance, err))
        for (r, _), err in zip(pairs, errors, strict=True)
        if est[r].covariance is not None
    ]
    sigmas = [sigma_m(e.covariance) for e in est if e.covariance is not None]
    return {
        "nees_mean": float(np.mean(nees)) if nees else None,
        "sigma_median_m": float(np.median(sigmas)) if sigmas else None,
        "observations_mean": float(np.mean([e.observations for e in est])) if est else None,
    }


def _point_class(est: list[MapPoint], gt: list[MapPoint], gate_m: float) -> dict[str, Any]:
    p_est = np.array([p.p_world for p in est]).reshape(-1, 3)
    p_gt = np.array([p.p_world for p in gt]).reshape(-1, 3)
    distance = np.linalg.norm(p_est[:, None, :] - p_gt[None, :, :], axis=2)
    gated = distance <= gate_m
    pairs = gated_assignment(distance, gated)
    errors = [p_est[r] - p_gt[c] for r, c in pairs]
    result: dict[str, Any] = {
        "n_est": len(est),
        "n_gt": len(gt),
        **prf(len(pairs), len(est), len(gt)),
        "gate_m": gate_m,
    }
    stats = error_stats(np.linalg.norm(errors, axis=1) if errors else [])
    stats.pop("count")  # the same as tp
    result.update({f"position_{name}_m": value for name, value in stats.items()})
    result["duplicates"] = _duplicates(gated, pairs)
    result.update(_consistency(est, errors, pairs))
    result["pairs"] = [[est[r].id, gt[c].id] for r, c in pairs]
    return result


def _matched_attributes(
    est: list[MapPoint], gt: list[MapPoint], pairs_ids: list[list[str]], key: str
) -> list[tuple[Any, Any]]:
    """(estimated, ground-truth) values of attribute ``key`` for matched pairs having it on both."""
    by_id_est = {p.id: p.attributes for p in est}
    by_id_gt = {p.id: p.attributes for p in gt}
    return [
        (by_id_est[e][key], by_id_gt[g][key])
        for e, g in pairs_ids
        if key in by_id_est[e] and key in by_id_gt[g]
    ]


def _valve_attributes(est: list[MapPoint], gt: list[MapPoint], pairs_ids) -> dict[str, Any]:
    typed = _matched_attributes(est, gt, pairs_ids, "valve_type")
    # A valve axis is a line through the valve body: its sign carries no meaning.
    axis_errors = [
        _angle_deg(np.asarray(a, dtype=float), np.asarray(b, dtype=float), oriented=False)
        for a, b in _matched_attributes(est, gt, pairs_ids, "axis_world")
    ]
    return {
        "type_accuracy": float(np.mean([a == b for a, b in typed])) if typed else None,
        "type_compared": len(typed),
        "axis_err_deg": error_stats(axis_errors),
    }


def _hole_attributes(est: list[MapPoint], gt: list[MapPoint], pairs_ids) -> dict[str, Any]:
    sizes = _matched_attributes(est, gt, pairs_ids, "diameter_m")
    return {"size_err_m": error_stats(abs(float(a) - float(b)) for a, b in sizes)}


def _run_geometry(est: PipeRun, gt: PipeRun) -> tuple[float, float, float]:
    """(mean end-to-line distance m, axis angle rad, overlap fraction) of ``est`` against
    ``gt``; the overlap is along the true axis, as a fraction of the shorter of the two."""
    origin, axis = np.asarray(gt.p0_world, float), gt.direction_world
    ends = np.array([est.p0_world, est.p1_world], dtype=float) - origin
    along = ends @ axis
    lateral = np.linalg.norm(ends - along[:, None] * axis, axis=1)
    overlap = min(along.max(), gt.length_m) - max(along.min(), 0.0)
    shorter = max(min(along.max() - along.min(), gt.length_m), 1e-9)
    angle = np.radians(_angle_deg(est.direction_world, axis, oriented=False))
    return float(lateral.mean()), float(angle), float(overlap / shorter)


def _both_real(run: PipeRun) -> bool:
    return run.end0 != PipeEnd.CUT and run.end1 != PipeEnd.CUT


def pipe_metrics(
    est: list[PipeRun], gt: list[PipeRun], gate_m: float, angle_gate_rad: float
) -> dict[str, Any]:
    """Match pipe runs and measure direction, lateral offset, length and diameter errors."""
    shape = (len(est), len(gt))
    lateral, angle, overlap = (np.zeros(shape) for _ in range(3))
    for i, e in enumerate(est):
        for j, g in enumerate(gt):
            lateral[i, j], angle[i, j], overlap[i, j] = _run_geometry(e, g)
    gated = (lateral <= gate_m) & (angle <= angle_gate_rad) & (overlap >= MIN_RUN_OVERLAP)
    # Collinear neighbours (runs joined at a valve or tee) are all near the line: prefer the
    # run that overlaps most.
    pairs = gated_assignment(lateral + gate_m * (1.0 - np.clip(overlap, 0.0, 1.0)), gated)
    length_pairs = [(r, c) for r, c in pairs if _both_real(est[r]) and _both_real(gt[c])]
    return {
        "n_est": len(est),
        "n_gt": len(gt),
        **prf(len(pairs), len(est), len(gt)),
        "gate_m": gate_m,
        "angle_gate_deg": float(np.degrees(angle_gate_rad)),
        "direction_err_deg": error_stats(np.degrees([angle[r, c] for r, c in pairs])),
        "lateral_err_m": error_stats([lateral[r, c] for r, c in pairs]),
        "length_err_m": error_stats(
            [abs(est[r].length_m - gt[c].length_m) for r, c in length_pairs]
        ),
        "length_note": "length errors only for matched runs whose four ends are real (not cut)",
        "diameter_err_m": error_stats(
            [abs(est[r].diameter_m - gt[c].diameter_m) for r, c in pairs]
        ),
        "coverage": _coverage(est, gt, gated),
        "duplicates": _duplicates(gated, pairs),
        "observations_mean": float(np.mean([r.observations for r in est])) if est else None,
        "pairs": [[est[r].id, gt[c].id] for r, c in pairs],
    }


def _coverage(est: list[PipeRun], gt: list[PipeRun], gated: np.ndarray) -> float | None:
    """Fraction of the ground-truth pipe length covered by gated estimated runs."""
    total = sum(g.length_m for g in gt)
    if total <= 0.0:
        return None
    covered = 0.0
    for j, g in enumerate(gt):
        axis, origin = g.direction_world, np.asarray(g.p0_world, float)
        intervals = sorted(
            tuple(np.clip(np.sort(np.array([e.p0_world, e.p1_world]) @ axis - origin @ axis),
                          0.0, g.length_m))
            for i, e in enumerate(est)
            if gated[i, j]
        )
        end = 0.0
        for start, stop in intervals:  # union of the intervals along the axis
            covered += max(0.0, stop - max(start, end))
            end = max(end, stop)
    return float(covered / total)


def _oriented(panel: NetPanel, reference: np.ndarray) -> tuple[np.ndarray, float]:
    # (n, d) and (-n, -d) are the same plane: flip to face the reference normal.
    normal = np.asarray(panel.normal_world, float)
    norm = np.linalg.norm(normal)
    normal, distance = normal / norm, panel.distance_m / norm
    return (normal, distance) if normal @ reference >= 0 else (-normal, -distance)


def panel_metrics(
    est: list[NetPanel], gt: list[NetPanel], gate_m: float, angle_gate_rad: float
) -> dict[str, Any]:
    """Match net panels and measure normal (deg) and offset at the true panel (m) errors."""
    shape = (len(est), len(gt))
    offset, angle = np.zeros(shape), np.zeros(shape)
    for j, g in enumerate(gt):
        n_gt, _ = _oriented(g, np.asarray(g.normal_world, float))
        anchor = panel_anchor(g)
        for i, e in enumerate(est):
            n_est, d_est = _oriented(e, n_gt)
            # Measured at the true panel, so the offset does not depend on the map origin.
            offset[i, j] = abs(float(n_est @ anchor) - d_est)
            angle[i, j] = np.radians(_angle_deg(n_est, n_gt))
    gated = (offset <= gate_m) & (angle <= angle_gate_rad)
    pairs = gated_assignment(offset + angle, gated)
    return {
        "n_est": len(est),
        "n_gt": len(gt),
        **prf(len(pairs), len(est), len(gt)),
        "gate_m": gate_m,
        "normal_err_deg": error_stats(np.degrees([angle[r, c] for r, c in pairs])),
        "distance_err_m": error_stats([offset[r, c] for r, c in pairs]),
        "duplicates": _duplicates(gated, pairs),
        "pairs": [[est[r].id, gt[c].id] for r, c in pairs],
    }


def transform_map(
    landmark_map: LandmarkMap, ref_T_est: np.ndarray, scale: float = 1.0
) -> LandmarkMap:
    """The map expressed in another frame: ``p_ref = scale * R p_est + t`` (the alignment of
    :class:`eval.align.Alignment`), with covariances, valve axes and panel planes carried along.
    """
    rotation, translation = np.asarray(ref_T_est, float)[:3, :3], np.asarray(ref_T_est)[:3, 3]

    def point(p: np.ndarray) -> np.ndarray:
        return scale * rotation @ np.asarray(p, float) + translation

    def cov(c: np.ndarray | None) -> np.ndarray | None:
        return None if c is None else scale**2 * rotation @ c @ rotation.T

    points = []
    for p in landmark_map.points:
        attributes = dict(p.attributes)
        if "axis_world" in attributes:
            attributes["axis_world"] = (rotation @ np.asarray(attributes["axis_world"])).tolist()
        points.append(replace(p, p_world=point(p.p_world), covariance=cov(p.covariance),
                              attributes=attributes))
    runs = [
        replace(r, p0_world=point(r.p0_world), p1_world=point(r.p1_world),
                covariance0=cov(r.covariance0), covariance1=cov(r.covariance1),
                diameter_m=scale * r.diameter_m)
        for r in landmark_map.pipe_runs
    ]
    planes = []
    for plane in landmark_map.planes:
        normal = rotation @ np.asarray(plane.normal_world, float)
        # n.p = d maps to n'.p' = scale * d + n'.t for p' = scale R p + t, n' = R n.
        planes.append(replace(
            plane, normal_world=normal,
            distance_m=scale * plane.distance_m + float(normal @ translation),
            center_world=None if plane.center_world is None else point(plane.center_world),
            size_m=None if plane.size_m is None else tuple(scale * v for v in plane.size_m),
        ))
    return LandmarkMap(points=points, pipe_runs=runs, planes=planes)


def evaluate_map(
    estimate: LandmarkMap, ground_truth: LandmarkMap, config: EvaluationConfig | None = None
) -> dict[str, Any]:
    """All map metrics: ``map.<class>``, ``pipes``, ``panels`` and the seed-000 table rows."""
    config = config or EvaluationConfig()
    kinds = [k for k in PointKind if estimate.points_of(k) or ground_truth.points_of(k)]
    per_class: dict[str, Any] = {}
    for kind in kinds:
        if kind.value not in config.map_gate_m:
            raise ValueError(f"evaluation.map_gate_m: no gate for class {kind.value!r}")
        est, gt = estimate.points_of(kind), ground_truth.points_of(kind)
        per_class[kind.value] = _point_class(est, gt, config.map_gate_m[kind.value])
        if kind == PointKind.VALVE:
            per_class[kind.value].update(_valve_attributes(est, gt, per_class[kind.value]["pairs"]))
        if kind == PointKind.HOLE:
            per_class[kind.value].update(_hole_attributes(est, gt, per_class[kind.value]["pairs"]))
    result: dict[str, Any] = {"map": per_class}
    if estimate.pipe_runs or ground_truth.pipe_runs:
        result["pipes"] = pipe_metrics(
            estimate.pipe_runs, ground_truth.pipe_runs,
            config.map_gate_m["pipe_run"], config.map_angle_gate_rad,
        )
    if estimate.planes or ground_truth.planes:
        result["panels"] = panel_metrics(
            estimate.planes, ground_truth.planes, config.map_gate_m["panel"],
            config.map_angle_gate_rad,
        )
    result["seed000_table"] = seed000_table(result)
    return result


SEED000_COLUMNS = ("Info.", "ΔC_Point (cm)", "ΔV_Magnitude (cm)", "ΔV_Direction (°)")


def _cm(value: float | None) -> float | None:
    return None if value is None else 100.0 * value


def seed000_table(result: dict[str, Any]) -> list[dict[str, Any]]:
    """Rows Pipe / Elbow / Conn. / Valve with seed 000's columns (mean errors; None = '-').

    As in the paper: pipe vectors compare in magnitude (length) and direction, elbows and
    connections (tees) by their point, valves by their point and vector direction.
    """
    per_class, pipes = result.get("map", {}), result.get("pipes", {})

    def point_mean(kind: str) -> float | None:
        return _cm(per_class.get(kind, {}).get("position_mean_m"))

    return [
        dict(zip(SEED000_COLUMNS, row, strict=True))
        for row in (
            ("Pipe", None, _cm(pipes.get("length_err_m", {}).get("mean")),
             pipes.get("direction_err_deg", {}).get("mean")),
            ("Elbow", point_mean("elbow"), None, None),
            ("Conn.", point_mean("tee"), None, None),
            ("Valve", point_mean("valve"), None,
             per_class.get("valve", {}).get("axis_err_deg", {}).get("mean")),
        )
    ]


def format_table(rows: list[dict[str, Any]], digits: int = 2) -> str:
    """A plain-text table of rows sharing keys (None printed as '-', as the paper does)."""
    if not rows:
        return ""
    columns = list(rows[0])
    cells = [list(columns), *[[_cell(row[c], digits) for c in columns] for row in rows]]
    widths = [max(len(line[i]) for line in cells) for i in range(len(columns))]
    return "\n".join(
        "  ".join(value.ljust(width) for value, width in zip(line, widths, strict=True))
        for line in cells
    )


def _cell(value: Any, digits: int) -> str:
    if value is None:
        return "-"
    return f"{value:.{digits}f}" if isinstance(value, float) else str(value)
