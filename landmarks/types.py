"""Landmark types and the map document (``map.json``), shared by the backend, the simulator's
ground truth and the evaluation.

Schema ``infraslam.map/1`` (all positions in the ENU ``map`` frame, metres)::

    {
      "schema": "infraslam.map/1",
      "frame": "map",
      "points": [{"id": "valve-3", "kind": "valve", "p_world": [x, y, z],
                  "covariance": [[...3x3...]] | null, "observations": 12,
                  "attributes": {...}}],
      "pipe_runs": [{"id": "run-1", "p0_world": [...], "p1_world": [...],
                     "end0": "elbow", "end1": "cut", "node0": "elbow-2" | null,
                     "node1": null, "diameter_m": 0.219, "observations": 40,
                     "covariance0": 3x3 | null, "covariance1": 3x3 | null}],
      "planes": [{"id": "panel-0", "normal_world": [...], "distance_m": d,
                  "covariance": 3x3 | null, "observations": 8,
                  "center_world": [...] | null, "size_m": [w, h] | null}]
    }

Point attributes by kind: valve ``valve_type`` ("2way" | "3way"), ``axis_world`` (unit
vector), ``type_votes`` ({"2way": n, "3way": m}); hole ``diameter_m``, ``panel`` (plane id);
defect ``defect_type``. A pipe run's end kind is ``cut`` when no real end was ever seen there
(its along-axis position is then a lower bound of the run's extent). ``node0`` / ``node1``
name the point landmark at that end, which makes the runs and points a pipe network graph.
Ground-truth maps use the same schema with ``observations`` 0 and covariances null.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from frontends.observations import PipeEnd, PointKind

MAP_SCHEMA = "infraslam.map/1"


def _vec(value: Any) -> np.ndarray:
    return np.asarray(value, dtype=float).reshape(3)


def _cov_or_none(value: Any) -> np.ndarray | None:
    return None if value is None else np.asarray(value, dtype=float).reshape(3, 3)


def _json_cov(cov: np.ndarray | None) -> list[list[float]] | None:
    return None if cov is None else np.asarray(cov, dtype=float).tolist()


@dataclass
class MapPoint:
    """A point landmark: valve, elbow, tee, pipe end, hole or defect."""

    id: str
    kind: PointKind
    p_world: np.ndarray
    covariance: np.ndarray | None = None
    observations: int = 0
    attributes: dict[str, Any] = field(default_factory=dict)

    def to_json(self) -> dict[str, Any]:
        """The JSON object of this point."""
        return {
            "id": self.id,
            "kind": str(self.kind),
            "p_world": _vec(self.p_world).tolist(),
            "covariance": _json_cov(self.covariance),
            "observations": int(self.observations),
            "attributes": self.attributes,
        }

    @staticmethod
    def from_json(obj: dict[str, Any]) -> MapPoint:
        """Parse one entry of ``points``."""
        return MapPoint(
            id=str(obj["id"]),
            kind=PointKind(obj["kind"]),
            p_world=_vec(obj["p_world"]),
            covariance=_cov_or_none(obj.get("covariance")),
            observations=int(obj.get("observations", 0)),
            attributes=dict(obj.get("attributes", {})),
        )


@dataclass
class PipeRun:
    """A straight pipe run between two ends."""

    id: str
    p0_world: np.ndarray
    p1_world: np.ndarray
    diameter_m: float
    end0: PipeEnd = PipeEnd.CUT
    end1: PipeEnd = PipeEnd.CUT
    node0: str | None = None
    node1: str | None = None
    observations: int = 0
    covariance0: np.ndarray | None = None
    covariance1: np.ndarray | None = None

    @property
    def length_m(self) -> float:
        """Distance between the two ends."""
        return float(np.linalg.norm(_vec(self.p1_world) - _vec(self.p0_world)))

    @property
    def direction_world(self) -> np.ndarray:
        """Unit vector from end 0 to end 1."""
        delta = _vec(self.p1_world) - _vec(self.p0_world)
        return delta / max(np.linalg.norm(delta), 1e-12)

    def to_json(self) -> dict[str, Any]:
        """The JSON object of this run."""
        return {
            "id": self.id,
            "p0_world": _vec(self.p0_world).tolist(),
            "p1_world": _vec(self.p1_world).tolist(),
            "end0": str(self.end0),
            "end1": str(self.end1),
            "node0": self.node0,
            "node1": self.node1,
            "diameter_m": float(self.diameter_m),
            "observations": int(self.observations),
            "covariance0": _json_cov(self.covariance0),
            "covariance1": _json_cov(self.covariance1),
        }

    @staticmethod
    def from_json(obj: dict[str, Any]) -> PipeRun:
        """Parse one entry of ``pipe_runs``."""
        return PipeRun(
            id=str(obj["id"]),
            p0_world=_vec(obj["p0_world"]),
            p1_world=_vec(obj["p1_world"]),
            diameter_m=float(obj["diameter_m"]),
            end0=PipeEnd(obj.get("end0", "cut")),
            end1=PipeEnd(obj.get("end1", "cut")),
            node0=obj.get("node0"),
            node1=obj.get("node1"),
            observations=int(obj.get("observations", 0)),
            covariance0=_cov_or_none(obj.get("covariance0")),
            covariance1=_cov_or_none(obj.get("covariance1")),
        )


@dataclass
class NetPanel:
    """A net panel plane: ``normal_world . p = distance_m``, with an optional extent."""

    id: str
    normal_world: np.ndarray
    distance_m: float
    covariance: np.ndarray | None = None
    observations: int = 0
    center_world: np.ndarray | None = None
    size_m: tuple[float, float] | None = None

    def axes_world(self) -> tuple[np.ndarray, np.ndarray]:
        """The in-panel unit axes ``u`` (width) and ``v`` (height), with ``u x v = normal``.

        ``u`` is horizontal (``z_up x normal``) unless the panel is nearly horizontal, where
        ``x x normal`` is used instead; ``size_m`` is measured along these axes.
        """
        normal = _vec(self.normal_world)
        normal = normal / np.linalg.norm(normal)
        reference = np.array([0.0, 0.0, 1.0]) if abs(normal[2]) < 0.9 else np.array([1.0, 0, 0])
        u = np.cross(reference, normal)
        u /= np.linalg.norm(u)
        return u, np.cross(normal, u)

    def to_json(self) -> dict[str, Any]:
        """The JSON object of this panel."""
        return {
            "id": self.id,
            "normal_world": _vec(self.normal_world).tolist(),
            "distance_m": float(self.distance_m),
            "covariance": _json_cov(self.covariance),
            "observations": int(self.observations),
            "center_world": None if self.center_world is None else _vec(self.center_world).tolist(),
            "size_m": None if self.size_m is None else [float(v) for v in self.size_m],
        }

    @staticmethod
    def from_json(obj: dict[str, Any]) -> NetPanel:
        """Parse one entry of ``planes``."""
        center = obj.get("center_world")
        size = obj.get("size_m")
        return NetPanel(
            id=str(obj["id"]),
            normal_world=_vec(obj["normal_world"]),
            distance_m=float(obj["distance_m"]),
            covariance=_cov_or_none(obj.get("covariance")),
            observations=int(obj.get("observations", 0)),
            center_world=None if center is None else _vec(center),
            size_m=None if size is None else (float(size[0]), float(size[1])),
        )


@dataclass
class LandmarkMap:
    """The global map: point landmarks, pipe runs and net panels in the ``map`` frame."""

    points: list[MapPoint] = field(default_factory=list)
    pipe_runs: list[PipeRun] = field(default_factory=list)
    planes: list[NetPanel] = field(default_factory=list)

    def points_of(self, kind: PointKind | str) -> list[MapPoint]:
        """The point landmarks of one class."""
        kind = PointKind(kind)
        return [p for p in self.points if p.kind == kind]

    def to_json(self) -> dict[str, Any]:
        """The ``map.json`` document."""
        return {
            "schema": MAP_SCHEMA,
            "frame": "map",
            "points": [p.to_json() for p in self.points],
            "pipe_runs": [r.to_json() for r in self.pipe_runs],
            "planes": [p.to_json() for p in self.planes],
        }

    @staticmethod
    def from_json(obj: dict[str, Any], source: str = "map") -> LandmarkMap:
        """Parse a ``map.json`` document; ``source`` names it in errors."""
        if obj.get("schema") != MAP_SCHEMA:
            raise ValueError(f"{source}: expected schema {MAP_SCHEMA!r}, got {obj.get('schema')!r}")
        try:
            return LandmarkMap(
                points=[MapPoint.from_json(p) for p in obj.get("points", [])],
                pipe_runs=[PipeRun.from_json(r) for r in obj.get("pipe_runs", [])],
                planes=[NetPanel.from_json(p) for p in obj.get("planes", [])],
            )
        except (KeyError, ValueError, TypeError) as error:
            raise ValueError(f"{source}: malformed map entry ({error!r})") from None

    @staticmethod
    def load(path: str | Path) -> LandmarkMap:
        """Read a ``map.json`` file."""
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"{path}: map file not found")
        try:
            obj = json.loads(path.read_text())
        except json.JSONDecodeError as error:
            raise ValueError(f"{path}: not valid JSON ({error})") from None
        return LandmarkMap.from_json(obj, source=str(path))
