"""Velodyne VLP-16 (seed 002) inside the sewer, ray-cast.

16 rings evenly spread over the vertical field of view, one firing every
``azimuth_resolution_rad``, Gaussian range noise, random dropouts. The sweep is rendered from
one pose (no motion distortion: the crawler moves 2 cm in a 0.1 s sweep, below the noise).

Message (``cfg.mission.topics.lidar_cloud``, frame ``lidar``, FLU): ``sensor_msgs/PointCloud2``
with the fields of the ROS Velodyne driver: ``x y z intensity`` float32, ``ring`` uint16
(0 = lowest), ``time`` float32 (seconds after the sweep start). Labels on
``/sim/labels/lidar``, point for point (see ``sim.sensors.labels``).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from sim.sensors.appearance import ALBEDO
from sim.sensors.base import POINTCLOUD2, Rendered, SimSensor, label_cloud
from sim.sensors.config import LidarConfig
from sim.sensors.labels import LABEL_TOPIC_PREFIX, LabelClass
from sim.sensors.vectors import rotate
from sim.sensors.world import SimWorld
from slam.mission import array_to_pointcloud2


class LidarSensor(SimSensor):
    """A spinning multi-ring LiDAR."""

    frame_id = "lidar"

    def __init__(
        self, world: SimWorld, cfg: LidarConfig, topic: str, rng: np.random.Generator
    ) -> None:
        super().__init__(world, cfg.rate_hz, rng)
        self.cfg = cfg
        self.topic = topic
        self.elevations = np.linspace(cfg.vertical_fov_rad[0], cfg.vertical_fov_rad[1], cfg.rings)
        self.azimuths = np.arange(0.0, 2.0 * np.pi, cfg.azimuth_resolution_rad)
        el, az = np.meshgrid(self.elevations, self.azimuths, indexing="ij")
        self.directions = np.stack(
            [np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], -1
        ).reshape(-1, 3)
        self.ring = np.repeat(np.arange(cfg.rings, dtype=np.uint16), len(self.azimuths))
        self.time = np.tile(self.azimuths / (2.0 * np.pi) / cfg.rate_hz, cfg.rings).astype(
            np.float32
        )

    def connections(self) -> list[tuple[str, str]]:
        """The scan and its labels."""
        return [(self.topic, POINTCLOUD2), (f"{LABEL_TOPIC_PREFIX}/lidar", POINTCLOUD2)]

    def sees_its_world(self, world_T_sensor: np.ndarray) -> np.ndarray:
        """Inside the sewer (the in-pipe world)."""
        return self.world.inside_sewer(world_T_sensor[:, :3, 3])

    def render(self, world_T_sensor: np.ndarray, stamp_ns: int) -> Rendered | None:
        """One sweep, only inside the sewer (the in-pipe world)."""
        cfg = self.cfg
        if not self.sees_its_world(world_T_sensor[None])[0]:
            return None
        rotation = world_T_sensor[:3, :3]
        directions_world = rotate(self.directions, rotation)
        hits = self.world.scene.cast(world_T_sensor[:3, 3], directions_world)
        measured = hits.t + self.rng.normal(0.0, cfg.range_noise_m, len(hits.t))
        ok = hits.hit & (measured > cfg.min_range_m) & (measured < cfg.max_range_m)
        ok &= self.rng.random(len(ok)) >= cfg.dropout
        idx = np.flatnonzero(ok)
        p_sensor = self.directions[idx] * measured[idx, None]
        cos_inc = np.abs(np.einsum("ij,ij->i", hits.normals[idx], directions_world[idx]))
        # Reflectance 0-255 as the driver calibrates it: albedo times incidence.
        intensity = 255.0 * ALBEDO[hits.label[idx]].mean(axis=1) * cos_inc
        cloud = np.zeros(
            len(idx),
            dtype=[
                ("x", "<f4"),
                ("y", "<f4"),
                ("z", "<f4"),
                ("intensity", "<f4"),
                ("ring", "<u2"),
                ("time", "<f4"),
            ],
        )
        cloud["x"], cloud["y"], cloud["z"] = p_sensor.T
        cloud["intensity"] = intensity
        cloud["ring"] = self.ring[idx]
        cloud["time"] = self.time[idx]
        label, instance = hits.label[idx], hits.instance[idx]
        messages = [
            (self.topic, POINTCLOUD2, array_to_pointcloud2(cloud, stamp_ns, self.frame_id)),
            (
                f"{LABEL_TOPIC_PREFIX}/lidar",
                POINTCLOUD2,
                label_cloud(p_sensor, label, instance, stamp_ns, self.frame_id),
            ),
        ]
        preview = {"points": p_sensor, "label": label, "intensity": intensity}
        return Rendered(messages, preview, float(np.mean(label == LabelClass.DEFECT)) + 0.01)

    def write_preview(self, preview: Any, path: Path) -> None:
        """Side and end views of the scan coloured by label."""
        from sim.sensors.previews import save_lidar_preview

        save_lidar_preview(preview["points"], preview["label"], path)
