"""``report.html``: one self-contained page per run (plots embedded as base64 PNG).

Inputs are the run folder's files (DESIGN.md, "Outputs of a run"): ``trajectory_gt.tum``
(optional), ``trajectory_dr.tum``, ``trajectory_slam.tum``, ``map.json``, ``metrics.json``
(its ``runtime`` object, see below), ``config.yaml`` (its ``evaluation`` section sets
association and alignment).
The ground-truth map is passed explicitly: it is not part of a run folder.

Sections: trajectory errors of DR and SLAM against ground truth with the alignment used,
the trajectories from above over the map, position error against time and distance, the
per-class map tables (with seed 000's table layout), the estimated map over the ground
truth, runtime per stage. A section whose inputs are missing says so instead.

Trajectory errors are taken after the configured alignment (stated in the page). The map is
compared with the ground-truth map as estimated, like the pipeline's ``metrics.json``: the
backend starts in the ground truth's frame, so a frame offset is a real map error. Only the
top view, drawn in the ground truth's frame, moves the estimated map with the aligned SLAM
trajectory when no ground-truth map is given.

``metrics.json`` ``runtime``: entries ending in ``_s`` (or objects with ``total_s``) are wall
seconds of a stage and are plotted; every entry is listed.
"""

from __future__ import annotations

import base64
import html
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from eval.config import EvaluationConfig
from eval.map_metrics import SEED000_COLUMNS, evaluate_map, transform_map
from eval.metrics import TrajectoryMetrics, ate_errors, evaluate
from eval.plots import (
    figure_png,
    plot_errors,
    plot_map_over_truth,
    plot_runtime,
    plot_top_view,
)
from eval.summary import RUN_TRAJECTORY_FILES, alignment_text
from eval.sync import associate
from eval.trajectory import NS_PER_S, Trajectory, read_trajectory
from landmarks.types import LandmarkMap
from slam.runfolder import atomic_write_text

REPORT_FILE = "report.html"
_ESTIMATES = ("dr", "slam")
_NAMES = {"gt": "GT", "dr": "DR", "slam": "SLAM"}


@dataclass
class RunData:
    """What a report is made of, loaded from a run folder (or built by the caller)."""

    run_dir: Path
    trajectories: dict[str, Trajectory]
    estimate_map: LandmarkMap | None = None
    ground_truth_map: LandmarkMap | None = None
    metrics: dict[str, Any] = field(default_factory=dict)
    config: EvaluationConfig = field(default_factory=EvaluationConfig)


def load_run(
    run_dir: str | Path,
    ground_truth_map: str | Path | LandmarkMap | None = None,
    config: EvaluationConfig | None = None,
) -> RunData:
    """Read a run folder's files (absent ones stay empty); ``config`` defaults to the run's
    ``config.yaml`` evaluation section."""
    from slam.config import load_config

    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise FileNotFoundError(f"{run_dir}: run folder not found")
    trajectories = {
        name: read_trajectory(run_dir / filename, "tum")
        for name, filename in RUN_TRAJECTORY_FILES.items()
        if (run_dir / filename).is_file()
    }
    if config is None:
        config_path = run_dir / "config.yaml"
        config = load_config(config_path if config_path.is_file() else None).evaluation
    metrics_path = run_dir / "metrics.json"
    if isinstance(ground_truth_map, str | Path):
        ground_truth_map = LandmarkMap.load(ground_truth_map)
    return RunData(
        run_dir=run_dir,
        trajectories=trajectories,
        estimate_map=LandmarkMap.load(run_dir / "map.json")
        if (run_dir / "map.json").is_file() else None,
        ground_truth_map=ground_truth_map,
        metrics=json.loads(metrics_path.read_text()) if metrics_path.is_file() else {},
        config=config,
    )


def _fmt(value: Any, digits: int = 3) -> str:
    if value is None:
        return "-"
    if isinstance(value, bool | str):
        return str(value)
    if isinstance(value, int | np.integer):
        return str(int(value))
    return f"{float(value):.{digits}f}"


def _table(header: list[str], rows: list[list[Any]]) -> str:
    head = "".join(f"<th>{html.escape(h)}</th>" for h in header)
    body = "".join(
        "<tr>" + "".join(f"<td>{html.escape(_fmt(cell))}</td>" for cell in row) + "</tr>"
        for row in rows
    )
    return f"<table><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>"


def _image(figure, alt: str) -> str:
    data = base64.b64encode(figure_png(figure)).decode("ascii")
    return f'<img alt="{html.escape(alt)}" src="data:image/png;base64,{data}">'


@dataclass
class _Evaluated:
    metrics: TrajectoryMetrics
    aligned: Trajectory  # the whole estimate in the ground truth's frame
    errors: tuple[np.ndarray, np.ndarray, np.ndarray]  # time s, distance m, error m


def _evaluate_trajectories(data: RunData) -> tuple[dict[str, _Evaluated], list[str]]:
    gt = data.trajectories.get("gt")
    results, problems = {}, []
    if gt is None:
        return results, ["no trajectory_gt.tum: no trajectory errors"]
    travelled = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(gt.positions, axis=0),
                                                                axis=1))])
    for name in _ESTIMATES:
        est = data.trajectories.get(name)
        if est is None:
            problems.append(f"no {RUN_TRAJECTORY_FILES[name]}")
            continue
        try:
            metrics = evaluate(gt, est, data.config)
            # evaluate() keeps its pairs to itself: the same association again, for the
            # per-pose errors of the plots.
            pairs = associate(gt, est, data.config.max_diff_s, data.config.offset_s)
        except ValueError as error:  # no stamps in common, degenerate alignment: say so
            problems.append(f"{_NAMES[name]}: {error}")
            continue
        ref = gt.subset(pairs.ref_indices)
        errors = ate_errors(ref, metrics.alignment.apply(est.subset(pairs.est_indices)))
        time_s = (ref.stamps_ns - gt.stamps_ns[0]) / NS_PER_S
        results[name] = _Evaluated(metrics, metrics.alignment.apply(est),
                                   (time_s, travelled[pairs.ref_indices], errors))
    return results, problems


_TRAJECTORY_ROWS = (
    ("matched poses", lambda m: m.matched),
    ("alignment", alignment_text),
    ("ATE rmse [m]", lambda m: m.ate.rmse),
    ("ATE mean [m]", lambda m: m.ate.mean),
    ("ATE median [m]", lambda m: m.ate.median),
    ("ATE max [m]", lambda m: m.ate.max),
    ("rotation error rmse [deg]", lambda m: m.ate_rotation_deg.rmse),
    ("RPE translation rmse [m]", lambda m: m.rpe.translation.rmse),
    ("RPE rotation rmse [deg]", lambda m: m.rpe.rotation_deg.rmse),
    ("final error [% of distance]", lambda m: m.final_error_percent_of_distance),
    ("KITTI drift [%]", lambda m: None if m.drift is None else m.drift.translation_percent),
)


def _trajectory_table(data: RunData, evaluated: dict[str, _Evaluated]) -> str:
    names = list(evaluated)
    with_ratio = names == ["dr", "slam"]
    header = ["metric", *(_NAMES[n] for n in names), *(["SLAM/DR"] if with_ratio else [])]
    rows = []
    for label, value_of in _TRAJECTORY_ROWS:
        values = [value_of(evaluated[n].metrics) for n in names]
        if with_ratio:  # below 1: SLAM is better
            numeric = all(isinstance(v, float) for v in values) and values[0] != 0.0
            values.append(values[1] / values[0] if numeric else None)
        rows.append([label, *values])
    gt = data.trajectories["gt"]
    return (f"<p>Ground truth: {len(gt)} poses, {gt.path_length_m():.2f} m travelled. "
            f"Association: nearest stamp within {data.config.max_diff_s} s, offset "
            f"{data.config.offset_s} s. Errors are taken after the alignment named below, "
            "fitted per estimate on its matched positions.</p>" + _table(header, rows))


def _top_view(data: RunData, evaluated: dict[str, _Evaluated]) -> str:
    """Estimates aligned to the ground truth over the true map (or the estimated map moved
    with the SLAM alignment); without ground truth, everything as estimated."""
    if not evaluated:
        title = "trajectories from above, as estimated"
        figure = plot_top_view(data.trajectories, data.estimate_map, title)
        return _image(figure, title)
    shown = {"gt": data.trajectories["gt"], **{n: e.aligned for n, e in evaluated.items()}}
    title = "trajectories from above, estimates aligned to the ground truth"
    if data.ground_truth_map is not None:
        figure = plot_top_view(shown, data.ground_truth_map, title, map_is_truth=True)
    elif "slam" in evaluated and data.estimate_map is not None:
        alignment = evaluated["slam"].metrics.alignment
        moved = transform_map(data.estimate_map, alignment.rigid, alignment.scale)
        figure = plot_top_view(shown, moved, title)
    else:
        figure = plot_top_view(shown, None, title)
    return _image(figure, title)


def _trajectory_section(data: RunData, evaluated: dict[str, _Evaluated], problems) -> str:
    parts = ["<h2>Trajectories</h2>"]
    parts += [f'<p class="note">{html.escape(p)}</p>' for p in problems]
    if evaluated:
        parts.append(_trajectory_table(data, evaluated))
    if data.trajectories:
        parts.append(_top_view(data, evaluated))
    if evaluated:
        parts.append(_image(plot_errors({n: e.errors for n, e in evaluated.items()}),
                            "position error against time and distance"))
    return "\n".join(parts)


def _point_tables(per_class: dict[str, Any]) -> list[str]:
    parts = ["<h3>Point landmarks per class</h3>", _table(
        ["class", "est", "true", "TP", "FP", "FN", "precision", "recall", "F1",
         "position rmse [m]", "position max [m]", "duplicates", "NEES mean", "obs. mean"],
        [[kind, r["n_est"], r["n_gt"], r["tp"], r["fp"], r["fn"], r["precision"], r["recall"],
          r["f1"], r["position_rmse_m"], r["position_max_m"], r["duplicates"], r["nees_mean"],
          r["observations_mean"]] for kind, r in per_class.items()],
    )]
    valve, hole = per_class.get("valve"), per_class.get("hole")
    if valve is not None:
        axis = valve["axis_err_deg"]
        parts.append(_table(
            ["valves", "type accuracy", "typed pairs", "axis error mean [deg]",
             "axis error max [deg]"],
            [["", valve["type_accuracy"], valve["type_compared"], axis["mean"], axis["max"]]],
        ))
    if hole is not None:
        size = hole["size_err_m"]
        parts.append(_table(["holes", "size error mean [m]", "size error max [m]"],
                            [["", size["mean"], size["max"]]]))
    return parts


def _pipe_table(pipes: dict[str, Any]) -> list[str]:
    return ["<h3>Pipe runs</h3>", _table(
        ["est", "true", "TP", "FP", "FN", "F1", "direction mean [deg]", "lateral rmse [m]",
         "length error mean [m]", "length pairs", "diameter error mean [m]", "coverage",
         "duplicates"],
        [[pipes["n_est"], pipes["n_gt"], pipes["tp"], pipes["fp"], pipes["fn"], pipes["f1"],
          pipes["direction_err_deg"]["mean"], pipes["lateral_err_m"]["rmse"],
          pipes["length_err_m"]["mean"], pipes["length_err_m"]["count"],
          pipes["diameter_err_m"]["mean"], pipes["coverage"], pipes["duplicates"]]],
    ), f'<p class="note">{html.escape(pipes["length_note"])}</p>']


def _panel_table(panels: dict[str, Any]) -> list[str]:
    return ["<h3>Net panels</h3>", _table(
        ["est", "true", "TP", "FP", "FN", "F1", "normal error mean [deg]",
         "offset error mean [m]", "duplicates"],
        [[panels["n_est"], panels["n_gt"], panels["tp"], panels["fp"], panels["fn"],
          panels["f1"], panels["normal_err_deg"]["mean"], panels["distance_err_m"]["mean"],
          panels["duplicates"]]],
    )]


def _map_section(data: RunData) -> str:
    parts = ["<h2>Map</h2>"]
    estimate = data.estimate_map
    if estimate is None:
        return parts[0] + '<p class="note">no map.json in the run folder</p>'
    counts = [["points", len(estimate.points)], ["pipe runs", len(estimate.pipe_runs)],
              ["net panels", len(estimate.planes)]]
    parts.append(_table(["estimated landmarks", "count"], counts))
    if data.ground_truth_map is None:
        parts.append('<p class="note">no ground-truth map given: no map accuracy</p>')
        return "\n".join(parts)
    # Compare in the same gauge as metrics.json: the run records the alignment it applied.
    alignment = data.metrics.get("map_alignment")
    if alignment:
        estimate = transform_map(estimate, np.asarray(alignment["ref_T_est"]), alignment["scale"])
        parts.append("<p>The estimated map is compared with the ground truth after the "
                     f"alignment recorded in metrics.json (map_alignment, from "
                     f"{html.escape(str(alignment['from']))}), as metrics.json does.</p>")
    else:
        parts.append("<p>The estimated map is compared with the ground truth in the frame it "
                     "was estimated in, without alignment: a frame offset counts as map "
                     "error.</p>")
    result = evaluate_map(estimate, data.ground_truth_map, data.config)
    parts += _point_tables(result["map"])
    if "pipes" in result:
        parts += _pipe_table(result["pipes"])
    if "panels" in result:
        parts += _panel_table(result["panels"])
    parts.append("<h3>As tables 5 and 6 of the stereo pipe/valve paper (seed 000)</h3>")
    parts.append(_table(list(SEED000_COLUMNS),
                        [[row[c] for c in SEED000_COLUMNS] for row in result["seed000_table"]]))
    title = "estimated map (filled) over the ground truth (hollow)"
    parts.append(_image(plot_map_over_truth(estimate, data.ground_truth_map, title), title))
    return "\n".join(parts)


def _runtime_seconds(runtime: dict[str, Any]) -> dict[str, float]:
    """The stage wall times among the runtime entries (``*_s`` numbers, ``total_s`` objects)."""
    seconds = {}
    for key, value in runtime.items():
        if isinstance(value, dict):
            value, key = value.get("total_s"), f"{key}_s"
        if key.endswith("_s") and value is not None:
            if not isinstance(value, int | float):
                raise ValueError(f"metrics.json runtime.{key}: expected seconds, got {value!r}")
            seconds[key.removesuffix("_s")] = float(value)
    return seconds


def _runtime_section(data: RunData) -> str:
    runtime = data.metrics.get("runtime")
    if not runtime:
        return '<h2>Runtime</h2><p class="note">no runtime in metrics.json</p>'
    parts = ["<h2>Runtime</h2>", _table(["entry", "value"], [
        [key, value.get("total_s") if isinstance(value, dict) else value]
        for key, value in runtime.items()
    ])]
    seconds = _runtime_seconds(runtime)
    if seconds:
        parts.append(_image(plot_runtime(seconds), "wall time per stage"))
    return "\n".join(parts)


_STYLE = """
body { font-family: sans-serif; margin: 2em auto; max-width: 1100px; color: #222; }
table { border-collapse: collapse; margin: 0.6em 0 1.2em; font-size: 0.9em; }
th, td { border: 1px solid #bbb; padding: 3px 8px; text-align: right; }
th:first-child, td:first-child { text-align: left; }
th { background: #eee; }
img { max-width: 100%; display: block; margin: 0.5em 0 1.5em; }
.note { color: #775; font-style: italic; }
"""


def render_run(data: RunData) -> str:
    """The report page of loaded run data."""
    evaluated, problems = _evaluate_trajectories(data)
    files = sorted(p.name for p in data.run_dir.iterdir()) if data.run_dir.is_dir() else []
    title = f"infraslam report: {data.run_dir.name}"
    return "\n".join([
        "<!DOCTYPE html>",
        '<html lang="en"><head><meta charset="utf-8">',
        f"<title>{html.escape(title)}</title><style>{_STYLE}</style></head><body>",
        f"<h1>{html.escape(title)}</h1>",
        f"<p>Run folder <code>{html.escape(str(data.run_dir))}</code>: "
        f"{html.escape(', '.join(files))}</p>",
        _trajectory_section(data, evaluated, problems),
        _map_section(data),
        _runtime_section(data),
        "</body></html>",
    ]) + "\n"


def render_report(
    run_dir: str | Path,
    ground_truth_map: str | Path | LandmarkMap | None = None,
    config: EvaluationConfig | None = None,
) -> str:
    """The self-contained HTML report of a run folder."""
    return render_run(load_run(run_dir, ground_truth_map, config))


def write_report(
    run_dir: str | Path,
    ground_truth_map: str | Path | LandmarkMap | None = None,
    config: EvaluationConfig | None = None,
) -> Path:
    """Render the report and write it atomically to ``run_dir/report.html``."""
    return atomic_write_text(Path(run_dir) / REPORT_FILE,
                             render_report(run_dir, ground_truth_map, config))
