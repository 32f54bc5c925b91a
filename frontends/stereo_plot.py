"""Top-view picture of a stereo frontend result (matplotlib, Agg; written atomically)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from frontends.pointcloud_io import Cloud
from frontends.segmentation import PIPE


def plot_result(cloud: Cloud, result, path: str | Path, title: str = "") -> Path:
    """Write a PNG: the cloud seen from the sensor (x right, y down) in its colours, pipe and
    valve instances, run axes, valves (star and flow axis), elbows, tees and pipe ends."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    from slam.runfolder import atomic_open

    xyz, extraction = cloud.xyz, result.extraction
    colours = cloud.rgb if cloud.rgb is not None else np.full((len(xyz), 3), 0.6)
    fig, ax = plt.subplots(figsize=(7, 7))
    ax.scatter(xyz[:, 0], xyz[:, 1], c=colours, s=0.5, alpha=0.5, linewidths=0)
    instances = extraction.instances
    for k in np.unique(instances[instances >= 0]):
        mask = instances == k
        is_pipe = extraction.instance_class[int(k)] == PIPE
        ax.scatter(xyz[mask, 0], xyz[mask, 1], s=1.5, linewidths=0,
                   c="limegreen" if is_pipe else "royalblue")
    for run in extraction.runs:
        ax.plot([run.p0[0], run.p1[0]], [run.p0[1], run.p1[1]], "r-", lw=2)
    for valve in extraction.valves:
        tip = valve.centre + 0.1 * valve.axis
        ax.plot(*valve.centre[:2], "k*", ms=14)
        ax.plot([valve.centre[0], tip[0]], [valve.centre[1], tip[1]], "k-", lw=2)
        ax.annotate(f"{valve.valve_type} {valve.fitness:.2f}", valve.centre[:2], fontsize=8)
    for points, style, name in ((extraction.elbows, "mo", "elbow"), (extraction.tees, "cs", "tee"),
                                (extraction.pipe_ends, "y^", "end")):
        for p in points:
            ax.plot(*p[:2], style, ms=9, label=name)
    ax.set_aspect("equal")
    ax.invert_yaxis()
    ax.set_xlabel("x (m, sensor frame)")
    ax.set_ylabel("y (m)")
    ax.set_title(title or f"{len(extraction.runs)} pipe run(s), {len(extraction.valves)} valve(s)")
    path = Path(path)
    with atomic_open(path, "wb") as handle:
        fig.savefig(handle, format="png", dpi=90, bbox_inches="tight")
    plt.close(fig)
    return path
