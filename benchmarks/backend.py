"""Backend benchmark: accuracy, speed and robustness against the targets of issue BE.

Missions come from the simulator (``sim.mission.simulate``, oracle observations, sensor
rendering off: the oracle does not depend on it). Prints a table; ``--json`` prints one object.

    .venv/bin/python benchmarks/backend.py                 # everything, with the 1-hour survey
    .venv/bin/python benchmarks/backend.py --quick --json  # without the 1-hour survey

The 1-hour survey is long mostly before the backend: simulating an hour and decoding its
recording take tens of minutes on two cores; ``--hour-s 600`` runs a shorter one.

Targets: SLAM ATE <= 0.25 x DR ATE; valve/elbow/tee RMSE <= 5 cm; pipe direction <= 2 deg and
length <= 3 cm; zero duplicates; iSAM2 cost within 1 % of the batch optimum; median iSAM2
update <= 5 ms, p99 <= 50 ms; a 1-hour survey through the backend in <= 60 s with <= 2 GB;
ATE with 20 % false positives within 10 % of the 5 % case; an injected wrong association
undone; DVL dropouts and frame drops survive.
"""

from __future__ import annotations

import argparse
import json
import resource
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from frontends.observations import PointKind, PointObservation
from slam.config import InfraslamConfig, load_config
from slam.pipeline import MissionState, mission_inputs, run_mission

POINT_CLASSES = ("valve", "elbow", "tee")


def _simulate(config: InfraslamConfig, out: Path, seed: int) -> Path:
    from sim.mission import simulate

    config.sim.sensors.enabled = False
    return simulate(config, out, seed).mission_path


def _get(obj: dict[str, Any], *keys: str) -> Any:
    for key in keys:
        if not isinstance(obj, dict) or key not in obj:
            return None
        obj = obj[key]
    return obj


def _duplicates(metrics: dict[str, Any]) -> int:
    classes = list(metrics.get("map", {}).values())
    classes += [metrics[k] for k in ("pipes", "panels") if k in metrics]
    return int(sum(c.get("duplicates", 0) for c in classes))


def _summary(metrics: dict[str, Any]) -> dict[str, Any]:
    slam = _get(metrics, "trajectory", "slam", "ate_rmse_m")
    dr = _get(metrics, "trajectory", "dr", "ate_rmse_m")
    row = {
        "slam_ate_m": slam,
        "dr_ate_m": dr,
        "ate_ratio": None if not slam or not dr else slam / dr,
        "pipe_direction_err_deg": _get(metrics, "pipes", "direction_err_deg", "rmse"),
        "pipe_length_err_m": _get(metrics, "pipes", "length_err_m", "rmse"),
        "duplicates": _duplicates(metrics),
        "isam2_batch_cost_gap": _get(metrics, "backend", "isam2_batch_cost_gap"),
        "isam2_update_ms_median": _get(metrics, "runtime", "isam2_update_ms_median"),
        "isam2_update_ms_p99": _get(metrics, "runtime", "isam2_update_ms_p99"),
        "backend_s": _get(metrics, "runtime", "backend_s"),
        "keyframes": _get(metrics, "backend", "keyframes"),
        "observations": _get(metrics, "backend", "observations"),
    }
    for kind in POINT_CLASSES:
        row[f"{kind}_rmse_m"] = _get(metrics, "map", kind, "position_rmse_m")
    return row


def _run(config: InfraslamConfig, seed: int, work: Path, name: str) -> dict[str, Any]:
    mission = _simulate(config.model_copy(deep=True), work / f"sim_{name}", seed)
    return run_mission(mission, config, work / f"run_{name}", progress=False).metrics


def injected_wrong_association(config: InfraslamConfig, seed: int, work: Path) -> dict[str, Any]:
    """Halfway through the mission, force an observation 1.5 m off a confirmed valve onto it."""
    mission = _simulate(config.model_copy(deep=True), work / "sim_wrong", seed)
    state = MissionState(config)
    injected: PointObservation | None = None
    for item in mission_inputs(mission, config, progress=False):
        state.apply(item)
        backend = state.backend
        if injected is None and item.kind == "odometry" and backend is not None:
            valves = backend.map().points_of(PointKind.VALVE)
            if valves and backend.stats["keyframes"] > 50:
                pose = backend.trajectory().poses[-1]
                p_world = valves[0].p_world + np.array([1.5, 0.0, 0.0])
                p_body = np.linalg.inv(pose)[:3, :3] @ (p_world - pose[:3, 3])
                injected = PointObservation(
                    item.stamp_ns, "base_link", PointKind.VALVE, p_body, np.eye(3) * 0.02**2
                )
                backend.add_observation(injected, landmark=valves[0].id)
    assert state.backend is not None
    state.backend.finish()
    records = [
        r
        for r in state.backend.graph.records
        if r.tag is not None and any(i.observation is injected for i in r.tag[1])
    ]
    return {
        "injected": injected is not None,
        "factor_added": bool(records),
        "undone": bool(records) and all(r.removed for r in records),
    }


def one_hour_survey(seed: int, duration_s: float, work: Path) -> dict[str, Any]:
    """A long lawnmower over the pipe field (the survey lines repeated), oracle observations.

    The simulator's default detector rates give about 14 observations a keyframe, so an hour
    has about 51k observations rather than the issue's "about 30k": the row reports the
    count as simulated. ``backend_cpu_s`` is the backend's process CPU time, which unlike
    ``backend_s`` (wall) does not grow when other processes share the cores.
    """
    config = load_config(None)
    trajectory = config.sim.trajectory
    repeats = max(1, int(duration_s / 180.0))
    trajectory.line_y_m = list(trajectory.line_y_m) * repeats
    trajectory.cross_x_m = list(trajectory.cross_x_m) * repeats
    config.sim.duration_s = duration_s
    config.backend.keyframes.distance_m = 0.4  # ~1 keyframe a second at survey speed
    mission = _simulate(config.model_copy(deep=True), work / "sim_hour", seed)
    run = run_mission(mission, config, work / "run_hour", progress=False)
    row = _summary(run.metrics)
    row["backend_cpu_s"] = None if run.result is None else run.result.backend_cpu_s
    row["peak_rss_gb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024**2
    return row


def _table(results: dict[str, Any]) -> str:
    acc, rob = results["accuracy"], results["robustness"]
    lines = ["target                                   measured        limit"]

    def add(name: str, value: Any, limit: str, fmt: str = "{:.4f}") -> None:
        text = (
            "n/a"
            if value is None
            else (fmt.format(value) if not isinstance(value, bool) else str(value))
        )
        lines.append(f"{name:<40} {text:<15} {limit}")

    add("SLAM ATE / DR ATE", acc["ate_ratio"], "<= 0.25", "{:.3f}")
    add("SLAM ATE (m)", acc["slam_ate_m"], "")
    add("DR ATE (m)", acc["dr_ate_m"], "")
    for kind in POINT_CLASSES:
        add(f"{kind} position RMSE (m)", acc[f"{kind}_rmse_m"], "<= 0.05")
    add("pipe direction error RMSE (deg)", acc["pipe_direction_err_deg"], "<= 2", "{:.2f}")
    add("pipe length error RMSE (m)", acc["pipe_length_err_m"], "<= 0.03")
    add("duplicated landmarks", acc["duplicates"], "0", "{:d}")
    add("iSAM2 vs batch cost gap", acc["isam2_batch_cost_gap"], "<= 0.01", "{:.5f}")
    add("iSAM2 update median (ms)", acc["isam2_update_ms_median"], "<= 5", "{:.2f}")
    add("iSAM2 update p99 (ms)", acc["isam2_update_ms_p99"], "<= 50", "{:.2f}")
    hour = results.get("one_hour")
    if hour is not None:
        add("1-hour survey keyframes", hour["keyframes"], "~3600", "{:d}")
        add("1-hour survey observations", hour["observations"], "~30000", "{:d}")
        add("1-hour survey backend (s)", hour["backend_s"], "<= 60", "{:.1f}")
        add("1-hour survey backend CPU (s)", hour["backend_cpu_s"], "", "{:.1f}")
        add("1-hour survey peak RSS (GB)", hour["peak_rss_gb"], "<= 2", "{:.2f}")
        add("1-hour iSAM2 update median (ms)", hour["isam2_update_ms_median"], "<= 5", "{:.2f}")
        add("1-hour iSAM2 update p99 (ms)", hour["isam2_update_ms_p99"], "<= 50", "{:.2f}")
    add("ATE 20% FP / ATE 5% FP", rob["fp20_ate_over_fp5"], "<= 1.10", "{:.3f}")
    add("duplicates with 20% FP", rob["fp20_duplicates"], "0", "{:d}")
    add("injected wrong association undone", rob["wrong_association"]["undone"], "True")
    add("DVL dropouts + frame drops: completed", rob["faults_complete"], "True")
    add("DVL dropouts + frame drops: ATE ratio", rob["faults_ate_ratio"], "", "{:.3f}")
    add("DVL dropouts + frame drops: duplicates", rob["faults_duplicates"], "0", "{:d}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark; returns the process exit code."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seed", type=int, default=11, help="simulation seed")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument("--quick", action="store_true", help="skip the 1-hour survey")
    parser.add_argument("--hour-s", type=float, default=3600.0, help="length of the long survey")
    args = parser.parse_args(argv)
    start = time.perf_counter()
    results: dict[str, Any] = {"seed": args.seed}
    with tempfile.TemporaryDirectory(prefix="infraslam_bench_") as tmp:
        work = Path(tmp)
        base = _run(load_config(None), args.seed, work, "fp5")
        results["accuracy"] = _summary(base)
        noisy = load_config(None)
        noisy.sim.oracle.false_positive_rate = 0.2
        fp20 = _summary(_run(noisy, args.seed, work, "fp20"))
        faulty = load_config(None)
        faulty.sim.faults.dvl_dropout.enabled = True
        faulty.sim.faults.frames.enabled = True
        faults = _run(faulty, args.seed, work, "faults")
        results["robustness"] = {
            "fp20_ate_m": fp20["slam_ate_m"],
            "fp20_ate_over_fp5": fp20["slam_ate_m"] / results["accuracy"]["slam_ate_m"],
            "fp20_duplicates": fp20["duplicates"],
            "wrong_association": injected_wrong_association(load_config(None), args.seed, work),
            "faults_complete": bool(faults.get("complete")),
            "faults_ate_ratio": _summary(faults)["ate_ratio"],
            "faults_duplicates": _duplicates(faults),
        }
        if not args.quick:
            results["one_hour"] = one_hour_survey(args.seed, args.hour_s, work)
    results["wall_s"] = time.perf_counter() - start
    if args.json:
        print(json.dumps(results, indent=2))
    else:
        print(_table(results))
    return 0


if __name__ == "__main__":
    sys.exit(main())
