"""Readable tables of trajectory metrics, and the GT / DR / SLAM comparison of a run folder.

``compare_run`` evaluates the run's dead reckoning and SLAM trajectories against its ground
truth with the same settings, so the SLAM/DR ratio of each error says what SLAM gained
(below 1: SLAM is better).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from eval.config import EvaluationConfig
from eval.metrics import TrajectoryMetrics, evaluate
from eval.trajectory import NS_PER_S, Trajectory, read_trajectory

# File names of a run folder (DESIGN.md, "Outputs of a run").
RUN_TRAJECTORY_FILES = {
    "gt": "trajectory_gt.tum",
    "dr": "trajectory_dr.tum",
    "slam": "trajectory_slam.tum",
}


@dataclass(frozen=True)
class Row:
    """One table row: a label, how to read the value and its format; error rows have a
    ``key`` (their name in the SLAM/DR ratios)."""

    label: str
    value: Callable[[TrajectoryMetrics], Any]
    fmt: str = "{:.4f}"
    key: str | None = None


def alignment_text(metrics: TrajectoryMetrics) -> str:
    """How an estimate was aligned, for tables: method, poses used and Sim(3) scale."""
    alignment = metrics.alignment
    if alignment.method == "none":
        return "none"
    scale = f" (scale {alignment.scale:.4f})" if alignment.method == "sim3" else ""
    return f"{alignment.method}{scale} on {alignment.n_used} poses"


def _drift(name: str) -> Callable[[TrajectoryMetrics], float | None]:
    return lambda m: None if m.drift is None else getattr(m.drift, name)


ROWS: tuple[Row, ...] = (
    Row("poses", lambda m: m.est_poses, "{:d}"),
    Row("matched", lambda m: m.matched, "{:d}"),
    Row("alignment", alignment_text, "{}"),
    Row("distance [m]", lambda m: m.distance_m, "{:.2f}"),
    Row("ATE rmse [m]", lambda m: m.ate.rmse, key="ate_rmse"),
    Row("ATE mean [m]", lambda m: m.ate.mean, key="ate_mean"),
    Row("ATE median [m]", lambda m: m.ate.median, key="ate_median"),
    Row("ATE std [m]", lambda m: m.ate.std, key="ate_std"),
    Row("ATE min [m]", lambda m: m.ate.min, key="ate_min"),
    Row("ATE max [m]", lambda m: m.ate.max, key="ate_max"),
    Row("ATE rotation rmse [deg]", lambda m: m.ate_rotation_deg.rmse, key="ate_rotation_rmse_deg"),
    Row("RPE delta", lambda m: f"{m.rpe.delta} {m.rpe.delta_unit} ({m.rpe.pairs} pairs)", "{}"),
    Row("RPE rmse [m]", lambda m: m.rpe.translation.rmse, key="rpe_rmse"),
    Row("RPE mean [m]", lambda m: m.rpe.translation.mean, key="rpe_mean"),
    Row("RPE max [m]", lambda m: m.rpe.translation.max, key="rpe_max"),
    Row("RPE rotation rmse [deg]", lambda m: m.rpe.rotation_deg.rmse, key="rpe_rotation_rmse_deg"),
    Row("drift [%]", _drift("translation_percent"), key="drift_percent"),
    Row("drift [deg/100 m]", _drift("rotation_deg_per_100m"), key="drift_deg_per_100m"),
    Row("final error [m]", lambda m: m.final_error_m, key="final_error_m"),
    Row(
        "final error [% of distance]",
        lambda m: m.final_error_percent_of_distance,
        key="final_error_percent_of_distance",
    ),
)


def _cell(row: Row, metrics: TrajectoryMetrics) -> str:
    value = row.value(metrics)
    return "-" if value is None else row.fmt.format(value)


def format_table(header: list[str], rows: list[list[str]]) -> str:
    """Left-aligned first column, right-aligned others, padded to the widest cell."""
    table = [header, *rows]
    widths = [max(len(line[i]) for line in table) for i in range(len(header))]
    lines = []
    for line in table:
        cells = [line[0].ljust(widths[0])]
        cells += [cell.rjust(width) for cell, width in zip(line[1:], widths[1:], strict=True)]
        lines.append("  ".join(cells).rstrip())
    lines.insert(1, "-" * len(lines[0]))
    return "\n".join(lines)


def metrics_table(metrics: TrajectoryMetrics, title: str = "estimate") -> str:
    """The metrics of one estimate as a two-column table."""
    return format_table(["metric", title], [[row.label, _cell(row, metrics)] for row in ROWS])


def _ratio(slam: float | None, dr: float | None) -> float | None:
    if slam is None or dr is None or dr == 0.0:
        return None
    return slam / dr


@dataclass(frozen=True)
class RunComparison:
    """DR and SLAM trajectories of one run, each against the run's ground truth."""

    run_dir: Path
    gt: Trajectory
    dr: TrajectoryMetrics
    slam: TrajectoryMetrics

    def ratios(self) -> dict[str, float | None]:
        """SLAM / DR of every error row (None when DR's error is zero or undefined)."""
        return {
            row.key: _ratio(row.value(self.slam), row.value(self.dr)) for row in ROWS if row.key
        }

    def to_json(self) -> dict[str, Any]:
        """One JSON object: the ground truth's extent, both metric sets and the ratios."""
        stamps_ns = self.gt.stamps_ns
        return {
            "run_dir": str(self.run_dir),
            "gt": {
                "poses": len(self.gt),
                "distance_m": self.gt.path_length_m(),
                "duration_s": int(stamps_ns.max() - stamps_ns.min()) / NS_PER_S,
            },
            "dr": self.dr.to_json(),
            "slam": self.slam.to_json(),
            "slam_over_dr": self.ratios(),
        }

    def to_text(self) -> str:
        """GT / DR / SLAM side by side with the SLAM/DR ratio of each error."""
        ratios = self.ratios()
        gt_cells = {"poses": str(len(self.gt)), "distance [m]": f"{self.gt.path_length_m():.2f}"}
        rows = []
        for row in ROWS:
            ratio = ratios.get(row.key) if row.key else None
            ratio_cell = "" if not row.key else "-" if ratio is None else f"{ratio:.3f}"
            dr_cell, slam_cell = _cell(row, self.dr), _cell(row, self.slam)
            rows.append([row.label, gt_cells.get(row.label, ""), dr_cell, slam_cell, ratio_cell])
        return format_table(["metric", "GT", "DR", "SLAM", "SLAM/DR"], rows)


def read_run_trajectories(run_dir: str | Path) -> dict[str, Trajectory]:
    """The GT, DR and SLAM trajectories of a run folder; FileNotFoundError names a missing
    file."""
    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise FileNotFoundError(f"{run_dir}: run folder not found")
    trajectories = {}
    for name, filename in RUN_TRAJECTORY_FILES.items():
        path = run_dir / filename
        if not path.is_file():
            raise FileNotFoundError(
                f"{path}: missing {filename} (a run folder needs "
                f"{', '.join(RUN_TRAJECTORY_FILES.values())})"
            )
        trajectories[name] = read_trajectory(path, "tum")
    return trajectories


def compare_run(run_dir: str | Path, config: EvaluationConfig | None = None) -> RunComparison:
    """Evaluate the DR and SLAM trajectories of ``run_dir`` against its ground truth."""
    trajectories = read_run_trajectories(run_dir)
    gt = trajectories["gt"]
    return RunComparison(
        run_dir=Path(run_dir),
        gt=gt,
        dr=evaluate(gt, trajectories["dr"], config),
        slam=evaluate(gt, trajectories["slam"], config),
    )
