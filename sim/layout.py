"""The ground-truth world: a pipe field on a seabed, a fish-farm net panel, a sewer segment.

The world is a :class:`landmarks.types.LandmarkMap` (schema ``infraslam.map/1``, written as
``ground_truth/map.json``) plus a :class:`Seabed`. Everything is deterministic from the seed.

What the ground-truth map holds (ENU ``map`` frame, metres; ``observations`` 0, covariances
null):

- ``points``: every pipe network node and every point feature.
  - ``valve-N`` (kind ``valve``): ``valve_type`` ``"2way"`` | ``"3way"``, ``axis_world`` (unit
    vector of the straight-through flow axis, seed 000's valve vector), ``handle_world`` (unit
    vector of the quarter-turn lever: along the axis when open, across when closed),
    ``diameter_m``. A 3-way valve joins three runs (the third port is perpendicular).
  - ``elbow-N``: ``angle_rad`` (deflection, pi/2 or pi/4), ``diameter_m``; the point is the
    intersection of the two run axes.
  - ``tee-N``: ``diameter_m`` (through pipe), ``branch_diameter_m``.
  - ``end-N`` (kind ``pipe_end``): ``diameter_m``; the capped end of an axis, or the sewer mouth
    and far end.
  - ``hole-N``: ``diameter_m``, ``panel`` (the plane id); the centre lies on the panel plane.
  - ``defect-N``: ``defect_type`` (``joint`` | ``crack`` | ``fracture`` | ``surface_damage`` |
    ``deposit``, seed 002's classes), ``pipe`` (run id), ``size_m``; joints lie on the axis (the
    centre of the joint ring), wall defects on the inner wall at ``clock_rad`` (angle about the
    axis from the top, positive towards +y of the pipe frame).
- ``pipe_runs``: straight runs between nodes, ``node0``/``node1`` naming the point at each
  end (so runs + points form the pipe network graph) and ``end0``/``end1`` its kind.
  Pipe-field runs lie on the seabed: node heights are the seabed height plus the radius, so
  runs span hollows and are half-buried on crests (a real seabed). ``sewer-0`` is the in-pipe
  segment (inner diameter 0.457 m), axis horizontal.
- ``planes``: ``panel-0``, the vertical net: ``normal_world . p = distance_m``, the normal
  facing the approaching vehicle, ``center_world``, ``size_m`` (width, height). In-panel axes:
  ``u = normalize(z_up x normal)`` (width), ``v = normal x u`` (height, up).

Rendering parameters that are not map content (net cell size, twine, billowing; sewer
ovality and joint spacing) are in ``config.sim.world``.
"""

from __future__ import annotations

import math
import zlib
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from frontends.observations import PipeEnd, PointKind
from landmarks.types import LandmarkMap, MapPoint, NetPanel, PipeRun
from sim.config import WorldConfig


def stream(seed: int, name: str) -> np.random.Generator:
    """An independent random stream per subsystem, so switching one part on or off (a fault,
    the sensors) never changes what another part draws."""
    return np.random.default_rng([int(seed) & 0xFFFFFFFF, zlib.crc32(name.encode())])


@dataclass(frozen=True)
class Rock:
    """A half-buried rock: centre on the seabed surface; round, or (a ridge) ``elongation``
    times longer than wide along the horizontal ``heading_rad`` (from x)."""

    center_world: np.ndarray  # (3,)
    radius_m: float
    elongation: float = 1.0
    heading_rad: float = 0.0


@dataclass(frozen=True)
class Seabed:
    """Seabed height ``z(x, y) = z_m + sum_k a_k sin(k_k . (x, y) + phi_k)`` plus rocks."""

    z_m: float
    amplitudes_m: np.ndarray  # (K,)
    wavevectors: np.ndarray  # (K, 2) rad/m
    phases: np.ndarray  # (K,)
    rocks: tuple[Rock, ...] = field(default_factory=tuple)

    def height(self, x: np.ndarray | float, y: np.ndarray | float) -> np.ndarray:
        """Seabed height at ``x, y`` (broadcasting), without rocks."""
        x = np.asarray(x, dtype=float)
        y = np.asarray(y, dtype=float)
        arg = x[..., None] * self.wavevectors[:, 0] + y[..., None] * self.wavevectors[:, 1]
        return self.z_m + np.sum(self.amplitudes_m * np.sin(arg + self.phases), axis=-1)


@dataclass(frozen=True)
class World:
    """The ground truth: the landmark map and the seabed."""

    map: LandmarkMap
    seabed: Seabed

    def point(self, point_id: str) -> MapPoint:
        """The map point with this id."""
        for point in self.map.points:
            if point.id == point_id:
                return point
        raise KeyError(f"ground truth has no point {point_id!r}")

    def run(self, run_id: str) -> PipeRun:
        """The pipe run with this id."""
        for run in self.map.pipe_runs:
            if run.id == run_id:
                return run
        raise KeyError(f"ground truth has no pipe run {run_id!r}")


def inside_pipe(run: PipeRun, p_world: np.ndarray, margin_m: float = 0.0) -> np.ndarray:
    """Whether points (N, 3) are inside the bore of ``run`` (radius minus ``margin_m``)."""
    return inside_bores(
        run.p0_world,
        run.direction_world,
        run.length_m,
        run.diameter_m / 2 - margin_m,
        np.atleast_2d(np.asarray(p_world, dtype=float)),
    )


def inside_bores(
    p0_world: np.ndarray,
    axis_world: np.ndarray,
    length_m: np.ndarray | float,
    radius_m: np.ndarray | float,
    p_world: np.ndarray,
) -> np.ndarray:
    """Whether points are inside straight bores from ``p0_world`` along unit ``axis_world``
    ((..., 3)), ``length_m`` long, ``radius_m`` wide ((...)), broadcast against ``p_world``
    (..., 3): many points in one bore, or one point in many."""
    rel = p_world - p0_world
    along = np.einsum("...i,...i->...", rel, axis_world)
    radial = np.linalg.norm(rel - along[..., None] * axis_world, axis=-1)
    return (along >= 0.0) & (along <= length_m) & (radial < radius_m)


def stack_bores(runs: Sequence[PipeRun]) -> tuple[np.ndarray, ...]:
    """The bores of ``runs`` stacked for ``inside_bores``: starts and unit axes (K, 3),
    lengths and radii (K,); K may be 0."""
    return (
        np.array([run.p0_world for run in runs], float).reshape(-1, 3),
        np.array([run.direction_world for run in runs], float).reshape(-1, 3),
        np.array([run.length_m for run in runs], float),
        np.array([run.diameter_m / 2 for run in runs], float),
    )


def _make_seabed(
    cfg: WorldConfig, rng: np.random.Generator, ripple_rng: np.random.Generator
) -> Seabed:
    waves = 6
    base_k = 2.0 * math.pi / cfg.seabed.relief_wavelength_m
    magnitudes = base_k * rng.uniform(0.6, 1.6, waves)
    angles = rng.uniform(0.0, 2.0 * math.pi, waves)
    # Equal amplitudes with sum of squares 2 sigma^2: the relief has standard deviation sigma.
    amplitudes = np.full(waves, cfg.seabed.relief_amplitude_m * math.sqrt(2.0 / waves))
    wavevectors = np.column_stack([magnitudes * np.cos(angles), magnitudes * np.sin(angles)])
    phases = rng.uniform(0.0, 2.0 * math.pi, waves)
    if cfg.seabed.ripple_amplitude_m > 0.0:
        # Sand ripples: a few short waves within ~10 deg of one crest direction (their own
        # stream, so switching them on leaves every other draw as it was).
        k = 2.0 * math.pi / cfg.seabed.ripple_wavelength_m * ripple_rng.uniform(0.85, 1.15, 3)
        angle = ripple_rng.uniform(0.0, math.pi) + ripple_rng.normal(0.0, 0.15, 3)
        amplitude = cfg.seabed.ripple_amplitude_m * math.sqrt(2.0 / 3.0)
        amplitudes = np.r_[amplitudes, np.full(3, amplitude)]
        wavevectors = np.r_[wavevectors, np.column_stack([k * np.cos(angle), k * np.sin(angle)])]
        phases = np.r_[phases, ripple_rng.uniform(0.0, 2.0 * math.pi, 3)]
    return Seabed(cfg.seabed.z_m, amplitudes, wavevectors, phases)


class _NetworkBuilder:
    """Builds the pipe network node by node (turtle style) so elbow angles stay exact while
    run lengths vary with the seed."""

    def __init__(self, seabed: Seabed, rng: np.random.Generator, jitter: float) -> None:
        self.seabed = seabed
        self.rng = rng
        self.jitter = jitter
        self.points: list[MapPoint] = []
        self.runs: list[PipeRun] = []
        self._xy: dict[str, np.ndarray] = {}
        self._counts: dict[str, int] = {}

    def _new_id(self, prefix: str) -> str:
        number = self._counts.get(prefix, 0)
        self._counts[prefix] = number + 1
        return f"{prefix}-{number}"

    def node(
        self, prefix: str, kind: PointKind, xy: np.ndarray, diameter_m: float, **attributes
    ) -> str:
        """Add a node resting on the seabed; returns its id."""
        node_id = self._new_id(prefix)
        z = float(self.seabed.height(xy[0], xy[1])) + diameter_m / 2
        self._xy[node_id] = np.asarray(xy, dtype=float)
        self.points.append(
            MapPoint(
                node_id,
                kind,
                np.array([xy[0], xy[1], z]),
                attributes={"diameter_m": diameter_m, **attributes},
            )
        )
        return node_id

    def toward(self, from_id: str, heading_rad: float, length_m: float) -> np.ndarray:
        """The xy reached from a node along a heading, with the seeded length jitter."""
        length = length_m * (1.0 + self.rng.uniform(-self.jitter, self.jitter))
        return self._xy[from_id] + length * np.array([math.cos(heading_rad), math.sin(heading_rad)])

    def run(self, node0: str, node1: str, diameter_m: float) -> None:
        """A straight run between two nodes."""
        points = {p.id: p for p in self.points}
        self.runs.append(
            PipeRun(
                id=self._new_id("run"),
                p0_world=points[node0].p_world.copy(),
                p1_world=points[node1].p_world.copy(),
                diameter_m=diameter_m,
                end0=_END_OF[points[node0].kind],
                end1=_END_OF[points[node1].kind],
                node0=node0,
                node1=node1,
            )
        )


_END_OF = {
    PointKind.VALVE: PipeEnd.VALVE,
    PointKind.ELBOW: PipeEnd.ELBOW,
    PointKind.TEE: PipeEnd.TEE,
    PointKind.PIPE_END: PipeEnd.END,
}


def _unit(heading_rad: float) -> list[float]:
    # Rounded so axis-aligned vectors are exact (no 6e-17 components in map.json).
    return [round(math.cos(heading_rad), 12) + 0.0, round(math.sin(heading_rad), 12) + 0.0, 0.0]


def _handle(heading_rad: float, rng: np.random.Generator) -> list[float]:
    # A quarter-turn lever: along the flow axis when open, across it when closed.
    is_open = bool(rng.integers(2))
    return _unit(heading_rad if is_open else heading_rad + math.pi / 2)


def _pipe_field(b: _NetworkBuilder, cfg: WorldConfig) -> None:
    trunk, branch, spur = (
        cfg.pipes.trunk_diameter_m,
        cfg.pipes.branch_diameter_m,
        cfg.pipes.spur_diameter_m,
    )
    east, north, northeast, northwest = 0.0, math.pi / 2, math.pi / 4, 3 * math.pi / 4
    end_a = b.node("end", PointKind.PIPE_END, np.array([-0.5, 0.0]), trunk)
    valve_a = b.node(
        "valve",
        PointKind.VALVE,
        b.toward(end_a, east, 2.5),
        trunk,
        valve_type="2way",
        axis_world=_unit(east),
        handle_world=_handle(east, b.rng),
    )
    tee_a = b.node(
        "tee", PointKind.TEE, b.toward(valve_a, east, 2.0), trunk, branch_diameter_m=branch
    )
    elbow_a = b.node(
        "elbow", PointKind.ELBOW, b.toward(tee_a, east, 4.0), trunk, angle_rad=math.pi / 2
    )
    tee_b = b.node(
        "tee", PointKind.TEE, b.toward(elbow_a, north, 2.5), trunk, branch_diameter_m=spur
    )
    elbow_b = b.node(
        "elbow", PointKind.ELBOW, b.toward(tee_b, north, 2.5), trunk, angle_rad=math.pi / 4
    )
    end_b = b.node("end", PointKind.PIPE_END, b.toward(elbow_b, northeast, 1.8), trunk)
    for node0, node1 in (
        (end_a, valve_a),
        (valve_a, tee_a),
        (tee_a, elbow_a),
        (elbow_a, tee_b),
        (tee_b, elbow_b),
        (elbow_b, end_b),
    ):
        b.run(node0, node1, trunk)
    # Branch from the first tee through a 3-way valve: one port on to a 45 degree elbow, one west.
    valve_b = b.node(
        "valve",
        PointKind.VALVE,
        b.toward(tee_a, north, 2.5),
        branch,
        valve_type="3way",
        axis_world=_unit(north),
        handle_world=_handle(north, b.rng),
    )
    elbow_c = b.node(
        "elbow", PointKind.ELBOW, b.toward(valve_b, north, 2.0), branch, angle_rad=math.pi / 4
    )
    end_c = b.node("end", PointKind.PIPE_END, b.toward(elbow_c, northwest, 1.5), branch)
    elbow_d = b.node(
        "elbow", PointKind.ELBOW, b.toward(valve_b, math.pi, 2.5), branch, angle_rad=math.pi / 2
    )
    end_d = b.node("end", PointKind.PIPE_END, b.toward(elbow_d, north, 2.5), branch)
    for node0, node1 in (
        (tee_a, valve_b),
        (valve_b, elbow_c),
        (elbow_c, end_c),
        (valve_b, elbow_d),
        (elbow_d, end_d),
    ):
        b.run(node0, node1, branch)
    # Spur from the second tee, heading west, capped.
    end_e = b.node("end", PointKind.PIPE_END, b.toward(tee_b, math.pi, 1.8), spur)
    b.run(tee_b, end_e, spur)


def _net(
    cfg: WorldConfig, seabed: Seabed, rng: np.random.Generator
) -> tuple[NetPanel, list[MapPoint]]:
    net = cfg.net
    cx, cy = net.center_m
    width, height = net.size_m
    # The panel is vertical along x, facing -y (towards the pipe field and the vehicle).
    normal = np.array([0.0, -1.0, 0.0])
    bottom = float(seabed.height(cx, cy)) + net.bottom_above_seabed_m
    center = np.array([cx, cy, bottom + height / 2])
    panel = NetPanel(
        "panel-0", normal, float(normal @ center), center_world=center, size_m=(width, height)
    )
    u, v = panel.axes_world()
    holes: list[MapPoint] = []
    for index in range(net.hole_count):
        diameter = float(rng.uniform(*net.hole_diameter_m))
        # Spread holes over the width (one per column band) so a pass sees them in turn.
        band = (index + rng.uniform(0.2, 0.8)) / max(net.hole_count, 1) - 0.5
        offset_u = band * (width - 2 * diameter)
        offset_v = rng.uniform(-0.2, 0.2) * (height - 2 * diameter)
        holes.append(
            MapPoint(
                f"hole-{index}",
                PointKind.HOLE,
                center + offset_u * u + offset_v * v,
                attributes={"diameter_m": diameter, "panel": panel.id},
            )
        )
    return panel, holes


_WALL_DEFECTS = ("crack", "fracture", "surface_damage", "deposit")


def _sewer(
    cfg: WorldConfig, seabed: Seabed, rng: np.random.Generator, first_end: int
) -> tuple[list[MapPoint], PipeRun]:
    sewer = cfg.sewer
    radius = sewer.inner_diameter_m / 2
    x0, y0 = sewer.mouth_m
    z = float(seabed.height(x0, y0)) + radius
    mouth = np.array([x0, y0, z])
    far = mouth + np.array([sewer.length_m, 0.0, 0.0])
    diameter = sewer.inner_diameter_m
    ends = [
        MapPoint(
            f"end-{first_end}", PointKind.PIPE_END, mouth, attributes={"diameter_m": diameter}
        ),
        MapPoint(
            f"end-{first_end + 1}", PointKind.PIPE_END, far, attributes={"diameter_m": diameter}
        ),
    ]
    run = PipeRun(
        "sewer-0",
        mouth.copy(),
        far.copy(),
        diameter,
        PipeEnd.END,
        PipeEnd.END,
        ends[0].id,
        ends[1].id,
    )
    defects: list[MapPoint] = []
    for along in np.arange(sewer.joint_spacing_m, sewer.length_m, sewer.joint_spacing_m):
        defects.append(
            MapPoint(
                f"defect-{len(defects)}",
                PointKind.DEFECT,
                mouth + np.array([along, 0.0, 0.0]),
                attributes={"defect_type": "joint", "pipe": run.id, "size_m": 0.02},
            )
        )
    for _ in range(sewer.defect_count):
        along = rng.uniform(0.8, sewer.length_m - 0.3)
        clock = rng.uniform(-math.pi, math.pi)
        # Pipe frame: x along the axis, z up; the clock angle turns from the top towards +y.
        wall = np.array([along, -radius * math.sin(clock), radius * math.cos(clock)])
        kind = _WALL_DEFECTS[int(rng.integers(len(_WALL_DEFECTS)))]
        defects.append(
            MapPoint(
                f"defect-{len(defects)}",
                PointKind.DEFECT,
                mouth + wall,
                attributes={
                    "defect_type": kind,
                    "pipe": run.id,
                    "clock_rad": clock,
                    "size_m": float(rng.uniform(*sewer.defect_size_m)),
                },
            )
        )
    return ends + defects, run


def _segment_distance_xy(points_xy: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    ab = b[:2] - a[:2]
    t = np.clip(((points_xy - a[:2]) @ ab) / max(ab @ ab, 1e-12), 0.0, 1.0)
    return np.linalg.norm(points_xy - (a[:2] + t[:, None] * ab), axis=1)


def _clear_of_structures(
    xy: np.ndarray, clear: float, runs: list[PipeRun], panel: NetPanel
) -> bool:
    """Whether ``xy`` is at least ``clear`` from every pipe's surface and from the net's line."""
    near_run = any(
        _segment_distance_xy(xy[None], r.p0_world, r.p1_world)[0] < clear + r.diameter_m / 2
        for r in runs
    )
    u, _ = panel.axes_world()
    half = panel.size_m[0] / 2 * u[:2]
    near_net = (
        _segment_distance_xy(
            xy[None], panel.center_world - np.r_[half, 0], panel.center_world + np.r_[half, 0]
        )[0]
        < clear
    )
    return not (near_run or near_net)


def _rock_field(runs: list[PipeRun]) -> tuple[np.ndarray, np.ndarray]:
    """The xy box rocks are scattered over: the pipe field and 2 m around it."""
    all_xy = np.array([[*r.p0_world[:2]] for r in runs] + [[*r.p1_world[:2]] for r in runs])
    return all_xy.min(axis=0) - 2.0, all_xy.max(axis=0) + 2.0


def _rocks(
    cfg: WorldConfig, seabed: Seabed, runs: list[PipeRun], panel: NetPanel, rng: np.random.Generator
) -> tuple[Rock, ...]:
    low, high = _rock_field(runs)
    rocks: list[Rock] = []
    # Rejection sampling; bounded so an over-full field cannot loop forever.
    for _ in range(50 * max(cfg.seabed.rock_count, 1)):
        if len(rocks) == cfg.seabed.rock_count:
            break
        xy = rng.uniform(low, high)
        radius = float(rng.uniform(*cfg.seabed.rock_radius_m))
        if _clear_of_structures(xy, cfg.seabed.rock_clearance_m + radius, runs, panel):
            rocks.append(Rock(np.array([xy[0], xy[1], float(seabed.height(*xy))]), radius))
    return tuple(rocks)


def _ridges(
    cfg: WorldConfig, seabed: Seabed, runs: list[PipeRun], panel: NetPanel, rng: np.random.Generator
) -> tuple[Rock, ...]:
    """Elongated half-buried rocks (ridges, ledges) of any heading, as ``_rocks`` places the
    round ones: the shapes a pipe detector must learn are not pipes."""
    low, high = _rock_field(runs)
    ridges: list[Rock] = []
    for _ in range(50 * max(cfg.seabed.ridge_count, 1)):
        if len(ridges) == cfg.seabed.ridge_count:
            break
        xy = rng.uniform(low, high)
        radius = float(rng.uniform(*cfg.seabed.ridge_width_m)) / 2
        elongation = float(rng.uniform(*cfg.seabed.ridge_elongation))
        heading = float(rng.uniform(0.0, math.pi))
        # Clear along its whole axis (with the meshes' 1.2 radius jitter), so ridges may lie
        # beside a pipe as close as round rocks do.
        axis = np.array([math.cos(heading), math.sin(heading)])
        along = np.linspace(-1.2, 1.2, 25)[:, None] * radius * elongation * axis
        clear = cfg.seabed.rock_clearance_m + 1.2 * radius
        if all(_clear_of_structures(p, clear, runs, panel) for p in xy + along):
            centre = np.array([xy[0], xy[1], float(seabed.height(*xy))])
            ridges.append(Rock(centre, radius, elongation, heading))
    return tuple(ridges)


def build_world(cfg: WorldConfig, seed: int) -> World:
    """The ground-truth world for a seed."""
    rng = stream(seed, "world")
    seabed = _make_seabed(cfg, rng, stream(seed, "ripples"))
    builder = _NetworkBuilder(seabed, rng, cfg.pipes.length_jitter)
    _pipe_field(builder, cfg)
    panel, holes = _net(cfg, seabed, rng)
    end_count = len([p for p in builder.points if p.kind == PointKind.PIPE_END])
    sewer_points, sewer_run = _sewer(cfg, seabed, rng, first_end=end_count)
    runs = [*builder.runs, sewer_run]
    seabed = Seabed(
        seabed.z_m,
        seabed.amplitudes_m,
        seabed.wavevectors,
        seabed.phases,
        _rocks(cfg, seabed, runs, panel, rng)
        + _ridges(cfg, seabed, runs, panel, stream(seed, "ridges")),
    )
    landmark_map = LandmarkMap(
        points=[*builder.points, *holes, *sewer_points], pipe_runs=runs, planes=[panel]
    )
    return World(landmark_map, seabed)
