"""Map metrics against hand-computed small maps."""

from __future__ import annotations

import math

import numpy as np
import pytest

from eval.config import EvaluationConfig
from eval.map_metrics import (
    SEED000_COLUMNS,
    evaluate_map,
    format_table,
    gated_assignment,
    prf,
)
from frontends.observations import PipeEnd, PointKind
from landmarks.types import LandmarkMap, MapPoint, NetPanel, PipeRun

TEN_DEG = math.radians(10.0)
FIVE_DEG = math.radians(5.0)


def _valve(id_, p, valve_type, axis, cov=None):
    return MapPoint(
        id_, PointKind.VALVE, np.array(p, float), covariance=cov, observations=4,
        attributes={"valve_type": valve_type, "axis_world": list(axis)},
    )


def ground_truth() -> LandmarkMap:
    return LandmarkMap(
        points=[
            _valve("v0", (0, 0, 0), "2way", (1, 0, 0)),
            _valve("v1", (5, 0, 0), "3way", (0, 1, 0)),
            _valve("v2", (10, 0, 0), "2way", (0, 0, 1)),
            MapPoint("e0", PointKind.ELBOW, np.array([10.0, 0.0, 0.0])),
            MapPoint("h0", PointKind.HOLE, np.array([0, 3, 1.0]), attributes={"diameter_m": 0.2}),
        ],
        pipe_runs=[
            PipeRun("r0", np.zeros(3), np.array([10.0, 0, 0]), 0.2, PipeEnd.ELBOW, PipeEnd.ELBOW),
            PipeRun("r1", np.array([10.0, 0, 0]), np.array([10.0, 10, 0]), 0.2,
                    PipeEnd.ELBOW, PipeEnd.END),
        ],
        planes=[NetPanel("n0", np.array([1.0, 0, 0]), 5.0, center_world=np.array([5.0, 1, 0]),
                         size_m=(2.0, 2.0))],
    )


def estimate() -> LandmarkMap:
    return LandmarkMap(
        points=[
            _valve("a", (0.1, 0, 0), "2way", (math.cos(TEN_DEG), math.sin(TEN_DEG), 0),
                   cov=np.eye(3) * 0.01),
            _valve("b", (5, 0.2, 0), "3way", (0, 1, 0)),  # a second copy of v1: a duplicate
            _valve("c", (5.1, 0, 0), "2way", (0, -1, 0)),  # wrong type, axis sign flipped
            _valve("d", (20, 0, 0), "2way", (1, 0, 0)),  # false positive
            MapPoint("x", PointKind.ELBOW, np.array([10.0, 0.03, 0.04])),
            MapPoint("y", PointKind.HOLE, np.array([0, 3, 1.1]), attributes={"diameter_m": 0.15}),
        ],
        pipe_runs=[
            PipeRun("s0", np.array([0.05, 0.1, 0]), np.array([9.9, 0.1, 0]), 0.25,
                    PipeEnd.ELBOW, PipeEnd.ELBOW),
            PipeRun("s1", np.array([10.0, 2, 0]), np.array([10 + 6 * math.tan(FIVE_DEG), 8, 0]),
                    0.2, PipeEnd.CUT, PipeEnd.END),
            PipeRun("s2", np.array([30.0, 0, 0]), np.array([30.0, 5, 0]), 0.2),  # nowhere
        ],
        planes=[NetPanel("m0", -np.array([math.cos(math.radians(2)), math.sin(math.radians(2)), 0]),
                         -5.1)],
    )


@pytest.fixture(scope="module")
def result() -> dict:
    # Round-trip both maps through map.json to evaluate what the files hold.
    est = LandmarkMap.from_json(estimate().to_json())
    gt = LandmarkMap.from_json(ground_truth().to_json())
    return evaluate_map(est, gt, EvaluationConfig())


def test_valve_detection_scores_and_errors(result):
    valve = result["map"]["valve"]
    assert (valve["tp"], valve["fp"], valve["fn"]) == (2, 2, 1)
    assert valve["precision"] == pytest.approx(0.5)
    assert valve["recall"] == pytest.approx(2 / 3)
    assert valve["f1"] == pytest.approx(4 / 7)
    assert sorted(valve["pairs"]) == [["a", "v0"], ["c", "v1"]]
    assert valve["position_rmse_m"] == pytest.approx(0.1)
    assert valve["position_max_m"] == pytest.approx(0.1)
    assert valve["duplicates"] == 1
    assert valve["nees_mean"] == pytest.approx(1.0)  # only "a" has a covariance: 0.1^2/0.01
    assert valve["type_accuracy"] == pytest.approx(0.5)
    assert valve["axis_err_deg"]["mean"] == pytest.approx(5.0)  # 10 deg and 0 deg (sign-free)


def test_hole_size_and_elbow_position(result):
    assert result["map"]["hole"]["size_err_m"]["mean"] == pytest.approx(0.05)
    assert result["map"]["hole"]["position_mean_m"] == pytest.approx(0.1)
    assert result["map"]["elbow"]["position_rmse_m"] == pytest.approx(0.05)


def test_pipe_runs(result):
    pipes = result["pipes"]
    assert (pipes["tp"], pipes["fp"], pipes["fn"]) == (2, 1, 0)
    assert pipes["direction_err_deg"]["max"] == pytest.approx(5.0)
    assert pipes["direction_err_deg"]["mean"] == pytest.approx(2.5)
    assert pipes["lateral_err_m"]["max"] == pytest.approx(3 * math.tan(FIVE_DEG))
    # s1 has a cut end: only s0 against r0 has a length error.
    assert pipes["length_err_m"] == pytest.approx(
        {"count": 1, "rmse": 0.15, "mean": 0.15, "median": 0.15, "std": 0.0, "min": 0.15,
         "max": 0.15}
    )
    assert pipes["diameter_err_m"]["max"] == pytest.approx(0.05)
    assert pipes["coverage"] == pytest.approx((9.85 + 6.0) / 20.0)


def test_panels_compare_sign_free(result):
    panels = result["panels"]
    assert panels["tp"] == 1
    assert panels["normal_err_deg"]["mean"] == pytest.approx(2.0)
    # The true centre (5, 1, 0) against the plane n = (cos 2deg, sin 2deg, 0), d = 5.1.
    two = math.radians(2)
    expected = 5.1 - 5 * math.cos(two) - math.sin(two)
    assert panels["distance_err_m"]["mean"] == pytest.approx(expected)


def test_seed000_table(result):
    rows = {row["Info."]: row for row in result["seed000_table"]}
    assert list(rows) == ["Pipe", "Elbow", "Conn.", "Valve"]
    assert tuple(rows["Pipe"]) == SEED000_COLUMNS
    assert rows["Pipe"]["ΔV_Magnitude (cm)"] == pytest.approx(15.0)
    assert rows["Pipe"]["ΔV_Direction (°)"] == pytest.approx(2.5)
    assert rows["Elbow"]["ΔC_Point (cm)"] == pytest.approx(5.0)
    assert rows["Conn."]["ΔC_Point (cm)"] is None  # no tees in either map
    assert rows["Valve"]["ΔV_Direction (°)"] == pytest.approx(5.0)
    text = format_table(result["seed000_table"])
    assert text.splitlines()[0].split()[:2] == ["Info.", "ΔC_Point"]
    assert "15.00" in text


def test_assignment_beats_greedy_nearest():
    # Greedy nearest would give X the nearer A and leave Y without a partner.
    gt = LandmarkMap(points=[MapPoint("A", PointKind.TEE, np.zeros(3)),
                             MapPoint("B", PointKind.TEE, np.array([1.0, 0, 0]))])
    est = LandmarkMap(points=[MapPoint("X", PointKind.TEE, np.array([0.45, 0, 0])),
                              MapPoint("Y", PointKind.TEE, np.array([-0.3, 0, 0]))])
    config = EvaluationConfig(map_gate_m={**EvaluationConfig().map_gate_m, "tee": 0.6})
    tee = evaluate_map(est, gt, config)["map"]["tee"]
    assert sorted(tee["pairs"]) == [["X", "B"], ["Y", "A"]]
    assert tee["f1"] == 1.0


def test_empty_sides_and_missing_gate():
    gt = ground_truth()
    empty = evaluate_map(LandmarkMap(), gt)
    assert empty["map"]["valve"]["recall"] == 0.0
    assert empty["map"]["valve"]["position_rmse_m"] is None
    assert empty["pipes"]["f1"] == 0.0
    assert prf(0, 0, 0) == {"tp": 0, "fp": 0, "fn": 0, "precision": 1.0, "recall": 1.0, "f1": 1.0}
    assert gated_assignment(np.zeros((0, 3)), np.zeros((0, 3), bool)) == []
    config = EvaluationConfig(map_gate_m={"valve": 0.5})
    with pytest.raises(ValueError, match="no gate for class 'elbow'"):
        evaluate_map(estimate(), gt, config)


def test_transform_map_keeps_errors_and_moves_planes():
    from scipy.spatial.transform import Rotation

    from eval.map_metrics import transform_map

    ref_T_est = np.eye(4)
    ref_T_est[:3, :3] = Rotation.from_euler("z", 90, degrees=True).as_matrix()
    ref_T_est[:3, 3] = [1.0, 2.0, 3.0]
    moved_gt = transform_map(ground_truth(), ref_T_est)
    assert moved_gt.planes[0].distance_m == pytest.approx(7.0)  # n (0,1,0) . (1,7,3)
    assert np.allclose(moved_gt.points[0].attributes["axis_world"], [0.0, 1.0, 0.0])
    moved = evaluate_map(transform_map(estimate(), ref_T_est), moved_gt)
    original = evaluate_map(estimate(), ground_truth())
    for section, key in (("valve", "position_rmse_m"), ("valve", "axis_err_deg"),
                         ("valve", "nees_mean"), ("hole", "size_err_m")):
        assert moved["map"][section][key] == pytest.approx(original["map"][section][key])
    for section, key in (("pipes", "direction_err_deg"), ("pipes", "length_err_m"),
                         ("panels", "distance_err_m"), ("panels", "normal_err_deg")):
        assert moved[section][key] == pytest.approx(original[section][key])
    scaled = transform_map(estimate(), np.eye(4), scale=2.0)
    assert scaled.pipe_runs[0].length_m == pytest.approx(2 * estimate().pipe_runs[0].length_m)


def test_collinear_runs_pair_by_overlap():
    # Two runs on one line, joined at a valve: both estimates lie on both lines.
    gt = LandmarkMap(pipe_runs=[
        PipeRun("first", np.zeros(3), np.array([2.3, 0, 0]), 0.2, PipeEnd.END, PipeEnd.VALVE),
        PipeRun("second", np.array([2.3, 0, 0]), np.array([4.2, 0, 0]), 0.2, PipeEnd.VALVE,
                PipeEnd.TEE),
    ])
    est = LandmarkMap(pipe_runs=[
        PipeRun("b", np.array([2.25, 0.0, 0]), np.array([4.25, 0.0, 0]), 0.2, PipeEnd.VALVE,
                PipeEnd.TEE),
        PipeRun("a", np.array([0.05, 0.0, 0]), np.array([2.35, 0.0, 0]), 0.2, PipeEnd.END,
                PipeEnd.VALVE),
    ])
    pipes = evaluate_map(est, gt)["pipes"]
    assert sorted(pipes["pairs"]) == [["a", "first"], ["b", "second"]]
    assert pipes["length_err_m"]["max"] == pytest.approx(0.1)
    assert pipes["duplicates"] == 0
