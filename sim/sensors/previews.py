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
PREVIEW_DPI = 110
CAMERA_DETAIL_ZOOM = 4  # the camera preview's detail shows 1/4 of the frame each way


def _save(figure: Figure, path: Path) -> None:
    buffer = io.BytesIO()
    FigureCanvasAgg(figure)
    figure.savefig(buffer, format="png", dpi=PREVIEW_DPI)
    atomic_write_bytes(path, buffer.getvalue())


def _legend(axes: Any, labels: np.ndarray) -> None:
    present = [LabelClass(c) for c in np.unique(labels) if c != LabelClass.NONE]
    handles = [Patch(color=LABEL_COLOURS[c], label=c.name.lower()) for c in present]
    if handles:
        axes.legend(handles=handles, loc="lower right", fontsize=7, framealpha=0.7)


def save_cloud_preview(
    points: np.ndarray, rgb: np.ndarray, labels: np.ndarray, path: Path, title: str
) -> None:
    """A downward cloud seen from above (optical x right, y down), in colour and by label:
    each point a dot about as wide as the spacing of the points, nearest drawn last (a
    surface, not a sprinkling on black)."""
    figure = Figure(figsize=(11, 5))
    order = np.argsort(-points[:, 2], kind="stable")  # far first
    points, rgb, labels = points[order], rgb[order], labels[order]
    span = np.ptp(points[:, :2], axis=0) if len(points) else np.ones(2)
    spacing_m = np.sqrt(span[0] * span[1] / max(len(points), 1))
    for k, (colours, name) in enumerate(
        ((rgb / 255.0, "colour"), (LABEL_COLOURS[labels], "labels"))
    ):
        axes = figure.add_subplot(1, 2, k + 1)
        axes.set_facecolor("black")
        # Marker size is an area in points^2: the axes' width in points over the x span.
        width_pt = axes.get_position().width * figure.get_figwidth() * 72.0
        dot_pt = 1.5 * spacing_m * width_pt / max(span[0], 1e-6)
        axes.scatter(points[:, 0], points[:, 1], c=colours, s=dot_pt**2, linewidths=0)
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


def _detail_window(
    shape: tuple[int, ...], holes: list[dict[str, Any]]
) -> tuple[int, int, int, int]:
    """The (u0, v0, u1, v1) pixel window of the camera preview's detail: a quarter of the
    image in each direction, centred on the largest hole box (the image centre without
    one), inside the image."""
    height, width = shape[:2]
    w, h = width // CAMERA_DETAIL_ZOOM, height // CAMERA_DETAIL_ZOOM
    if holes:
        u0, v0, u1, v1 = max(
            holes, key=lambda x: (x["box"][2] - x["box"][0]) * (x["box"][3] - x["box"][1])
        )["box"]
        centre = ((u0 + u1) / 2, (v0 + v1) / 2)
    else:
        centre = (width / 2, height / 2)
    left = int(np.clip(round(centre[0] - w / 2), 0, width - w))
    top = int(np.clip(round(centre[1] - h / 2), 0, height - h))
    return left, top, left + w, top + h


def save_camera_preview(
    image: np.ndarray, mask: np.ndarray, holes: list[dict[str, Any]], path: Path
) -> None:
    """The camera frame with hole boxes and its class mask, about one pixel per image pixel,
    and below them a ``CAMERA_DETAIL_ZOOM`` x detail around the largest hole (the twine is a
    pixel or two wide: a shrunken frame would show only moire)."""
    figure = Figure(
        figsize=(2 * image.shape[1] / PREVIEW_DPI + 1.2, 2 * image.shape[0] / PREVIEW_DPI + 1.4)
    )
    window = _detail_window(image.shape, holes)
    for k, (values, name) in enumerate(((image, "image"), (mask, "labels"))):
        for row, (u0, v0, u1, v1) in enumerate(((0, 0, image.shape[1], image.shape[0]), window)):
            axes = figure.add_subplot(2, 2, 2 * row + k + 1)
            crop = values[v0:v1, u0:u1]
            extent = (u0, u1, v1, v0)
            if k == 0:
                axes.imshow(
                    crop, extent=extent, interpolation="antialiased" if row == 0 else "nearest"
                )
            else:
                axes.imshow(
                    crop,
                    extent=extent,
                    cmap=LABEL_CMAP,
                    vmin=0,
                    vmax=len(LABEL_COLOURS) - 1,
                    interpolation="nearest",
                )
                if row == 0:
                    _legend(axes, mask)
            for hole in holes:
                hu0, hv0, hu1, hv1 = hole["box"]
                axes.add_patch(
                    Rectangle(
                        (hu0, hv0), hu1 - hu0, hv1 - hv0, fill=False, color="red", linewidth=1
                    )
                )
            if row == 0:
                axes.add_patch(
                    Rectangle(
                        (window[0], window[1]),
                        window[2] - window[0],
                        window[3] - window[1],
                        fill=False,
                        color="yellow",
                        linewidth=1,
                        linestyle="--",
                    )
                )
                axes.set_title(f"{name}, {len(holes)} hole boxes")
            else:
                axes.set_xlim(u0, u1)
                axes.set_ylim(v1, v0)
                axes.set_title(f"{name}, detail x{CAMERA_DETAIL_ZOOM} (yellow box)")
            axes.axis("off")
    figure.suptitle("Simulated net camera frame")
    _save(figure, path)


def save_lidar_preview(points: np.ndarray, labels: np.ndarray, path: Path) -> None:
    """A scan within ``LIDAR_PREVIEW_M`` of the sensor (returns out of the pipe mouth reach
    much farther), by label: the bore seen from the side (x-z, height stretched: the bore is
    half a metre high), along the pipe (y-z) and the wall unrolled (x against the angle about
    the sensor's x axis), where joints are rings and defects patches."""
    near = np.linalg.norm(points, axis=1) < LIDAR_PREVIEW_M
    points, labels = points[near], labels[near]
    figure = Figure(figsize=(15, 5))
    colours = LABEL_COLOURS[labels]
    angle = np.degrees(np.arctan2(points[:, 1], -points[:, 2]))  # 0 at the invert, + to port
    views = (
        (points[:, 0], points[:, 2], "side (x forward, z up)", "x (m)", "z (m)", "auto"),
        (points[:, 1], points[:, 2], "end (y left, z up)", "y (m)", "z (m)", "equal"),
        (points[:, 0], angle, "wall unrolled", "x (m)", "angle from invert (deg)", "auto"),
    )
    for k, (a, b, name, xlabel, ylabel, aspect) in enumerate(views):
        axes = figure.add_subplot(1, 3, k + 1, facecolor="black")
        axes.scatter(a, b, c=colours, s=1.0, linewidths=0)
        axes.set_aspect(aspect)
        axes.set_xlabel(xlabel)
        axes.set_ylabel(ylabel)
        axes.set_title(f"{name}, {len(points)} points")
    _legend(axes, labels)
    figure.suptitle("Simulated LiDAR scan in the sewer")
    figure.tight_layout()
    _save(figure, path)
