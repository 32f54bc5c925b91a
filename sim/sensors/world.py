"""The whole ground-truth world as one labelled ray-casting scene: seabed with relief and rocks,
the pipe network, the net panels and the sewer (inside and out), all in the ENU map frame.

One scene for every sensor: a sonar ping near the sewer sees its outside, a LiDAR scan out of
its mouth sees the seabed, as they would in the water.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from landmarks.types import LandmarkMap, PipeRun
from sim.config import WorldConfig
from sim.layout import Seabed, inside_bores, stack_bores
from sim.sensors.config import WorldMeshConfig
from sim.sensors.labels import LabelClass
from sim.sensors.meshes import Mesh, ellipsoid, grid_triangles
from sim.sensors.scene import LabelledScene
from sim.sensors.world_net import net_panel_mesh, panel_holes
from sim.sensors.world_pipes import add_pipe_network
from sim.sensors.world_sewer import SewerGeometry, sewer_meshes

SEWER_PREFIX = "sewer"


@dataclass
class SimWorld:
    """The scene plus what the sensors need to know about where they are."""

    scene: LabelledScene
    gt_map: LandmarkMap
    sewer_runs: list[int]  # indices into gt_map.pipe_runs

    @cached_property
    def _sewer_bores(self) -> tuple[np.ndarray, ...]:
        """The sewer bores stacked for ``inside_bores``."""
        return stack_bores([self.gt_map.pipe_runs[i] for i in self.sewer_runs])

    def inside_sewer(self, p_world: np.ndarray) -> np.ndarray:
        """Mask of the points (N, 3) inside the bore of a sewer run."""
        p_world = np.atleast_2d(np.asarray(p_world, float))
        # Every point against every bore in one go: (N, 1, 3) against (K, 3).
        return inside_bores(*self._sewer_bores, p_world[:, None, :]).any(axis=1)


def sewer_run_indices(gt_map: LandmarkMap) -> list[int]:
    """The indices of the sewer runs among ``gt_map.pipe_runs``."""
    return [i for i, r in enumerate(gt_map.pipe_runs) if r.id.startswith(SEWER_PREFIX)]


def unmeshed_world(gt_map: LandmarkMap) -> SimWorld:
    """The world without its meshes (an empty scene): enough to plan the frames of a mission
    (where each sensor sees its world) when other processes render them."""
    return SimWorld(LabelledScene(), gt_map, sewer_run_indices(gt_map))


def _layout_bounds(gt_map: LandmarkMap) -> tuple[np.ndarray, np.ndarray]:
    corners = [p.p_world for p in gt_map.points]
    corners += [r.p0_world for r in gt_map.pipe_runs] + [r.p1_world for r in gt_map.pipe_runs]
    corners += [p.center_world for p in gt_map.planes if p.center_world is not None]
    if not corners:
        raise ValueError("ground-truth map is empty: nothing to build a world from")
    xy = np.asarray(corners, float)[:, :2]
    return xy.min(axis=0), xy.max(axis=0)


def seabed_mesh(
    seabed: Seabed,
    low: np.ndarray,
    high: np.ndarray,
    cell_m: float,
    bedded: list[tuple[PipeRun, float]],
) -> Mesh:
    """The seabed height field over the rectangle ``low``-``high`` (x, y), lowered under each
    ``(run, outer radius)`` in ``bedded`` so the relief never pokes into that pipe's bore
    (the pipe lies in its own trench)."""
    xs = np.arange(low[0], high[0] + cell_m, cell_m)
    ys = np.arange(low[1], high[1] + cell_m, cell_m)
    X, Y = np.meshgrid(xs, ys, indexing="ij")
    vertices = np.stack([X, Y, seabed.height(X, Y)], -1).reshape(-1, 3)
    for run, outer_radius in bedded:
        p0, axis = np.asarray(run.p0_world, float), run.direction_world
        along = np.clip((vertices - p0) @ axis, 0.0, run.length_m)
        nearest = p0 + along[:, None] * axis
        under = np.hypot(*(vertices[:, :2] - nearest[:, :2]).T) < outer_radius + cell_m
        vertices[under, 2] = np.minimum(vertices[under, 2], nearest[under, 2] - outer_radius - 0.01)
    return Mesh(vertices, grid_triangles(len(xs), len(ys), wrap=False))


def outer_radius(run: PipeRun, layout: WorldConfig, mesh_cfg: WorldMeshConfig) -> float:
    """Outer radius of a sewer run: the widest inner radius (ovality) plus the wall."""
    return run.diameter_m / 2 * (1 + layout.sewer.ovality / 2) + mesh_cfg.sewer_wall_m


def build_world(
    gt_map: LandmarkMap,
    seabed: Seabed,
    layout: WorldConfig,
    mesh_cfg: WorldMeshConfig,
    rng: np.random.Generator,
    threads: int = 0,
) -> SimWorld:
    """Mesh the layout (``layout`` holds its rendering parameters: net cell, twine, billowing,
    sewer ovality and joint spacing) into one labelled scene."""
    scene = LabelledScene(threads)
    low, high = _layout_bounds(gt_map)
    margin = mesh_cfg.seabed_margin_m
    sewer_runs = sewer_run_indices(gt_map)
    bedded = [
        (gt_map.pipe_runs[i], outer_radius(gt_map.pipe_runs[i], layout, mesh_cfg))
        for i in sewer_runs
    ]
    scene.add(
        seabed_mesh(seabed, low - margin, high + margin, mesh_cfg.seabed_cell_m, bedded),
        LabelClass.SEABED,
    )
    for index, rock in enumerate(seabed.rocks):
        # Half-buried: the centre is on the seabed, the lower half is hidden under it.
        radii = rock.radius_m * rng.uniform(0.7, 1.2, 3) * np.array([rock.elongation, 1.0, 1.0])
        c, s = np.cos(rock.heading_rad), np.sin(rock.heading_rad)
        world_R_rock = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        mesh = ellipsoid(
            rock.center_world, radii, world_R_rock, rings=8, segments=14, roughness=0.15, rng=rng
        )
        scene.add(mesh, LabelClass.ROCK, index + 1)
    field_runs = [i for i in range(len(gt_map.pipe_runs)) if i not in sewer_runs]
    add_pipe_network(scene, gt_map, field_runs, mesh_cfg.pipe_segments)
    for index, panel in enumerate(gt_map.planes):
        mesh = net_panel_mesh(
            panel,
            panel_holes(gt_map, panel),
            layout.net.cell_size_m,
            layout.net.twine_diameter_m,
            layout.net.deformation_m,
        )
        scene.add(mesh, LabelClass.NET, index + 1)
    for (run, radius), index in zip(bedded, sewer_runs, strict=True):
        geometry = SewerGeometry(
            ovality=layout.sewer.ovality,
            joint_spacing_m=layout.sewer.joint_spacing_m,
            joint_gap_m=mesh_cfg.sewer_joint_gap_m,
            joint_depth_m=mesh_cfg.sewer_joint_depth_m,
            outer_radius_m=radius,
            facets=mesh_cfg.sewer_facets,
            ring_step_m=mesh_cfg.sewer_ring_step_m,
            defect_size_m=float(np.mean(layout.sewer.defect_size_m)),
        )
        items = sewer_meshes(run, index, gt_map, geometry)
        for mesh, labels, instances in items:
            scene.add(mesh, labels, instances)
    return SimWorld(scene, gt_map, sewer_runs)
