"""Preview PNGs of simulated sensor frames, each beside its labels (matplotlib, Agg canvas;
the global backend is never touched)."""

from __future__ import annotations

import io
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.colors import ListedColormap
from matplotlib.figure import Figure
from matplotlib.patches import Patch, Rectangle

from sim.sensors.labels import LabelClass
from slam.runfolder import atomic_write_bytes

LABEL_COLOURS = np.array(
    [
        (0.0, 0.0, 0.0),  # none
        (0.80, 0.72, 0.50),  # seabed
        (0.45, 0.42, 0.40),  # rock
        (0.0, 0.85, 0.0),  # pipe (seed 000's label colour)
        (0.0, 0.2, 1.0),  # valve (seed 000's label colour)
        (1.0, 0.45, 0.0),  # elbow
        (0.85, 0.0, 0.85),  # tee
        (1.0, 1.0, 0.0),  # pipe end
        (0.0, 0.9, 0.9),  # net
        (0.6, 0.6, 0.6),  # sewer wall
        (0.3, 0.3, 1.0),  # sewer joint
        (1.0, 0.0, 0.0),  # defect
        (1.0, 1.0, 1.0),  # hole
    ]
)
LABEL_CMAP = ListedColormap(LABEL_COLOURS)
LIDAR_PREVIEW_M = 4.0


def _save(figure: Figure, path: Path) -> None:
    buffer = io.BytesIO()
    FigureCanvasAgg(figure)
    figure.savefig(buffer, format="png", dpi=110)
    atomic_write_bytes(path, buffer.getvalue())


def _legend(axes: Any, labels: np.ndarray) -> None:
    present = [LabelClass(c) for c in np.unique(labels) if c != LabelClass.NONE]
    handles = [Patch(color=LABEL_COLOURS[c], label=c.name.lower()) for c in present]
    if handles:
        axes.legend(handles=handles, loc="lower right", fontsize=7, framealpha=0.7)


def save_cloud_preview(
    points: np.ndarray, rgb: np.ndarray, labels: np.ndarray, path: Path, title: str
) -> None:
    """A downward cloud seen from above (optical x right, y down), in colour and by label."""
    figure = Figure(figsize=(11, 5))
    for k, (colours, name) in enumerate(
        ((rgb / 255.0, "colour"), (LABEL_COLOURS[labels], "labels"))
    ):
        axes = figure.add_subplot(1, 2, k + 1)
        axes.set_facecolor("black")
        axes.scatter(points[:, 0], points[:, 1], c=colours, s=0.6, linewidths=0)
        axes.set_aspect("equal")
        axes.invert_yaxis()
        axes.set_xlabel("x (m)")
        axes.set_ylabel("y (m)")
        axes.set_title(f"{name}, {len(points)} points")
        if name == "labels":
            _legend(axes, labels)
    figure.suptitle(title)
    _save(figure, path)


def save_sonar_preview(
    intensity: np.ndarray, labels: np.ndarray, ranges: np.ndarray, azimuths: np.ndarray, path: Path
) -> None:
    """A ping as a fan (forward up, starboard right), intensity and label mask."""
    figure = Figure(figsize=(12, 5.5))
    r, az = np.meshgrid(ranges, azimuths, indexing="ij")
    x, y = -r * np.sin(az), r * np.cos(az)
    for k, (values, cmap, name) in enumerate(
        ((intensity, "copper", "intensity (8 bit)"), (labels, LABEL_CMAP, "labels"))
    ):
        axes = figure.add_subplot(1, 2, k + 1)
        axes.set_facecolor("black")
        vmax = 255 if k == 0 else len(LABEL_COLOURS) - 1
        axes.pcolormesh(x, y, values, cmap=cmap, vmin=0, vmax=vmax, shading="auto", rasterized=True)
        axes.set_aspect("equal")
        axes.set_xlabel("starboard (m)")
        axes.set_ylabel("forward (m)")
        axes.set_title(name)
        if k == 1:
            _legend(axes, labels)
    figure.suptitle("Simulated forward-looking sonar ping")
    _save(figure, path)


def save_camera_preview(
    image: np.ndarray, mask: np.ndarray, holes: list[dict[str, Any]], path: Path
) -> None:
    """The camera frame with hole boxes, and its class mask."""
    figure = Figure(figsize=(12, 4.8))
    for k, (values, name) in enumerate(((image, "image"), (mask, "labels"))):
        axes = figure.add_subplot(1, 2, k + 1)
        if k == 0:
            axes.imshow(values)
        else:
            axes.imshow(
                values,
                cmap=LABEL_CMAP,
                vmin=0,
                vmax=len(LABEL_COLOURS) - 1,
                interpolation="nearest",
            )
            _legend(axes, mask)
        for hole in holes:
            u0, v0, u1, v1 = hole["box"]
            axes.add_patch(
                Rectangle((u0, v0), u1 - u0, v1 - v0, fill=False, color="red", linewidth=1)
            )
        axes.set_title(f"{name}, {len(holes)} hole boxes")
        axes.axis("off")
    figure.suptitle("Simulated net camera frame")
    _save(figure, path)


def save_lidar_preview(points: np.ndarray, labels: np.ndarray, path: Path) -> None:
    """A scan seen from the side (x-z) and along the pipe (y-z), by label, within
    ``LIDAR_PREVIEW_M`` of the sensor (returns out of the pipe mouth reach much farther)."""
    near = np.linalg.norm(points, axis=1) < LIDAR_PREVIEW_M
    points, labels = points[near], labels[near]
    figure = Figure(figsize=(12, 4.5))
    colours = LABEL_COLOURS[labels]
    for k, (a, b, name) in enumerate(
        ((0, 2, "side (x forward, z up)"), (1, 2, "end (y left, z up)"))
    ):
        axes = figure.add_subplot(1, 2, k + 1, facecolor="black")
        axes.scatter(points[:, a], points[:, b], c=colours, s=0.5, linewidths=0)
        axes.set_aspect("equal")
        axes.set_title(f"{name}, {len(points)} points")
        if k == 0:
            _legend(axes, labels)
    figure.suptitle("Simulated LiDAR scan in the sewer")
    _save(figure, path)
