"""The real UIB stereo clouds (``../shared/data/real/stereo_uib``): frames, poses, and what a
user expects of the frontend on them. Used by the real-data test and the benchmark only.

Which frames show the pipe was judged by eye from top-view renderings of the clouds (the data
set has no labels): ``PIPE_FRAMES`` show a length of the yellow pipe, ``EDGE_FRAMES`` only a
corner of it cut by the image border (a detection there is neither required nor wrong), and
every other frame has no pipe.

The poses in ``graph_vertices.txt`` are not camera poses: the visual SLAM that wrote the file
(srv/stereo_slam, ``Graph::saveGraph``) writes ``camera pose * camera2odom``, the vehicle's
(``base_link``) pose in its odometry frame. The vehicle frame is forward-right-down (COLA2,
SPARUS II) with the downward camera's image top towards the bow; ``BASE_T_CAMERA`` holds that
rotation. Checked on the clouds: ICP between consecutive overlapping frames converges within
1-3 degrees of the camera motion this predicts in 12 of 18 pairs (from the camera-pose reading
in 4), and a hand-eye solve over those 12 gives the same rotation within 3.4 degrees. The
lever arm is not known (planar motion leaves it poorly observed) and is left at zero: it
shifts a frame's points by at most its length times the heading change.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass
from pathlib import Path

import numpy as np

PIPE_FRAMES = (0, 8, 9, 10, 16, 19)
EDGE_FRAMES = (1, 3, 17, 18)
FRAME_COUNT = 25
# base_T_camera: camera x (image right) = vehicle starboard, camera y (image down) = aft,
# camera z (optical axis) = vehicle down.
BASE_T_CAMERA = np.array([[0.0, -1.0, 0.0, 0.0], [1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0],
                          [0.0, 0.0, 0.0, 1.0]])


def uib_root(project_root: Path) -> Path:
    """``../shared/data/real/stereo_uib`` next to the project root."""
    return project_root.parent / "shared" / "data" / "real" / "stereo_uib"


def read_poses(path: Path) -> dict[int, np.ndarray]:
    """``graph_vertices.txt`` (``timestamp,frame id,x,y,z,qx,qy,qz,qw``: ``world_T_base`` of
    each keyframe, metres, Hamilton quaternion scalar last) as frame id -> 4x4
    ``world_T_camera`` (``world_T_base @ BASE_T_CAMERA``)."""
    from scipy.spatial.transform import Rotation

    poses = {}
    for line in path.read_text().splitlines():
        if not line.strip() or line.startswith("%"):
            continue
        fields = line.split(",")
        if len(fields) != 9:
            raise ValueError(f"{path}: expected 9 comma-separated fields, got {line!r}")
        pose = np.eye(4)
        pose[:3, :3] = Rotation.from_quat([float(v) for v in fields[5:9]]).as_matrix()
        pose[:3, 3] = [float(v) for v in fields[2:5]]
        poses[int(fields[1])] = pose @ BASE_T_CAMERA
    return poses


@dataclass(frozen=True)
class AxisSpread:
    """How well per-frame pipe axes placed at their poses agree (world frame)."""

    frames: int
    angle_to_mean_deg: list[float]  # each frame's axis against the mean direction
    offset_to_line_m: list[float]  # each axis midpoint's distance to the common line
    consecutive_angle_deg: list[float]  # between the axes of successive frames (by id)


def axis_spread(axes_world: dict[int, tuple[np.ndarray, np.ndarray]]) -> AxisSpread:
    """Spread of one axis ``(p0, p1)`` per frame id around one common line (their principal
    direction through their mean midpoint)."""
    ids = sorted(axes_world)
    dirs, mids = [], []
    for k in ids:
        p0, p1 = axes_world[k]
        d = (p1 - p0) / np.linalg.norm(p1 - p0)
        dirs.append(d if not dirs or d @ dirs[0] >= 0 else -d)
        mids.append(0.5 * (p0 + p1))
    dirs, mids = np.array(dirs), np.array(mids)
    mean_dir = np.linalg.svd(dirs.T @ dirs)[0][:, 0]
    centre = mids.mean(0)
    rel = mids - centre
    offsets = np.linalg.norm(rel - np.outer(rel @ mean_dir, mean_dir), axis=1)
    angles = np.degrees(np.arccos(np.clip(np.abs(dirs @ mean_dir), 0.0, 1.0)))
    consecutive = [float(np.degrees(np.arccos(min(1.0, abs(a @ b)))))
                   for a, b in itertools.pairwise(dirs)]
    return AxisSpread(len(ids), angles.tolist(), offsets.tolist(), consecutive)
