"""Forward monocular camera at the net (seed 003).

The scene behind and around the net (seabed, water) is ray-cast on a coarse pixel grid, rays
passing through the twine; the twine itself, one to two pixels wide at working range, is drawn
per pixel from the same geometry as the net mesh (``world_net.twine_coverage``), anti-aliased,
which one ray per pixel cannot do (it breaks the twines into dashes). The image is formed as
in ``sim.sensors.optics``: the lamp lights the dark twine against the bright open water
behind the net (daylight from above, so the background brightens upwards) and against the
seabed, which daylight lights too (``daylight_irradiance``: seed 003's dark net on a light
background); red fades first with range, the haze tends to the open water's colour (far
seabed fades into it), the lamp's cone and the lens vignette light the frame unevenly; then
optical blur and sensor noise.

Messages: ``sensor_msgs/Image`` rgb8 on ``cfg.mission.topics.camera_image`` and its
``sensor_msgs/CameraInfo`` (plumb_bob, no distortion) on ``camera_info``, frame ``camera``
(optical RDF). Labels: ``/sim/labels/camera`` mono8 class mask (net twine, hole outlines) and
``/sim/labels/camera_holes`` JSON hole boxes (see ``sim.sensors.labels``).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from sim.config import WorldConfig
from sim.sensors.appearance import surface_colour
from sim.sensors.base import IMAGE, Rendered, SimSensor
from sim.sensors.config import CameraConfig, WaterOpticsConfig
from sim.sensors.labels import LABEL_TOPIC_PREFIX, LabelClass
from sim.sensors.optics import Daylight, lit_radiance, to_srgb8, veil
from sim.sensors.vectors import rotate
from sim.sensors.world import SimWorld
from sim.sensors.world_net import (
    billowed,
    hole_tables,
    panel_frame,
    panel_holes,
    twine_coverage,
)
from slam.mission import array_to_image, header, typestore

CAMERA_INFO = "sensor_msgs/msg/CameraInfo"
STRING = "std_msgs/msg/String"
PANEL_MARGIN_M = 0.3  # the optical axis may miss the panel by this much and still render
DAYLIGHT_GAIN = 3.5  # open water behind the net relative to the veil colour (daylight from above)
HOLE_OUTLINE_POINTS = 32
BACKGROUND_STRIDE = 4  # the scene behind the net is ray-cast every n-th pixel
NET_PASSES = 3  # a background ray continues through at most this many twines
NET_STEP_M = 1e-3  # restart a ray this far past the twine it met
# A pixel is labelled twine when twine covers more than this fraction of it (a 2.5 mm twine
# still covers a third of a pixel at 4 m).
NET_MASK_COVERAGE = 0.25


class CameraSensor(SimSensor):
    """A pinhole camera looking along its optical +z."""

    frame_id = "camera"

    def __init__(
        self,
        world: SimWorld,
        cfg: CameraConfig,
        water: WaterOpticsConfig,
        layout: WorldConfig,
        topics: tuple[str, str],
        rng: np.random.Generator,
    ) -> None:
        super().__init__(world, cfg.rate_hz, rng)
        self.cfg = cfg
        self.water = water
        self.layout = layout
        self._tables: dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
        self.image_topic, self.info_topic = topics
        self.focal_px = cfg.width_px / 2 / np.tan(cfg.horizontal_fov_rad / 2)
        self.K = np.array(
            [
                [self.focal_px, 0.0, cfg.width_px / 2],
                [0.0, self.focal_px, cfg.height_px / 2],
                [0.0, 0.0, 1.0],
            ]
        )
        U, V = np.meshgrid(np.arange(cfg.width_px) + 0.5, np.arange(cfg.height_px) + 0.5)
        rays = np.stack(
            [
                (U - self.K[0, 2]) / self.focal_px,
                (V - self.K[1, 2]) / self.focal_px,
                np.ones_like(U),
            ],
            -1,
        ).reshape(-1, 3)
        self.rays = (rays / np.linalg.norm(rays, axis=1, keepdims=True)).astype(np.float32)
        half = BACKGROUND_STRIDE // 2
        self.coarse_shape = U[half::BACKGROUND_STRIDE, half::BACKGROUND_STRIDE].shape
        self.coarse_rays = self._coarse(self.rays).astype(np.float64)
        radius2 = ((U - self.K[0, 2]) ** 2 + (V - self.K[1, 2]) ** 2) / (
            self.K[0, 2] ** 2 + self.K[1, 2] ** 2
        )
        self.vignette = (1.0 - cfg.vignetting * radius2).reshape(-1, 1).astype(np.float32)

    def connections(self) -> list[tuple[str, str]]:
        """Image, camera info and the two label topics."""
        return [
            (self.image_topic, IMAGE),
            (self.info_topic, CAMERA_INFO),
            (f"{LABEL_TOPIC_PREFIX}/camera", IMAGE),
            (f"{LABEL_TOPIC_PREFIX}/camera_holes", STRING),
        ]

    def sees_its_world(self, world_T_sensor: np.ndarray) -> np.ndarray:
        """Where the optical axis meets a net panel (within ``PANEL_MARGIN_M`` of its edge)
        less than ``max_range_m`` ahead."""
        origin, axis = world_T_sensor[:, :3, 3], world_T_sensor[:, :3, 2]
        seen = np.zeros(len(world_T_sensor), bool)
        for panel in self.world.gt_map.planes:
            if panel.size_m is None:
                continue
            centre, u, v, n = panel_frame(panel)
            along = axis @ n
            facing = np.abs(along) >= 1e-6
            t = np.divide((centre - origin) @ n, along, out=np.zeros_like(along), where=facing)
            q = origin + t[:, None] * axis - centre
            seen |= (
                facing
                & (t > 0.0)
                & (t < self.cfg.max_range_m)
                & (np.abs(q @ u) < panel.size_m[0] / 2 + PANEL_MARGIN_M)
                & (np.abs(q @ v) < panel.size_m[1] / 2 + PANEL_MARGIN_M)
            )
        return seen

    def render(self, world_T_sensor: np.ndarray, stamp_ns: int) -> Rendered | None:
        """One frame, only when a net panel is in front within ``max_range_m``."""
        cfg = self.cfg
        if not self.sees_its_world(world_T_sensor[None])[0]:
            return None
        rotation, origin = world_T_sensor[:3, :3], world_T_sensor[:3, 3]
        directions_world = rotate(self.rays, rotation.astype(np.float32))
        linear, t_background = self._background(world_T_sensor)
        mask = np.zeros(len(self.rays), np.uint8)
        net = self.layout.net
        for panel in self.world.gt_map.planes:
            if panel.size_m is None:
                continue
            holes = panel_holes(self.world.gt_map, panel)
            if panel.id not in self._tables:
                self._tables[panel.id] = hole_tables(
                    panel, holes, net.cell_size_m, margin_cells=1.5
                )
            coverage, t_net, in_hole = twine_coverage(
                panel,
                holes,
                self._tables[panel.id],
                net.cell_size_m,
                net.twine_diameter_m,
                net.deformation_m,
                origin,
                directions_world,
                1.0 / self.focal_px,
            )
            in_front = t_net < t_background
            coverage = np.where(in_front, coverage, 0.0).astype(np.float32)
            twine = self._twine_radiance(panel, world_T_sensor, t_net)
            linear += coverage[:, None] * (twine - linear)
            mask[coverage > NET_MASK_COVERAGE] = LabelClass.NET
            # Hole pixels: the whole outline, ragged twine ends included.
            mask[in_front & (in_hole >= 0)] = LabelClass.HOLE
        linear *= self.vignette
        image = linear.reshape(cfg.height_px, cfg.width_px, 3)
        if cfg.blur_px > 0.0:
            image = cv2.GaussianBlur(image, (0, 0), cfg.blur_px)
        noise = self.rng.standard_normal(image.shape, dtype=np.float32)
        noise *= np.float32(cfg.pixel_noise)
        image += noise
        rgb8 = to_srgb8(image)
        mask = mask.reshape(cfg.height_px, cfg.width_px)
        holes_json = self._hole_boxes(world_T_sensor)
        messages = [
            (self.image_topic, IMAGE, array_to_image(rgb8, "rgb8", stamp_ns, self.frame_id)),
            (self.info_topic, CAMERA_INFO, self._camera_info(stamp_ns)),
            (
                f"{LABEL_TOPIC_PREFIX}/camera",
                IMAGE,
                array_to_image(mask, "mono8", stamp_ns, self.frame_id),
            ),
            (
                f"{LABEL_TOPIC_PREFIX}/camera_holes",
                STRING,
                typestore(2).types[STRING](data=json.dumps({"holes": holes_json})),
            ),
        ]
        preview = {"image": rgb8, "mask": mask, "holes": holes_json}
        # The preview keeps the frame where holes fill most of the image (close, centred).
        return Rendered(messages, preview, float(np.mean(mask == LabelClass.HOLE)))

    def _coarse(self, values: np.ndarray) -> np.ndarray:
        """The coarse-grid samples of a full-resolution per-pixel array."""
        cfg, half = self.cfg, BACKGROUND_STRIDE // 2
        grid = values.reshape(cfg.height_px, cfg.width_px, *values.shape[1:])
        return grid[half::BACKGROUND_STRIDE, half::BACKGROUND_STRIDE].reshape(-1, *values.shape[1:])

    def _upsample(self, coarse: np.ndarray, interpolation: int = cv2.INTER_LINEAR) -> np.ndarray:
        """A coarse-grid array back to one value per pixel."""
        cfg = self.cfg
        grid = coarse.reshape(*self.coarse_shape, *coarse.shape[1:]).astype(np.float32)
        full = cv2.resize(grid, (cfg.width_px, cfg.height_px), interpolation=interpolation)
        return full.reshape(cfg.width_px * cfg.height_px, *coarse.shape[1:])

    def _twine_radiance(
        self, panel: Any, world_T_sensor: np.ndarray, t_net: np.ndarray
    ) -> np.ndarray:
        """Radiance of the twine (per pixel) where the net would be: lamp light varies
        smoothly over the panel, so it is shaded on the coarse grid and upsampled."""
        rotation, origin = world_T_sensor[:3, :3], world_T_sensor[:3, 3]
        t = self._coarse(t_net)
        t = np.where(np.isfinite(t), t, self.cfg.max_range_m)
        p_sensor = self.coarse_rays * t[:, None]
        normal_world = panel_frame(panel)[3]
        normal = rotation.T @ normal_world
        if normal[2] > 0.0:  # facing the camera
            normal, normal_world = -normal, -normal_world
        albedo = surface_colour(
            rotate(p_sensor, rotation) + origin, np.full(len(t), LabelClass.NET)
        )
        radiance = lit_radiance(
            albedo,
            p_sensor,
            np.broadcast_to(normal, p_sensor.shape),
            np.asarray(self.cfg.lamp_position_m),
            self.water,
            self._daylight(
                np.full(len(t), normal_world[2]), rotate(self.coarse_rays, rotation)[:, 2]
            ),
        )
        return self._upsample(radiance)

    def _open_water(self, skyward: np.ndarray) -> np.ndarray:
        """Radiance (N, 3) of open water along rays whose world direction has the vertical
        component ``skyward`` (N,): the veil colour brightened by daylight, more upwards."""
        return (
            veil(np.full(len(skyward), np.inf), self.water)
            * (DAYLIGHT_GAIN * (0.55 + 0.45 * skyward))[:, None]
        )

    def _daylight(self, normal_up: np.ndarray, skyward: np.ndarray) -> Daylight:
        """Daylight at surfaces whose normal (facing the camera) has the vertical component
        ``normal_up`` (N,), seen along rays with the vertical component ``skyward`` (N,): a
        level surface gets the full ``daylight_irradiance``, a vertical one half (the sky
        above it), an overhang none."""
        irradiance = self.cfg.daylight_irradiance * (0.5 + 0.5 * np.asarray(normal_up))
        return Daylight(irradiance, self._open_water(skyward))

    def _background(self, world_T_sensor: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Radiance (N, 3) and depth (N,) of everything but the net twine: ray-cast on a
        coarse pixel grid through the net (rays that meet twine continue past it), then
        upsampled; the scene behind the net is smooth, the twine is drawn analytically."""
        cfg = self.cfg
        rotation, origin = world_T_sensor[:3, :3], world_T_sensor[:3, 3]
        rays = self.coarse_rays
        directions = rotate(rays, rotation)
        hits = self.world.scene.cast(origin, directions)
        travelled = np.zeros(len(rays))
        for _ in range(NET_PASSES):
            through = np.flatnonzero(hits.label == LabelClass.NET)
            if len(through) == 0:
                break
            travelled[through] += hits.t[through] + NET_STEP_M
            again = self.world.scene.cast(
                origin + travelled[through, None] * directions[through], directions[through]
            )
            for name in ("t", "points", "normals", "label", "instance"):
                getattr(hits, name)[through] = getattr(again, name)
        t = np.where(hits.hit, hits.t + travelled, np.inf)
        linear = np.empty((len(rays), 3))
        hit = np.flatnonzero(hits.hit)
        albedo = surface_colour(hits.points[hit], hits.label[hit])
        linear[hit] = lit_radiance(
            albedo,
            rays[hit] * t[hit, None],
            rotate(hits.normals[hit], rotation.T),
            np.asarray(cfg.lamp_position_m),
            self.water,
            self._daylight(hits.normals[hit, 2], directions[hit, 2]),
        )
        miss = np.flatnonzero(~hits.hit)
        linear[miss] = self._open_water(directions[miss, 2])
        return self._upsample(linear), self._upsample(t, cv2.INTER_NEAREST)

    def _hole_boxes(self, world_T_sensor: np.ndarray) -> list[dict[str, Any]]:
        """Pixel boxes of the holes whose centre is in front of the camera and in the image
        (the outline where the billowed net puts it; ``p_camera`` is the map's centre, on the
        panel's plane)."""
        sensor_T_world = np.linalg.inv(world_T_sensor)
        boxes: list[dict[str, Any]] = []
        for panel in self.world.gt_map.planes:
            if panel.size_m is None:
                continue
            for index, hole_centre, radius in panel_holes(self.world.gt_map, panel):
                box = self._project_outline(sensor_T_world, panel, hole_centre, radius)
                if box is None:
                    continue
                p_camera = sensor_T_world[:3, :3] @ hole_centre + sensor_T_world[:3, 3]
                boxes.append(
                    {
                        "id": self.world.gt_map.points[index].id,
                        "instance": index + 1,
                        "box": box,
                        "diameter_m": 2.0 * radius,
                        "p_camera": p_camera.round(4).tolist(),
                    }
                )
        return boxes

    def _project_outline(
        self, sensor_T_world: np.ndarray, panel: Any, centre: np.ndarray, radius: float
    ) -> list[float] | None:
        """Pixel box of a hole outline on the billowed net; None unless its centre is in
        front and in the image."""
        _, u, v, _ = panel_frame(panel)
        angle = np.linspace(0.0, 2.0 * np.pi, HOLE_OUTLINE_POINTS, endpoint=False)
        outline = centre + radius * (np.cos(angle)[:, None] * u + np.sin(angle)[:, None] * v)
        on_net = billowed(panel, np.vstack([centre, outline]), self.layout.net.deformation_m)
        points = on_net @ sensor_T_world[:3, :3].T + sensor_T_world[:3, 3]
        if np.any(points[:, 2] <= 0.05):
            return None
        pixels = points[:, :2] / points[:, 2:] * self.focal_px + self.K[:2, 2]
        w, h = self.cfg.width_px, self.cfg.height_px
        if not (0.0 <= pixels[0, 0] < w and 0.0 <= pixels[0, 1] < h):
            return None
        low = np.clip(pixels[1:].min(axis=0), 0.0, [w, h])
        high = np.clip(pixels[1:].max(axis=0), 0.0, [w, h])
        return [round(float(x), 1) for x in (*low, *high)]

    def _camera_info(self, stamp_ns: int) -> Any:
        types = typestore(2).types
        K = self.K
        P = np.hstack([K, np.zeros((3, 1))])
        return types[CAMERA_INFO](
            header=header(stamp_ns, self.frame_id),
            height=self.cfg.height_px,
            width=self.cfg.width_px,
            distortion_model="plumb_bob",
            d=np.zeros(5),
            k=K.reshape(-1),
            r=np.eye(3).reshape(-1),
            p=P.reshape(-1),
            binning_x=0,
            binning_y=0,
            roi=types["sensor_msgs/msg/RegionOfInterest"](
                x_offset=0, y_offset=0, height=0, width=0, do_rectify=False
            ),
        )

    def write_preview(self, preview: Any, path: Path) -> None:
        """The frame with its hole boxes, beside the label mask."""
        from sim.sensors.previews import save_camera_preview

        save_camera_preview(preview["image"], preview["mask"], preview["holes"], path)
