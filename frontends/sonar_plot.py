"""A picture of one sonar detection: the polar fan with the pipe pixels, and the detected axes
on the levelled seabed plane around the sonar."""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np

from frontends.sonar import SonarDetection
from slam.mission import SonarFan
from slam.runfolder import atomic_write_bytes


def plot_detection(fan: SonarFan, full_scale: float, detection: SonarDetection, path: Path) -> Path:
    """Write a PNG (atomically) of the fan, its pipe mask and the traces in metres."""
    import matplotlib

    matplotlib.use("Agg")  # here, not at import: the library never sets a backend globally
    import matplotlib.pyplot as plt

    intensity = np.asarray(fan.intensity, float) / full_scale
    figure, (polar, plan) = plt.subplots(1, 2, figsize=(13, 5.5))
    extent = (
        np.degrees(fan.azimuths_rad[0]),
        np.degrees(fan.azimuths_rad[-1]),
        fan.ranges_m[-1],
        fan.ranges_m[0],
    )
    polar.imshow(intensity, cmap="gray", aspect="auto", extent=extent, vmin=0, vmax=1)
    overlay = np.ma.masked_where(~detection.mask, detection.mask)
    polar.imshow(overlay, cmap="autumn", aspect="auto", extent=extent, alpha=0.8)
    polar.set(xlabel="azimuth (deg, port left)", ylabel="range (m)", title="fan and pipe pixels")
    r, theta = np.meshgrid(fan.ranges_m, fan.azimuths_rad, indexing="ij")
    _, p_level, valid = detection.seabed.project(r.ravel(), theta.ravel())
    keep = valid & (intensity.ravel() > 0)
    plan.scatter(
        -p_level[keep, 1], p_level[keep, 0], c=intensity.ravel()[keep], s=0.2, cmap="gray"
    )
    for index, trace in enumerate(detection.traces):
        plan.plot(-trace.xy[:, 1], trace.xy[:, 0], lw=2.5, label=f"pipe {index}")
    plan.set(
        xlabel="starboard (m)",
        ylabel="forward (m)",
        title=f"flat seabed, sonar {detection.seabed.altitude_m:.2f} m up",
        aspect="equal",
    )
    if detection.traces:
        plan.legend(loc="upper right")
    buffer = io.BytesIO()
    figure.tight_layout()
    figure.savefig(buffer, format="png", dpi=100)
    plt.close(figure)
    return atomic_write_bytes(path, buffer.getvalue())
