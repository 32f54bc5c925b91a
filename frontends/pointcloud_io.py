"""Point clouds in and out of the stereo frontend: ``.pcd``, ``.ply``, ``.npy`` and
``sensor_msgs/PointCloud2``, all to one :class:`Cloud` (numpy xyz + rgb in the sensor frame).

PCD and PLY go through open3d's readers (PCD v0.7 binary with a packed uint32 ``rgb`` field,
as the UIB stereo clouds, comes through with its colours). A ``.npy`` file holds an (N, 3)
xyz or (N, 6) xyz + rgb array (rgb in [0, 1] or 0-255), or a structured array with fields
``x y z`` and optionally ``rgb`` (packed) or ``r g b``.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

CLOUD_SUFFIXES = (".pcd", ".ply", ".npy")


@dataclass(frozen=True)
class Cloud:
    """One point cloud in its sensor frame: ``xyz`` (N, 3) float64 metres and ``rgb`` (N, 3)
    float64 in [0, 1] or ``None`` when the source has no colour. Non-finite points are dropped
    on construction through :func:`make_cloud`."""

    xyz: np.ndarray
    rgb: np.ndarray | None
    stamp_ns: int = 0
    frame_id: str = "stereo"

    def __len__(self) -> int:
        return len(self.xyz)


def make_cloud(
    xyz: np.ndarray, rgb: np.ndarray | None, stamp_ns: int = 0, frame_id: str = "stereo"
) -> Cloud:
    """A :class:`Cloud` from raw arrays: drops non-finite points, scales 0-255 colours to [0, 1]."""
    xyz = np.asarray(xyz, dtype=np.float64).reshape(-1, 3)
    finite = np.all(np.isfinite(xyz), axis=1)
    if rgb is not None:
        rgb = np.asarray(rgb, dtype=np.float64).reshape(-1, 3)
        if len(rgb) != len(xyz):
            raise ValueError(f"cloud: {len(xyz)} points but {len(rgb)} colours")
        if rgb.size and np.nanmax(rgb) > 1.0:  # 8-bit colours
            rgb = rgb / 255.0
        rgb = np.clip(rgb[finite], 0.0, 1.0)
    return Cloud(xyz[finite], rgb, int(stamp_ns), frame_id)


def unpack_rgb(packed: np.ndarray) -> np.ndarray:
    """PCL's packed ``rgb`` (uint32 0x00RRGGBB, or the same bits stored as float32) to (N, 3)
    floats in [0, 1]."""
    bits = np.ascontiguousarray(packed).view(np.uint32).astype(np.int64)
    return np.stack([(bits >> 16) & 255, (bits >> 8) & 255, bits & 255], axis=1) / 255.0


def _from_structured(array: np.ndarray, what: str) -> tuple[np.ndarray, np.ndarray | None]:
    names = array.dtype.names or ()
    if not {"x", "y", "z"} <= set(names):
        raise ValueError(f"{what}: expected fields x y z, got {', '.join(names) or 'none'}")
    xyz = np.stack([array["x"], array["y"], array["z"]], axis=1).astype(np.float64)
    if "rgb" in names:
        return xyz, unpack_rgb(array["rgb"])
    if "rgba" in names:
        return xyz, unpack_rgb(array["rgba"])
    if {"r", "g", "b"} <= set(names):
        return xyz, np.stack([array["r"], array["g"], array["b"]], axis=1).astype(np.float64)
    return xyz, None


def read_cloud(path: str | Path, stamp_ns: int = 0, frame_id: str = "stereo") -> Cloud:
    """Read a ``.pcd``, ``.ply`` or ``.npy`` point cloud file (see the module docstring)."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such point cloud file")
    suffix = path.suffix.lower()
    if suffix == ".npy":
        array = np.load(path, allow_pickle=False)
        if array.dtype.names:
            xyz, rgb = _from_structured(array, str(path))
        elif array.ndim == 2 and array.shape[1] in (3, 6):
            xyz, rgb = array[:, :3], (array[:, 3:6] if array.shape[1] == 6 else None)
        else:
            raise ValueError(f"{path}: expected an (N, 3) or (N, 6) array, got shape {array.shape}")
        return make_cloud(xyz, rgb, stamp_ns, frame_id)
    if suffix not in (".pcd", ".ply"):
        raise ValueError(
            f"{path}: unknown point cloud format {suffix!r}, expected .pcd, .ply or .npy"
        )
    import open3d as o3d

    cloud = o3d.io.read_point_cloud(str(path))
    if len(cloud.points) == 0:
        raise ValueError(f"{path}: no points could be read (empty or not a {suffix} file)")
    rgb = np.asarray(cloud.colors) if cloud.has_colors() else None
    return make_cloud(np.asarray(cloud.points), rgb, stamp_ns, frame_id)


def cloud_from_pointcloud2(msg: Any) -> Cloud:
    """A ``sensor_msgs/PointCloud2`` message (fields x y z and optionally rgb / rgba / r g b)
    to a :class:`Cloud` stamped and framed as its header."""
    from slam.mission import pointcloud2_to_array, stamp_to_ns

    array = pointcloud2_to_array(msg)
    xyz, rgb = _from_structured(array, f"PointCloud2 on frame {msg.header.frame_id!r}")
    return make_cloud(xyz, rgb, stamp_to_ns(msg.header.stamp), msg.header.frame_id or "stereo")


def read_cloud_frame(path: str | Path, topic: str, index: int = 0) -> Cloud:
    """The cloud of a file: a ``.pcd`` / ``.ply`` / ``.npy`` file, or the ``index``-th
    ``sensor_msgs/PointCloud2`` on ``topic`` of a recording (.bag, .mcap, ROS2 bag folder)."""
    path = Path(path)
    if path.suffix.lower() in CLOUD_SUFFIXES:
        return read_cloud(path)
    from slam.mission import Mission

    with Mission(path) as mission:
        item = mission.nth_message(
            topic, ("sensor_msgs/msg/PointCloud2",), index, "mission.topics.stereo_cloud"
        )
    return cloud_from_pointcloud2(item.message)
