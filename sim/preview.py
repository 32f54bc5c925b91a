"""Top-view preview of the simulated world with the true and dead-reckoned trajectories."""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.patches import Circle

from eval.trajectory import Trajectory
from frontends.observations import PointKind
from sim.layout import World
from slam.runfolder import atomic_write_bytes

_MARKERS = {
    PointKind.VALVE: ("D", "tab:red"),
    PointKind.ELBOW: ("o", "tab:orange"),
    PointKind.TEE: ("s", "tab:purple"),
    PointKind.PIPE_END: ("X", "black"),
    PointKind.HOLE: ("o", "tab:cyan"),
    PointKind.DEFECT: ("*", "tab:pink"),
}


def world_preview(world: World, truth: Trajectory, dead_reckoning: Trajectory, path: Path) -> Path:
    """Write ``path`` (PNG): seabed relief, rocks, pipes, net, sewer, GT and DR tracks."""
    figure = Figure(figsize=(11, 8), dpi=110)
    FigureCanvasAgg(figure)  # attaches the canvas; no global backend is touched
    axes = figure.add_subplot(1, 1, 1)
    positions = np.vstack([truth.positions, dead_reckoning.positions])
    low = positions[:, :2].min(axis=0) - 2.0
    high = positions[:, :2].max(axis=0) + 2.0
    xs = np.linspace(low[0], high[0], 300)
    ys = np.linspace(low[1], high[1], 250)
    relief = world.seabed.height(*np.meshgrid(xs, ys))
    image = axes.imshow(
        relief,
        origin="lower",
        extent=(low[0], high[0], low[1], high[1]),
        cmap="gist_earth",
        alpha=0.8,
    )
    figure.colorbar(image, ax=axes, shrink=0.7, label="seabed z [m]")
    for rock in world.seabed.rocks:
        axes.add_patch(Circle(rock.center_world[:2], rock.radius_m, color="dimgray", alpha=0.8))
    for run in world.map.pipe_runs:
        xy = np.array([run.p0_world[:2], run.p1_world[:2]])
        width = max(run.diameter_m * 20.0, 1.5)
        axes.plot(
            xy[:, 0],
            xy[:, 1],
            color="gold" if run.id.startswith("run") else "sienna",
            linewidth=width,
            solid_capstyle="butt",
            zorder=3,
        )
    for kind, (marker, colour) in _MARKERS.items():
        points = np.array([p.p_world for p in world.map.points_of(kind)]).reshape(-1, 3)
        if points.size:
            axes.scatter(
                points[:, 0],
                points[:, 1],
                marker=marker,
                c=colour,
                s=40,
                zorder=4,
                label=f"{kind} ({len(points)})",
                edgecolors="white",
                linewidths=0.5,
            )
    for panel in world.map.planes:
        u, _ = panel.axes_world()
        ends = np.array(
            [
                panel.center_world - u * panel.size_m[0] / 2,
                panel.center_world + u * panel.size_m[0] / 2,
            ]
        )
        axes.plot(ends[:, 0], ends[:, 1], color="tab:blue", linewidth=3, label=f"net {panel.id}")
    axes.plot(
        truth.positions[:, 0],
        truth.positions[:, 1],
        color="white",
        linewidth=1.6,
        label="ground truth",
    )
    axes.plot(
        dead_reckoning.positions[:, 0],
        dead_reckoning.positions[:, 1],
        color="tab:red",
        linewidth=1.2,
        linestyle="--",
        label="dead reckoning",
    )
    axes.plot(*truth.positions[0, :2], marker="^", color="lime", markersize=10, label="start")
    axes.set_xlim(low[0], high[0])
    axes.set_ylim(low[1], high[1])
    axes.set_aspect("equal")
    axes.set_xlabel("x east [m]")
    axes.set_ylabel("y north [m]")
    axes.set_title("Simulated world and trajectories (top view)")
    axes.legend(loc="upper left", fontsize=8, framealpha=0.85)
    buffer = io.BytesIO()
    figure.savefig(buffer, format="png", bbox_inches="tight")
    return atomic_write_bytes(path, buffer.getvalue())
