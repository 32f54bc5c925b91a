"""Map exporters: the GeoJSON, CSV and PLY files parse back to what the map holds."""

from __future__ import annotations

import csv
import json
import math

import numpy as np
import open3d as o3d
import pytest

from frontends.observations import PipeEnd, PointKind
from landmarks.export import (
    CLASS_COLORS,
    GeoOrigin,
    enu_to_geodetic,
    export_map,
    map_cloud,
    panel_corners,
)
from landmarks.types import LandmarkMap, MapPoint, NetPanel, PipeRun


@pytest.fixture
def landmark_map() -> LandmarkMap:
    return LandmarkMap(
        points=[
            MapPoint("valve-0", PointKind.VALVE, np.array([1.0, 2.0, -3.0]),
                     covariance=np.diag([0.01, 0.02, 0.01]), observations=7,
                     attributes={"valve_type": "3way", "axis_world": [0.0, 1.0, 0.0]}),
            MapPoint("hole-0", PointKind.HOLE, np.array([0.0, 5.0, -2.0]), observations=2,
                     attributes={"diameter_m": 0.12, "panel": "panel-0"}),
        ],
        pipe_runs=[PipeRun("run-0", np.array([0.0, 0.0, -3.0]), np.array([1.0, 0.0, -3.0]), 0.2,
                           PipeEnd.ELBOW, PipeEnd.CUT, observations=11)],
        planes=[
            NetPanel("panel-0", np.array([0.0, 1.0, 0.0]), 5.0, observations=4,
                     center_world=np.array([0.0, 5.0, -2.0]), size_m=(4.0, 2.0)),
            NetPanel("panel-1", np.array([1.0, 0.0, 0.0]), 9.0),  # no extent known
        ],
    )


def test_all_formats_round_trip(tmp_path, landmark_map):
    written = export_map(landmark_map, tmp_path)
    assert sorted(p.name for p in written) == ["inventory.csv", "map.geojson", "map.ply"]
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no temporaries left

    collection = json.loads((tmp_path / "map.geojson").read_text())
    assert collection["type"] == "FeatureCollection"
    assert "local ENU metres" in collection["infraslam"]["coordinates"]
    features = {f["id"]: f for f in collection["features"]}
    assert features["valve-0"]["geometry"] == {"type": "Point", "coordinates": [1.0, 2.0, -3.0]}
    assert features["valve-0"]["properties"]["sigma_m"] == pytest.approx(0.2)
    assert features["run-0"]["geometry"]["type"] == "LineString"
    ring = features["panel-0"]["geometry"]["coordinates"][0]
    assert len(ring) == 5 and ring[0] == ring[-1]
    assert np.allclose(np.array(ring[:4]) @ [0, 1, 0], 5.0)  # corners lie on the plane
    assert features["panel-1"]["geometry"] is None

    with (tmp_path / "inventory.csv").open() as handle:
        rows = {row["id"]: row for row in csv.DictReader(handle)}
    assert set(rows) == {"valve-0", "hole-0", "run-0", "panel-0", "panel-1"}
    assert rows["valve-0"]["valve_type"] == "3way"
    assert float(rows["valve-0"]["z_m"]) == -3.0
    assert int(rows["valve-0"]["observations"]) == 7
    assert json.loads(rows["valve-0"]["attributes"]) == {"axis_world": [0.0, 1.0, 0.0]}
    assert float(rows["hole-0"]["diameter_m"]) == 0.12
    assert rows["hole-0"]["sigma_m"] == ""
    assert float(rows["run-0"]["x_m"]) == 0.5 and rows["run-0"]["end1"] == "cut"
    assert float(rows["panel-1"]["x_m"]) == 9.0  # the plane point nearest the origin

    cloud = o3d.io.read_point_cloud(str(tmp_path / "map.ply"))
    points, colors = map_cloud(landmark_map)
    assert len(cloud.points) == len(points) > 2 + 21
    assert np.allclose(np.asarray(cloud.points), points)
    assert np.allclose(np.asarray(cloud.colors), colors, atol=1 / 255)  # stored as 8-bit
    assert np.allclose(colors[0], CLASS_COLORS["valve"])


def test_geodetic_conversion():
    equator = GeoOrigin(0.0, 0.0, 0.0)
    east, north = enu_to_geodetic(np.array([[1000.0, 0, 0], [0, 1000.0, 0]]), equator)
    assert east[0] == pytest.approx(math.degrees(1000.0 / 6378137.0), rel=1e-6)
    assert east[2] == pytest.approx(math.hypot(6378137.0, 1000.0) - 6378137.0, abs=1e-6)
    # Meridian radius of curvature at the equator: a (1 - e^2).
    assert north[1] == pytest.approx(math.degrees(1000.0 / (6378137.0 * (1 - 6.69437999014e-3))),
                                     rel=1e-6)
    origin = enu_to_geodetic(np.zeros(3), GeoOrigin(60.39, 5.32, 12.0))[0]
    assert origin == pytest.approx([5.32, 60.39, 12.0], abs=1e-9)


def test_geojson_with_origin_and_bad_format(tmp_path, landmark_map):
    export_map(landmark_map, tmp_path, ["geojson"], origin=GeoOrigin(60.0, 5.0, 0.0))
    collection = json.loads((tmp_path / "map.geojson").read_text())
    assert collection["infraslam"]["origin"] == {"lat_deg": 60.0, "lon_deg": 5.0, "height_m": 0.0}
    lon, lat, height = collection["features"][0]["geometry"]["coordinates"]
    assert lon > 5.0 and lat > 60.0 and height == pytest.approx(-3.0, abs=1e-3)
    with pytest.raises(ValueError, match="expected one of"):
        export_map(landmark_map, tmp_path, ["kml"])


def test_panel_corners_horizontal_panel():
    corners = panel_corners(NetPanel("p", np.array([0, 0, 2.0]), 2.0,
                                     center_world=np.array([0, 0, 1.0]), size_m=(2.0, 1.0)))
    # Horizontal (NetPanel.axes_world): u = east x z = south (width), v = z x south = east.
    assert np.allclose(corners[0], [-0.5, 1.0, 1.0])
    assert np.allclose(corners[2], [0.5, -1.0, 1.0])


def test_export_command(tmp_path, landmark_map):
    from typer.testing import CliRunner

    from slam.cli import app
    from slam.runfolder import atomic_write_json

    atomic_write_json(tmp_path / "map.json", landmark_map.to_json())
    result = CliRunner().invoke(app, ["export", str(tmp_path), "--format", "csv", "-o",
                                      str(tmp_path / "out")])
    assert result.exit_code == 0, result.output
    assert (tmp_path / "out" / "inventory.csv").read_text().count("\n") == 6  # header + 5
    result = CliRunner().invoke(app, ["export", str(tmp_path), "--origin", "60"])
    assert result.exit_code != 0 and "LAT,LON" in str(result.exception)


def test_geodetic_round_trip_at_high_latitude():
    from landmarks.export import _ecef, _ecef_R_enu

    origin = GeoOrigin(60.39, 5.32, 12.0)
    p_enu = np.array([[1234.0, -567.0, -89.0], [-20.0, 15.0, -300.0]])
    lon, lat, height = enu_to_geodetic(p_enu, origin).T
    lat0, lon0 = math.radians(origin.lat_deg), math.radians(origin.lon_deg)
    p_ecef = np.array([_ecef(math.radians(a), math.radians(o), h)
                       for a, o, h in zip(lat, lon, height, strict=True)])
    back = (p_ecef - _ecef(lat0, lon0, origin.height_m)) @ _ecef_R_enu(lat0, lon0)
    assert np.allclose(back, p_enu, atol=1e-6)


def test_an_empty_map_still_exports_every_file(tmp_path):
    written = export_map(LandmarkMap(), tmp_path)
    assert sorted(p.name for p in written) == ["inventory.csv", "map.geojson", "map.ply"]
    cloud = o3d.io.read_point_cloud(str(tmp_path / "map.ply"))
    assert len(cloud.points) == 0
    assert json.loads((tmp_path / "map.geojson").read_text())["features"] == []
