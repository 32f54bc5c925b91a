"""Figures of a run (matplotlib, object API, no pyplot state and no display).

Each function returns a ``matplotlib.figure.Figure`` built without pyplot, so no backend is
chosen here; :func:`figure_png` renders one with the Agg canvas. Colours: landmark classes
from :data:`landmarks.export.CLASS_COLORS`, trajectories from
:data:`eval.recording.TRAJECTORY_COLORS`.
"""

from __future__ import annotations

import io
from collections.abc import Mapping

import numpy as np
from matplotlib.figure import Figure

from eval.recording import TRAJECTORY_COLORS
from eval.trajectory import Trajectory
from landmarks.export import CLASS_COLORS, panel_corners
from landmarks.types import LandmarkMap

_LABELS = {"gt": "ground truth", "dr": "dead reckoning", "slam": "SLAM"}


def figure_png(figure: Figure, dpi: int = 110) -> bytes:
    """The PNG bytes of a figure, rendered with the Agg canvas."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    FigureCanvasAgg(figure)
    buffer = io.BytesIO()
    figure.savefig(buffer, format="png", dpi=dpi)
    return buffer.getvalue()


def draw_map(axes, landmark_map: LandmarkMap, ground_truth: bool) -> None:
    """Draw a map from above (x east, y north): ground truth hollow and grey-lined, the
    estimate filled and coloured by class."""
    prefix = "true " if ground_truth else ""
    for run_index, run in enumerate(landmark_map.pipe_runs):
        xy = np.array([run.p0_world, run.p1_world])[:, :2]
        axes.plot(*xy.T, color="0.6" if ground_truth else CLASS_COLORS["pipe_run"],
                  lw=5 if ground_truth else 2, alpha=0.6 if ground_truth else 1.0, zorder=1,
                  solid_capstyle="round", label=f"{prefix}pipe run" if run_index == 0 else None)
    for panel_index, panel in enumerate(landmark_map.planes):
        corners = panel_corners(panel)
        if corners is None:
            continue
        ring = np.vstack([corners, corners[:1]])[:, :2]
        axes.plot(*ring.T, color=CLASS_COLORS["panel"], lw=1, ls="--" if ground_truth else "-",
                  label=f"{prefix}panel" if panel_index == 0 else None)
    for kind in sorted({str(p.kind) for p in landmark_map.points}):
        xy = np.array([p.p_world[:2] for p in landmark_map.points if str(p.kind) == kind])
        color = CLASS_COLORS[kind]
        axes.scatter(*xy.T, s=90 if ground_truth else 30, zorder=3,
                     facecolors="none" if ground_truth else [color], edgecolors=[color],
                     linewidths=1.5, label=f"{prefix}{kind}")


def _top_axes(figure: Figure, title: str):
    axes = figure.add_subplot(1, 1, 1)
    axes.set_aspect("equal", adjustable="datalim")
    axes.set_xlabel("x east [m]")
    axes.set_ylabel("y north [m]")
    axes.set_title(title)
    axes.grid(True, lw=0.3)
    return axes


def plot_top_view(
    trajectories: Mapping[str, Trajectory],
    landmark_map: LandmarkMap | None,
    title: str,
    map_is_truth: bool = False,
) -> Figure:
    """Trajectories from above over a map (pass the map in the trajectories' frame)."""
    figure = Figure(figsize=(8, 7), layout="constrained")
    axes = _top_axes(figure, title)
    if landmark_map is not None:
        draw_map(axes, landmark_map, ground_truth=map_is_truth)
    for name, trajectory in trajectories.items():
        axes.plot(*trajectory.positions[:, :2].T, lw=1.2, label=_LABELS.get(name, name),
                  color=TRAJECTORY_COLORS.get(name, "0.5"), zorder=2)
        axes.plot(*trajectory.positions[0, :2], marker="o", color="k", ms=4, zorder=4)
    axes.legend(loc="best", fontsize=8)
    return figure


def plot_map_over_truth(estimate: LandmarkMap, truth: LandmarkMap, title: str) -> Figure:
    """The estimated map (filled, coloured) drawn over the ground-truth map (hollow, grey)."""
    figure = Figure(figsize=(8, 7), layout="constrained")
    axes = _top_axes(figure, title)
    draw_map(axes, truth, ground_truth=True)
    draw_map(axes, estimate, ground_truth=False)
    axes.legend(loc="best", fontsize=8, ncol=2)
    return figure


def plot_errors(errors: Mapping[str, tuple[np.ndarray, np.ndarray, np.ndarray]]) -> Figure:
    """Position error against time [s] and against distance travelled [m], per estimate
    (``name -> (time_s, distance_m, error_m)``)."""
    figure = Figure(figsize=(9, 6), layout="constrained")
    by_time, by_distance = figure.subplots(2, 1)
    for name, (time_s, distance_m, error_m) in errors.items():
        style = {"lw": 1.0, "color": TRAJECTORY_COLORS.get(name, "0.5"),
                 "label": _LABELS.get(name, name)}
        by_time.plot(time_s, error_m, **style)
        by_distance.plot(distance_m, error_m, **style)
    for axes, xlabel in ((by_time, "time since start [s]"),
                         (by_distance, "distance travelled (ground truth) [m]")):
        axes.set_xlabel(xlabel)
        axes.set_ylabel("position error [m]")
        axes.grid(True, lw=0.3)
        axes.legend(loc="upper left", fontsize=8)
    return figure


def plot_runtime(seconds: Mapping[str, float]) -> Figure:
    """Wall time per pipeline stage as horizontal bars."""
    names = list(seconds)
    figure = Figure(figsize=(8, 0.45 * len(names) + 1.2), layout="constrained")
    axes = figure.add_subplot(1, 1, 1)
    axes.barh(names, [seconds[n] for n in names], color="0.35")
    axes.invert_yaxis()
    axes.set_xlabel("wall time [s]")
    axes.grid(True, axis="x", lw=0.3)
    return figure
