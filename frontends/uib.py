"""The real UIB stereo clouds (``../shared/data/real/stereo_uib``): frames, poses, and what a
user expects of the frontend on them. Used by the real-data test and the benchmark only.

Which frames show the pipe was judged by eye from top-view renderings of the clouds (the data
set has no labels): ``PIPE_FRAMES`` show a length of the yellow pipe, ``EDGE_FRAMES`` only a
corner of it cut by the image border (a detection there is neither required nor wrong), and
every other frame has no pipe.

The poses in ``graph_vertices.txt`` are not those of the clouds' optical frame. The file
(``timestamp,frame id,x,y,z,qx,qy,qz,qw``) is srv/stereo_slam's ``Graph::saveGraph`` output,
which writes the SLAM's camera pose of each keyframe; that camera frame has the vehicle's axes
(forward-right-down, as COLA2's ``stereo_down``), and the clouds are in the left optical frame,
rotated +90 degrees about z from it (the authors' own ``update_poses.py`` applies
``stereo_down_T_left_optical`` = quaternion (0, 0, 0.707, 0.707)). ``BASE_T_CAMERA`` holds that
rotation. Checked on the clouds (ICP started at the predicted motion, every pair of the 25
frames whose footprints the poses make overlap): the prediction is confirmed (fitness > 0.4,
correction < 3 degrees and < 25 cm) in 18 of 99 pairs with this reading and in none of 132
with the file read as optical-frame poses. The lever arm is left at zero: a least-squares fit
over the confirmed pairs gives about 0.3 m forward (its vertical part is not determined by the
nearly planar motion) and lowers their translation residual only from 7.6 to 4.7 cm rms.

The poses drift: every confirmed pair is at most 8.5 s apart; frames further apart in time
that the poses place over the same ground do not coincide (e.g. frames 18 and 24, 32 s apart,
same footprint, fewer than 10 % of the points within 5 cm). So consistency in the world frame
is a claim about frames close in time (``close_pair_agreement``), not about the whole dive.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass
from pathlib import Path

import numpy as np

PIPE_FRAMES = (0, 8, 9, 10, 16, 19)
# How far apart in time keyframes may be for their poses to be trusted relative to each other
# (the ICP-confirmed pairs above are at most 8.5 s apart).
CONSISTENT_GAP_S = 10.0
EDGE_FRAMES = (1, 3, 17, 18)
FRAME_COUNT = 25
# base_T_camera: camera x (image right) = vehicle starboard, camera y (image down) = aft,
# camera z (optical axis) = vehicle down.
BASE_T_CAMERA = np.array([[0.0, -1.0, 0.0, 0.0], [1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0],
                          [0.0, 0.0, 0.0, 1.0]])


def uib_root(project_root: Path) -> Path:
    """``../shared/data/real/stereo_uib`` next to the project root."""
    return project_root.parent / "shared" / "data" / "real" / "stereo_uib"


def _vertex_rows(path: Path) -> list[list[str]]:
    rows = []
    for line in path.read_text().splitlines():
        if not line.strip() or line.startswith("%"):
            continue
        fields = line.split(",")
        if len(fields) != 9:
            raise ValueError(f"{path}: expected 9 comma-separated fields, got {line!r}")
        rows.append(fields)
    return rows


def read_poses(path: Path) -> dict[int, np.ndarray]:
    """``graph_vertices.txt`` (``timestamp,frame id,x,y,z,qx,qy,qz,qw``: the pose of each
    keyframe's vehicle-axes camera frame, metres, Hamilton quaternion scalar last) as frame id
    -> 4x4 ``world_T_camera`` of the clouds' optical frame (``pose @ BASE_T_CAMERA``)."""
    from scipy.spatial.transform import Rotation

    poses = {}
    for fields in _vertex_rows(path):
        pose = np.eye(4)
        pose[:3, :3] = Rotation.from_quat([float(v) for v in fields[5:9]]).as_matrix()
        pose[:3, 3] = [float(v) for v in fields[2:5]]
        poses[int(fields[1])] = pose @ BASE_T_CAMERA
    return poses


def read_stamps(path: Path) -> dict[int, float]:
    """``graph_vertices.txt`` as frame id -> keyframe time (seconds)."""
    return {int(fields[1]): float(fields[0]) for fields in _vertex_rows(path)}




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


@dataclass(frozen=True)
class PairAgreement:
    """How the pipe axes of two frames placed at their poses agree (world frame)."""

    frames: tuple[int, int]  # ascending ids
    angle_deg: float  # between the two axes
    offset_m: float  # the larger midpoint offset from their common line


def close_pair_agreement(axes_world: dict[int, tuple[np.ndarray, np.ndarray]],
                         stamps: dict[int, float], max_gap_s: float = CONSISTENT_GAP_S
                         ) -> list[PairAgreement]:
    """The agreement of every pair of frames of ``axes_world`` (one axis ``(p0, p1)`` per frame
    id) at most ``max_gap_s`` apart in time (``stamps``, seconds): where the poses hold."""
    out = []
    for a, b in itertools.combinations(sorted(axes_world), 2):
        if abs(stamps[b] - stamps[a]) <= max_gap_s:
            pair = axis_spread({a: axes_world[a], b: axes_world[b]})
            out.append(PairAgreement((a, b), pair.consecutive_angle_deg[0],
                                     max(pair.offset_to_line_m)))
    return out
