"""A labelled ray-casting scene: open3d's Embree ``RaycastingScene`` plus per-triangle labels.

Every mesh added carries a semantic class and an instance id (see ``sim.sensors.labels``) per
triangle, so a hit's ``(geometry id, primitive id)`` resolves to its label in one vectorised
lookup. The scene is built once per world and then only queried, in batches. open3d is loaded
by the first mesh added: a scene left empty (the mission's planning world) never loads it.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from sim.sensors.labels import LabelClass
from sim.sensors.meshes import Mesh


@dataclass
class RayHits:
    """First hits of a batch of rays (``N`` rays; misses have ``t = inf`` and class NONE)."""

    t: np.ndarray  # (N,) distance along the unit direction, metres
    points: np.ndarray  # (N, 3) hit points in the world frame (nan for misses)
    normals: np.ndarray  # (N, 3) unit surface normals facing the ray origin
    label: np.ndarray  # (N,) uint8 LabelClass
    instance: np.ndarray  # (N,) uint32

    @property
    def hit(self) -> np.ndarray:
        """Mask of rays that hit something."""
        return np.isfinite(self.t)


class LabelledScene:
    """Meshes with per-triangle labels, ray-cast with Embree (``threads`` 0 = all cores)."""

    def __init__(self, threads: int = 0) -> None:
        self._scene: Any = None  # the open3d RaycastingScene, made by the first ``add``
        self._labels: list[np.ndarray] = []
        self._instances: list[np.ndarray] = []
        self._offsets = np.zeros(1, dtype=np.int64)
        self._threads = threads
        self.n_triangles = 0
        self._label_table = np.zeros(0, np.uint8)
        self._instance_table = np.zeros(0, np.uint32)

    def add(
        self,
        mesh: Mesh,
        label: LabelClass | np.ndarray,
        instance: int | np.ndarray = 0,
    ) -> None:
        """Add ``mesh``; ``label`` and ``instance`` are one value or one per triangle."""
        import open3d as o3d

        if self._scene is None:
            self._scene = o3d.t.geometry.RaycastingScene()
        n = mesh.n_triangles
        geometry_id = self._scene.add_triangles(
            o3d.core.Tensor(mesh.vertices.astype(np.float32)),
            o3d.core.Tensor(mesh.triangles.astype(np.uint32)),
        )
        if geometry_id != len(self._labels):
            raise RuntimeError(
                f"open3d returned geometry id {geometry_id}, expected sequential ids"
            )
        self._labels.append(np.broadcast_to(np.asarray(label, np.uint8), (n,)).copy())
        self._instances.append(np.broadcast_to(np.asarray(instance, np.uint32), (n,)).copy())
        self.n_triangles += n
        self._offsets = np.cumsum([0] + [len(lab) for lab in self._labels])
        # One entry past the last triangle for the misses: class NONE, instance 0.
        self._label_table = np.concatenate([*self._labels, np.zeros(1, np.uint8)])
        self._instance_table = np.concatenate([*self._instances, np.zeros(1, np.uint32)])

    @property
    def empty(self) -> bool:
        """True when nothing was added."""
        return not self._labels

    def cast(self, origins: np.ndarray, directions: np.ndarray) -> RayHits:
        """First hits of rays ``origins`` (N, 3) or (3,) along unit ``directions`` (N, 3)."""
        directions = np.asarray(directions, np.float32).reshape(-1, 3)
        origins = np.broadcast_to(np.asarray(origins, np.float32), directions.shape)
        n = len(directions)
        if self.empty or n == 0:
            nan = np.full((n, 3), np.nan)
            return RayHits(
                np.full(n, np.inf), nan, nan, np.zeros(n, np.uint8), np.zeros(n, np.uint32)
            )
        import open3d as o3d

        rays = np.empty((n, 6), np.float32)
        rays[:, :3] = origins
        rays[:, 3:] = directions
        result = self._scene.cast_rays(o3d.core.Tensor.from_numpy(rays), nthreads=self._threads)
        t = result["t_hit"].numpy().astype(np.float64)
        hit = np.isfinite(t)
        # Misses carry INVALID_ID: they index the tables' last entry (class NONE, instance 0).
        index = np.where(
            hit,
            self._offsets[np.where(hit, result["geometry_ids"].numpy(), 0)]
            + result["primitive_ids"].numpy(),
            self.n_triangles,
        )
        label = self._label_table[index]
        instance = self._instance_table[index]
        normals = result["primitive_normals"].numpy()
        # Triangle winding is arbitrary: face every normal towards the sensor (misses: nan).
        facing = np.where(
            np.einsum("ij,ij->i", normals, directions) > 0.0, np.float32(-1.0), np.float32(1.0)
        )
        facing[~hit] = np.nan
        # Coordinate by coordinate (see ``occluded``), into (N, 3) arrays; misses at nan.
        t_hit = np.where(hit, t, np.nan)
        points = np.empty((n, 3))
        np.multiply(directions.T, t_hit, out=points.T)
        points.T[...] += origins.T
        np.multiply(normals.T, facing, out=normals.T)
        return RayHits(t, points, normals, label, instance)

    def occluded(self, points: np.ndarray, targets: np.ndarray, margin: float = 1e-3) -> np.ndarray:
        """Mask of ``points`` (N, 3) whose straight line to ``targets`` ((N, 3) or (3,)) is
        blocked (the first and last ``margin`` metres are ignored)."""
        if self.empty or len(points) == 0:
            return np.zeros(len(points), bool)
        # float32 throughout: it is what Embree takes, and halves the work on large batches.
        # Coordinate by coordinate: numpy runs (N, 3) arrays broadcast against (N, 1) or (3,)
        # three elements at a time, several times slower than whole columns.
        start = np.asarray(points, np.float32).T  # (3, N) views of the (N, 3) input
        targets = np.broadcast_to(np.asarray(targets, np.float32), (len(points), 3)).T
        span = targets - start
        length = np.sqrt(span[0] * span[0] + span[1] * span[1] + span[2] * span[2])
        # Skip ``margin`` at both ends; the unnormalised direction spanning the rest makes
        # t = 1 the far end for every ray (open3d takes one scalar tfar).
        step = span * (np.float32(margin) / np.maximum(length, np.float32(1e-9)))
        rays = np.empty((len(points), 6), np.float32)
        np.add(start, step, out=rays[:, :3].T)
        np.subtract(span, 2.0 * step, out=rays[:, 3:].T)
        import open3d as o3d

        result = self._scene.test_occlusions(
            o3d.core.Tensor(rays), tnear=0.0, tfar=1.0, nthreads=self._threads
        )
        return result.numpy().astype(bool) & (length > 2.0 * margin)
