"""Downward stereo point cloud (seed 000's rig), ray-cast and passed through a disparity model.

For each sampled left-image pixel: the first surface hit gives the true depth ``z``; the pixel
is matched only if the right camera sees the same point (no occlusion shadow), the lamp lights
it (no cast shadow), its texture suffices (uniform pipes and valves fail in blobs fixed on the
surface, as real block matching does) and ``z`` is in the working range. The measured
disparity ``f B / z + N(0, sd)`` is quantised to the matcher's sub-pixel step and turned back
into depth, so the depth noise is ``z^2 sd / (f B)``: it grows with range squared. Colours are
the lamp-lit, water-attenuated surface colours after a fixed white balance (the real clouds of
seed 000 are grey, not green).

Message (``cfg.mission.topics.stereo_cloud``, frame ``stereo`` = left camera optical frame,
like the real clouds in ``../shared/data/real/stereo_uib``): ``sensor_msgs/PointCloud2`` with
``x y z`` float32 metres and ``rgb`` float32 holding packed ``0x00RRGGBB`` bits (the PCL / ROS
convention). Labels on ``/sim/labels/stereo``, point for point (see ``sim.sensors.labels``).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from sim.sensors.appearance import TEXTURE, pattern, surface_colour
from sim.sensors.base import POINTCLOUD2, Rendered, SimSensor, label_cloud, transform_points
from sim.sensors.config import StereoConfig, WaterOpticsConfig
from sim.sensors.labels import LABEL_TOPIC_PREFIX, LabelClass
from sim.sensors.optics import lit_radiance, to_srgb8, white_balanced
from sim.sensors.vectors import rotate
from sim.sensors.world import SimWorld
from slam.mission import array_to_pointcloud2

STRONG_TEXTURE = 0.3  # texture contrast at and above which block matching always succeeds


class StereoSensor(SimSensor):
    """Seed 000's downward stereo rig."""

    frame_id = "stereo"

    def __init__(
        self,
        world: SimWorld,
        cfg: StereoConfig,
        water: WaterOpticsConfig,
        topic: str,
        rng: np.random.Generator,
    ) -> None:
        super().__init__(world, cfg.rate_hz, rng)
        self.cfg = cfg
        self.water = water
        self.topic = topic
        stride = cfg.pixel_stride
        u = np.arange(stride / 2, cfg.width_px, stride)
        v = np.arange(stride / 2, cfg.height_px, stride)
        U, V = np.meshgrid(u, v)
        self.pixels = np.stack([U.ravel(), V.ravel()], 1)
        cx, cy = cfg.width_px / 2, cfg.height_px / 2
        # Rays with unit z: the hit distance along them is the depth.
        self.rays_z1 = np.stack(
            [(U.ravel() - cx) / cfg.focal_px, (V.ravel() - cy) / cfg.focal_px, np.ones(U.size)], 1
        )
        self.unit_rays = self.rays_z1 / np.linalg.norm(self.rays_z1, axis=1, keepdims=True)
        # Texture-failure thresholds: quantiles of the surface pattern, so a "failure fraction"
        # of a class removes that fraction of its area.
        samples = pattern(
            np.random.default_rng(7).uniform(-50.0, 50.0, (20_000, 3)), cfg.failure_blob_m
        )
        self._pattern_sorted = np.sort(samples)

    def connections(self) -> list[tuple[str, str]]:
        """The cloud and its labels."""
        return [(self.topic, POINTCLOUD2), (f"{LABEL_TOPIC_PREFIX}/stereo", POINTCLOUD2)]

    def _failure_threshold(self, fraction: np.ndarray) -> np.ndarray:
        index = np.clip(
            ((1.0 - fraction) * len(self._pattern_sorted)).astype(int),
            0,
            len(self._pattern_sorted) - 1,
        )
        return np.where(fraction <= 0.0, np.inf, self._pattern_sorted[index])

    def sees_its_world(self, world_T_sensor: np.ndarray) -> np.ndarray:
        """Outside the sewer (the seabed, pipes and nets)."""
        return ~self.world.inside_sewer(world_T_sensor[:, :3, 3])

    def render(self, world_T_sensor: np.ndarray, stamp_ns: int) -> Rendered | None:
        """One cloud, or None when fewer than ``min_points`` pixels match."""
        cfg = self.cfg
        if not self.sees_its_world(world_T_sensor[None])[0]:
            return None
        rotation, origin = world_T_sensor[:3, :3], world_T_sensor[:3, 3]
        hits = self.world.scene.cast(origin, rotate(self.unit_rays, rotation))
        depth_all = hits.t * self.unit_rays[:, 2]
        idx = np.flatnonzero(
            hits.hit & (depth_all > cfg.min_range_m) & (depth_all < cfg.max_range_m)
        )
        depth, points, label = depth_all[idx], hits.points[idx], hits.label[idx]
        # Texture: weakly textured classes fail over a fraction of their surface, and every
        # class fails more as contrast fades towards the far end of the working range.
        fade = np.clip((depth - 0.6 * cfg.max_range_m) / (0.4 * cfg.max_range_m), 0.0, 1.0)
        weak = np.clip(1.0 - TEXTURE[label] / STRONG_TEXTURE, 0.0, 1.0)
        fraction = np.clip(cfg.low_texture_failure * weak + fade, 0.0, 1.0)
        matched = pattern(points, cfg.failure_blob_m) < self._failure_threshold(fraction)
        idx = idx[matched]
        # Matched only if the right camera sees the point and the lamp lights it.
        right_world = origin + rotation[:, 0] * cfg.baseline_m
        lamp_world = transform_points(world_T_sensor, np.asarray(cfg.light_position_m)[None])[0]
        scene = self.world.scene
        surface = hits.points[idx]
        idx = idx[~(scene.occluded(surface, right_world) | scene.occluded(surface, lamp_world))]
        if len(idx) < cfg.min_points:
            return None
        depth = depth_all[idx]
        fb = cfg.focal_px * cfg.baseline_m
        disparity = fb / depth + self.rng.normal(0.0, cfg.disparity_noise_px, len(idx))
        if cfg.disparity_step_px > 0.0:
            disparity = np.round(disparity / cfg.disparity_step_px) * cfg.disparity_step_px
        keep = disparity > fb / cfg.max_range_m
        # The right image must contain the match too.
        keep &= self.pixels[idx, 0] - disparity >= 0.0
        idx, disparity, depth = idx[keep], disparity[keep], depth[keep]
        p_sensor = self.rays_z1[idx] * (fb / disparity)[:, None]
        true_sensor = self.rays_z1[idx] * depth[:, None]
        normals_sensor = rotate(hits.normals[idx], rotation.T)
        albedo = surface_colour(hits.points[idx], hits.label[idx])
        radiance = lit_radiance(
            albedo, true_sensor, normals_sensor, np.asarray(cfg.light_position_m), self.water
        )
        rgb8 = to_srgb8(white_balanced(radiance, self.water, cfg.exposure)).astype(np.uint32)
        packed = (rgb8[:, 0] << 16) | (rgb8[:, 1] << 8) | rgb8[:, 2]
        cloud = np.zeros(len(idx), dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("rgb", "<f4")])
        cloud["x"], cloud["y"], cloud["z"] = p_sensor.T
        cloud["rgb"] = packed.astype("<u4").view("<f4")
        label, instance = hits.label[idx], hits.instance[idx]
        messages = [
            (self.topic, POINTCLOUD2, array_to_pointcloud2(cloud, stamp_ns, self.frame_id)),
            (
                f"{LABEL_TOPIC_PREFIX}/stereo",
                POINTCLOUD2,
                label_cloud(p_sensor, label, instance, stamp_ns, self.frame_id),
            ),
        ]
        structure = np.isin(
            label, [LabelClass.PIPE, LabelClass.VALVE, LabelClass.ELBOW, LabelClass.TEE]
        )
        preview = {"points": p_sensor, "rgb": rgb8.astype(np.uint8), "label": label}
        return Rendered(
            messages, preview, float(structure.mean()) + float(np.any(label == LabelClass.VALVE))
        )

    def write_preview(self, preview: Any, path: Path) -> None:
        """Top view of the cloud in its own colours beside its labels."""
        from sim.sensors.previews import save_cloud_preview

        save_cloud_preview(
            preview["points"],
            preview["rgb"],
            preview["label"],
            path,
            "Simulated stereo cloud (stereo frame, seen from above)",
        )
