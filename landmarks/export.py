"""Exporters of a :class:`LandmarkMap`: ``map.geojson``, ``inventory.csv`` and ``map.ply``.

- GeoJSON: a FeatureCollection of points, pipe runs (LineString) and net panels (Polygon when
  the panel's extent is known, else a null geometry with the plane in the properties). By
  default coordinates are the local ``map`` frame, ENU metres ``[x east, y north, z up]``,
  which RFC 7946 does not foresee: the top-level ``infraslam`` member says so. With a
  :class:`GeoOrigin` (the geodetic position of the map origin) coordinates are converted
  through the WGS84 local tangent plane at that origin to ``[lon, lat, height]``, standard
  GeoJSON.
- CSV: one row per landmark (points, pipe runs, panels) with position, 1-sigma, observation
  count and the class attributes.
- PLY: a coloured point cloud (open3d): point landmarks, pipe runs sampled along their axis,
  panels sampled over their extent.

Panel extent convention (the one ``landmarks.map`` measures the extent in):
``size_m = (width, height)`` along ``u = normal x h`` and ``v = normal x u``, where the helper
``h`` is z up, or x east when the panel is within ~25 degrees of horizontal; centred on
``center_world``.
"""

from __future__ import annotations

import csv
import io
import json
import os
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np

from landmarks.types import MAP_SCHEMA, LandmarkMap, MapPoint, NetPanel, PipeRun
from slam.runfolder import atomic_temp_path, atomic_write_json, atomic_write_text

ExportFormat = Literal["geojson", "csv", "ply"]
EXPORT_FILES: dict[str, str] = {"geojson": "map.geojson", "csv": "inventory.csv", "ply": "map.ply"}

# One colour per landmark class (RGB 0-1), shared by the PLY, the report plots and rerun.
CLASS_COLORS: dict[str, tuple[float, float, float]] = {
    "valve": (0.89, 0.10, 0.11),
    "elbow": (1.00, 0.50, 0.00),
    "tee": (0.60, 0.31, 0.64),
    "pipe_end": (0.65, 0.34, 0.16),
    "hole": (0.12, 0.47, 0.71),
    "defect": (0.97, 0.51, 0.75),
    "pipe_run": (0.90, 0.80, 0.10),
    "panel": (0.30, 0.69, 0.29),
}

_WGS84_A = 6378137.0
_WGS84_E2 = 6.69437999014e-3


@dataclass(frozen=True)
class GeoOrigin:
    """Geodetic position of the ``map`` origin: WGS84 latitude / longitude (degrees) and
    ellipsoidal height (m)."""

    lat_deg: float
    lon_deg: float
    height_m: float = 0.0


def _ecef(lat: float, lon: float, height: float) -> np.ndarray:
    n = _WGS84_A / np.sqrt(1.0 - _WGS84_E2 * np.sin(lat) ** 2)
    return np.array([
        (n + height) * np.cos(lat) * np.cos(lon),
        (n + height) * np.cos(lat) * np.sin(lon),
        (n * (1.0 - _WGS84_E2) + height) * np.sin(lat),
    ])


def _ecef_R_enu(lat: float, lon: float) -> np.ndarray:
    """Columns: the east, north and up unit vectors at (lat, lon) in ECEF."""
    sl, cl, sp, cp = np.sin(lon), np.cos(lon), np.sin(lat), np.cos(lat)
    return np.array([[-sl, -sp * cl, cp * cl], [cl, -sp * sl, cp * sl], [0.0, cp, sp]])


def enu_to_geodetic(p_enu: np.ndarray, origin: GeoOrigin) -> np.ndarray:
    """(N, 3) ENU metres about ``origin`` -> (N, 3) [lon deg, lat deg, height m] (WGS84)."""
    lat0, lon0 = np.radians(origin.lat_deg), np.radians(origin.lon_deg)
    p_ecef = _ecef(lat0, lon0, origin.height_m) + np.asarray(p_enu, float).reshape(-1, 3) @ \
        _ecef_R_enu(lat0, lon0).T
    x, y, z = p_ecef.T
    lon = np.arctan2(y, x)
    p = np.hypot(x, y)
    lat = np.arctan2(z, p * (1.0 - _WGS84_E2))
    for _ in range(6):  # fixed point on latitude; converges to < 1e-12 rad near the surface
        n = _WGS84_A / np.sqrt(1.0 - _WGS84_E2 * np.sin(lat) ** 2)
        height = p / np.cos(lat) - n
        lat = np.arctan2(z, p * (1.0 - _WGS84_E2 * n / (n + height)))
    n = _WGS84_A / np.sqrt(1.0 - _WGS84_E2 * np.sin(lat) ** 2)
    height = p / np.cos(lat) - n
    return np.column_stack([np.degrees(lon), np.degrees(lat), height])


def sigma_m(covariance: np.ndarray | None) -> float | None:
    """The 3-D RMS position sigma ``sqrt(trace P)`` of a covariance (None without one)."""
    return None if covariance is None else float(np.sqrt(np.trace(covariance)))


def panel_corners(panel: NetPanel) -> np.ndarray | None:
    """(4, 3) corners of a panel with a known extent, counter-clockwise about its normal."""
    if panel.center_world is None or panel.size_m is None:
        return None
    u, v = panel.axes_world()
    half_w, half_h = panel.size_m[0] / 2.0, panel.size_m[1] / 2.0
    center = np.asarray(panel.center_world, float)
    return np.array([center + su * half_w * u + sv * half_h * v
                     for su, sv in ((-1, -1), (1, -1), (1, 1), (-1, 1))])


def panel_anchor(panel: NetPanel) -> np.ndarray:
    """The panel's centre, or the point of its plane nearest the origin when unknown."""
    if panel.center_world is not None:
        return np.asarray(panel.center_world, float)
    normal = np.asarray(panel.normal_world, float)
    return normal * panel.distance_m / float(normal @ normal)


def _point_feature(point: MapPoint) -> tuple[dict[str, Any], dict[str, Any]]:
    geometry = {"type": "Point", "coordinates": np.asarray(point.p_world, float)}
    properties = {"id": point.id, "class": str(point.kind), "observations": point.observations,
                  "sigma_m": sigma_m(point.covariance), "attributes": point.attributes}
    return geometry, properties


def _run_feature(run: PipeRun) -> tuple[dict[str, Any], dict[str, Any]]:
    geometry = {"type": "LineString", "coordinates": [np.asarray(run.p0_world, float),
                                                      np.asarray(run.p1_world, float)]}
    properties = {"id": run.id, "class": "pipe_run", "observations": run.observations,
                  "diameter_m": run.diameter_m, "length_m": run.length_m,
                  "end0": str(run.end0), "end1": str(run.end1), "node0": run.node0,
                  "node1": run.node1}
    return geometry, properties


def _panel_feature(panel: NetPanel) -> tuple[dict[str, Any] | None, dict[str, Any]]:
    corners = panel_corners(panel)
    # A GeoJSON polygon ring closes on its first position.
    geometry = None if corners is None else {"type": "Polygon",
                                             "coordinates": [[*corners, corners[0]]]}
    properties = {"id": panel.id, "class": "panel", "observations": panel.observations,
                  "normal_world": np.asarray(panel.normal_world, float).tolist(),
                  "distance_m": panel.distance_m, "size_m": panel.size_m}
    return geometry, properties


def _convert(coordinates: Any, origin: GeoOrigin | None) -> Any:
    if isinstance(coordinates, np.ndarray):
        position = coordinates if origin is None else enu_to_geodetic(coordinates, origin)[0]
        return [float(v) for v in position]
    return [_convert(c, origin) for c in coordinates]


def map_to_geojson(landmark_map: LandmarkMap, origin: GeoOrigin | None = None) -> dict[str, Any]:
    """The GeoJSON FeatureCollection of a map (local ENU metres unless ``origin`` is given)."""
    features = []
    parts = [
        *(_point_feature(p) for p in landmark_map.points),
        *(_run_feature(r) for r in landmark_map.pipe_runs),
        *(_panel_feature(p) for p in landmark_map.planes),
    ]
    for geometry, properties in parts:
        if geometry is not None:
            geometry = {**geometry, "coordinates": _convert(geometry["coordinates"], origin)}
        features.append({"type": "Feature", "id": properties["id"], "geometry": geometry,
                         "properties": properties})
    if origin is None:
        coordinates = ("local ENU metres [x east, y north, z up] in the map frame, not WGS84 "
                       "longitude/latitude")
    else:
        coordinates = ("WGS84 [longitude deg, latitude deg, ellipsoidal height m], converted "
                       "from the local ENU map frame through the tangent plane at the origin")
    return {
        "type": "FeatureCollection",
        "infraslam": {
            "schema": MAP_SCHEMA,
            "frame": "map",
            "coordinates": coordinates,
            "origin": None if origin is None else {"lat_deg": origin.lat_deg,
                                                   "lon_deg": origin.lon_deg,
                                                   "height_m": origin.height_m},
        },
        "features": features,
    }


INVENTORY_COLUMNS = ("id", "class", "x_m", "y_m", "z_m", "sigma_m", "observations",
                     "valve_type", "diameter_m", "length_m", "end0", "end1", "node0", "node1",
                     "attributes")


def inventory_rows(landmark_map: LandmarkMap) -> list[dict[str, Any]]:
    """One row per landmark (points, runs at their midpoint, panels at their anchor).

    ``sigma_m`` is ``sqrt(trace P)`` (for a run, the larger of its two ends);
    ``diameter_m`` is the pipe or hole diameter; other attributes go to ``attributes`` as JSON.
    """
    rows = []
    for point in landmark_map.points:
        attributes = dict(point.attributes)
        rows.append({
            "id": point.id, "class": str(point.kind), "position": point.p_world,
            "sigma_m": sigma_m(point.covariance), "observations": point.observations,
            "valve_type": attributes.pop("valve_type", None),
            "diameter_m": attributes.pop("diameter_m", None), "attributes": attributes,
        })
    for run in landmark_map.pipe_runs:
        sigmas = [s for s in (sigma_m(run.covariance0), sigma_m(run.covariance1)) if s is not None]
        rows.append({
            "id": run.id, "class": "pipe_run",
            "position": (np.asarray(run.p0_world, float) + np.asarray(run.p1_world, float)) / 2,
            "sigma_m": max(sigmas) if sigmas else None, "observations": run.observations,
            "diameter_m": run.diameter_m, "length_m": run.length_m, "end0": str(run.end0),
            "end1": str(run.end1), "node0": run.node0, "node1": run.node1,
            "attributes": {"p0_world": np.asarray(run.p0_world, float).tolist(),
                           "p1_world": np.asarray(run.p1_world, float).tolist()},
        })
    for panel in landmark_map.planes:
        rows.append({
            "id": panel.id, "class": "panel", "position": panel_anchor(panel),
            "sigma_m": None, "observations": panel.observations,
            "attributes": {"normal_world": np.asarray(panel.normal_world, float).tolist(),
                           "distance_m": panel.distance_m, "size_m": panel.size_m},
        })
    for row in rows:
        x, y, z = (float(v) for v in np.asarray(row.pop("position"), float))
        row.update({"x_m": x, "y_m": y, "z_m": z})
    return rows


def format_inventory(landmark_map: LandmarkMap) -> str:
    """The ``inventory.csv`` text (empty cells for values a class does not have)."""
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=INVENTORY_COLUMNS, lineterminator="\n")
    writer.writeheader()
    for row in inventory_rows(landmark_map):
        cells = {k: ("" if v is None else v) for k, v in row.items()}
        cells["attributes"] = json.dumps(row["attributes"], sort_keys=True)
        writer.writerow(cells)
    return buffer.getvalue()


def map_cloud(landmark_map: LandmarkMap, step_m: float = 0.05) -> tuple[np.ndarray, np.ndarray]:
    """(N, 3) points and (N, 3) RGB colours: landmarks, runs every ``step_m``, panel grids."""
    chunks: list[tuple[np.ndarray, str]] = [
        (np.asarray(p.p_world, float).reshape(1, 3), str(p.kind)) for p in landmark_map.points
    ]
    for run in landmark_map.pipe_runs:
        count = max(2, int(np.ceil(run.length_m / step_m)) + 1)
        t = np.linspace(0.0, 1.0, count)[:, None]
        p0, p1 = np.asarray(run.p0_world, float), np.asarray(run.p1_world, float)
        chunks.append((p0 + t * (p1 - p0), "pipe_run"))
    for panel in landmark_map.planes:
        if panel.size_m is None or panel.center_world is None:
            continue
        u, v = panel.axes_world()
        su = np.arange(-panel.size_m[0] / 2, panel.size_m[0] / 2 + 1e-9, 4 * step_m)
        sv = np.arange(-panel.size_m[1] / 2, panel.size_m[1] / 2 + 1e-9, 4 * step_m)
        grid_u, grid_v = (g.reshape(-1, 1) for g in np.meshgrid(su, sv))
        chunks.append((np.asarray(panel.center_world, float) + grid_u * u + grid_v * v, "panel"))
    if not chunks:
        return np.zeros((0, 3)), np.zeros((0, 3))
    points = np.vstack([c for c, _ in chunks])
    colors = np.vstack([np.tile(CLASS_COLORS[k], (len(c), 1)) for c, k in chunks])
    return points, colors


_EMPTY_PLY = (
    "ply\nformat binary_little_endian 1.0\nelement vertex 0\nproperty double x\n"
    "property double y\nproperty double z\nproperty uchar red\nproperty uchar green\n"
    "property uchar blue\nend_header\n"
)


def write_ply(landmark_map: LandmarkMap, path: str | Path, step_m: float = 0.05) -> Path:
    """Write the coloured cloud of :func:`map_cloud` as a binary PLY (atomically)."""
    import open3d as o3d  # heavy import kept out of the module import

    path = Path(path)
    points, colors = map_cloud(landmark_map, step_m)
    if len(points) == 0:
        # open3d refuses to write an empty cloud; a map with no landmarks (a run whose
        # frontends confirmed nothing) still gets its file, with the header of the same layout.
        return atomic_write_text(path, _EMPTY_PLY)
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    cloud.colors = o3d.utility.Vector3dVector(colors)
    # open3d picks the format from the extension, so the temporary name must end in .ply.
    tmp = atomic_temp_path(path).with_suffix(".tmp.ply")
    try:
        if not o3d.io.write_point_cloud(str(tmp), cloud, write_ascii=False):
            raise OSError(f"{path}: open3d could not write the point cloud")
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    return path


def export_map(
    landmark_map: LandmarkMap,
    out_dir: str | Path,
    formats: Iterable[ExportFormat] = ("geojson", "csv", "ply"),
    origin: GeoOrigin | None = None,
) -> list[Path]:
    """Write the chosen exports into ``out_dir`` under their run-folder names."""
    out_dir = Path(out_dir)
    written = []
    for fmt in formats:
        if fmt not in EXPORT_FILES:
            raise ValueError(f"export format {fmt!r}: expected one of {sorted(EXPORT_FILES)}")
        path = out_dir / EXPORT_FILES[fmt]
        if fmt == "geojson":
            written.append(atomic_write_json(path, map_to_geojson(landmark_map, origin)))
        elif fmt == "csv":
            written.append(atomic_write_text(path, format_inventory(landmark_map)))
        else:
            written.append(write_ply(landmark_map, path))
    return written
