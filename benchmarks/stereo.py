"""Stereo / point-cloud frontend benchmark (seed 000 targets, issue ST).

Real data (``../shared/data/real/stereo_uib``, when present): per frame the pipe instances,
runs, valves and time, a picture per frame, and the spread of the pipe axes placed at the
frames' poses.

Simulated held-out data (``--sim MISSION_DIR``, a folder written by ``infraslam simulate`` with
stereo clouds and ``/sim/labels/stereo``): point 2mF1 and instance F1 (seed 000 eq. 1-5).

Speed: ``ms_per_frame`` is the mean wall time of the whole frontend (segmentation + IEA +
observations) per frame, on a 30k-point real cloud when available; run it on one core
(``OMP_NUM_THREADS=1 taskset -c 0``) on an idle machine for the figure of the issue.

Usage:
  python benchmarks/stereo.py                       # table
  python benchmarks/stereo.py --quick --json        # one JSON object
  python benchmarks/stereo.py --sim sim11 --out runs/bench_stereo
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
from tqdm import tqdm

PROJECT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(PROJECT))

from frontends.config import StereoConfig  # noqa: E402
from frontends.observations import PipeObservation  # noqa: E402
from frontends.pointcloud_io import cloud_from_pointcloud2, read_cloud  # noqa: E402
from frontends.segmentation import PIPE, VALVE  # noqa: E402
from frontends.stereo import StereoFrontend  # noqa: E402
from frontends.uib import (  # noqa: E402
    EDGE_FRAMES,
    FRAME_COUNT,
    PIPE_FRAMES,
    axis_spread,
    read_poses,
    uib_root,
)


def real_part(frontend: StereoFrontend, out_dir: Path | None, frames: list[int]) -> dict:
    """Per-frame results on the UIB clouds and the world-frame spread of the pipe axes."""
    from frontends.stereo_plot import plot_result

    root = uib_root(PROJECT)
    poses = read_poses(root / "graph_vertices.txt")
    rows, axes, times = [], {}, []
    for k in tqdm(frames, desc="real frames", leave=False):
        cloud = read_cloud(root / "pointclouds" / f"{k}.pcd")
        start = time.perf_counter()
        result = frontend.run(cloud)
        times.append((len(cloud), (time.perf_counter() - start) * 1e3))
        pipes = [o for o in result.observations if isinstance(o, PipeObservation)]
        n_pipe = sum(1 for c in result.extraction.instance_class.values() if c == PIPE)
        expected = "pipe" if k in PIPE_FRAMES else "edge" if k in EDGE_FRAMES else "none"
        ok = (n_pipe == 1 and bool(pipes)) if expected == "pipe" else (
            n_pipe <= 1 if expected == "edge" else not result.observations)
        rows.append({"frame": k, "points": len(cloud), "expected": expected,
                     "pipe_instances": n_pipe, "runs": len(pipes),
                     "valves": len(result.extraction.valves),
                     "length_m": round(max((p.length_m for p in pipes), default=0.0), 3),
                     "ms": round(times[-1][1], 1), "ok": ok})
        if pipes and expected == "pipe":
            longest = max(pipes, key=lambda o: o.length_m)
            ends = longest.axis_sensor[[0, -1]] @ poses[k][:3, :3].T + poses[k][:3, 3]
            axes[k] = (ends[0], ends[1])
        if out_dir is not None:
            plot_result(cloud, result, out_dir / f"uib_{k:02d}.png",
                        title=f"UIB frame {k} ({expected}): {n_pipe} pipe instance(s)")
    spread = axis_spread(axes) if len(axes) >= 2 else None
    return {"rows": rows, "spread": spread, "times": times}


def _label_classes(label: np.ndarray) -> np.ndarray:
    """Simulator label codes to seed 000's classes (0 background, 1 pipe, 2 valve): fittings
    (elbows, tees, end caps) are pipe, as in seed 000's labelling."""
    from sim.sensors.labels import LabelClass

    classes = np.zeros(len(label), np.uint8)
    classes[np.isin(label, [LabelClass.PIPE, LabelClass.ELBOW, LabelClass.TEE,
                            LabelClass.PIPE_END])] = PIPE
    classes[label == LabelClass.VALVE] = VALVE
    return classes


def sim_part(frontend: StereoFrontend, mission_dir: Path, max_frames: int) -> dict:
    """Point and instance scores on a simulated mission's stereo clouds and their labels."""
    from eval.detection_metrics import instance_scores, per_class_scores
    from slam.config import load_config
    from slam.mission import Mission, pointcloud2_to_array

    topic = load_config(None).mission.topics.stereo_cloud
    label_topic = "/sim/labels/stereo"
    clouds, labels = {}, {}
    with Mission(mission_dir / "mission.mcap") as mission:
        for item in mission.messages([topic, label_topic]):
            stamp = item.message.header.stamp
            key = (stamp.sec, stamp.nanosec)
            (clouds if item.topic == topic else labels)[key] = item.message
    keys = sorted(set(clouds) & set(labels))[:max_frames]
    if not keys:
        raise ValueError(f"{mission_dir}: no stereo clouds with labels on {topic} / {label_topic}")
    from eval.trajectory import read_tum
    from frontends.iea import region_grow
    from landmarks.types import LandmarkMap

    cfg = frontend.cfg
    gt_map = LandmarkMap.load(mission_dir / "ground_truth" / "map.json")
    gt_trajectory = read_tum(mission_dir / "ground_truth" / "trajectory.tum")
    gt_stamps, gt_poses = gt_trajectory.stamps_ns, gt_trajectory.poses
    base_T_stereo = load_config(None).rig.base_T("stereo")
    iea_frames: list[dict] = []
    names = np.array(["background", "pipe", "valve"], dtype=object)
    predicted, truth, pred_inst, true_inst, times = [], [], [], [], []
    pred_class: dict[int, str] = {}
    true_class: dict[int, str] = {}
    for frame, key in enumerate(tqdm(keys, desc="sim frames", leave=False)):
        cloud = cloud_from_pointcloud2(clouds[key])
        label = pointcloud2_to_array(labels[key])
        start = time.perf_counter()
        result = frontend.run(cloud)
        times.append((len(cloud), (time.perf_counter() - start) * 1e3))
        gt_class = _label_classes(label["class"])
        predicted.append(names[result.extraction.point_labels()])
        truth.append(names[gt_class])
        # Instance ids unique over frames: frame * 10^6 + id.
        inst = result.extraction.instances
        ids = np.where(inst >= 0, frame * 10**6 + inst, -1)
        for k, cls in result.extraction.instance_class.items():
            pred_class[frame * 10**6 + k] = str(names[cls])
        # True instances as seed 000 forms them: the same clustering on the true labels.
        gt_id = np.full(len(gt_class), -1, np.int64)
        for cls, minimum in ((PIPE, cfg.min_pipe_points), (VALVE, cfg.min_valve_points)):
            for members in region_grow(cloud.xyz, np.flatnonzero(gt_class == cls), cfg, minimum):
                gid = frame * 10**6 + len(true_class)
                gt_id[members] = gid
                true_class[gid] = str(names[cls])
        pred_inst.append(ids)
        true_inst.append(gt_id)
        world_T_base = gt_poses[int(np.argmin(np.abs(gt_stamps - cloud.stamp_ns)))]
        sensor_T_world = np.linalg.inv(world_T_base @ base_T_stereo)
        iea_frames.append({
            "runs": [(r.p0, r.p1) for r in result.extraction.runs],
            "valves": [(v.centre, v.axis, v.valve_type) for v in result.extraction.valves],
            "true_runs": _visible_runs(label, cloud.xyz, gt_map, sensor_T_world, cfg),
            "true_valves": _visible_valves(label, gt_map, sensor_T_world, cfg),
        })
    errors = iea_errors(iea_frames)
    point = per_class_scores(np.concatenate(predicted), np.concatenate(truth),
                             ("background", "pipe", "valve"))
    inst = instance_scores(np.concatenate(pred_inst), pred_class, np.concatenate(true_inst),
                           true_class)
    return {"frames": len(keys), "point_2mF1": point["2mF1"], "instance_f1": inst["mF1"],
            "times": times, **errors}


def _visible_runs(label: np.ndarray, xyz: np.ndarray, gt_map, sensor_T_world, cfg) -> list:
    """The true pipe runs seen in a frame as (p0, p1, direction) in the sensor frame: each
    run's axis over the extent of its labelled points (what seed 000's annotators drew)."""
    from sim.sensors.labels import LabelClass

    out = []
    pipe = label["class"] == LabelClass.PIPE
    for instance in np.unique(label["instance"][pipe]):
        mask = pipe & (label["instance"] == instance)
        if mask.sum() < cfg.min_pipe_points:
            continue
        run = gt_map.pipe_runs[int(instance) - 1]
        a = sensor_T_world[:3, :3] @ run.p0_world + sensor_T_world[:3, 3]
        d = sensor_T_world[:3, :3] @ run.direction_world
        t = (xyz[mask] - a) @ d
        out.append((a + t.min() * d, a + t.max() * d, d))
    return out


def _visible_valves(label: np.ndarray, gt_map, sensor_T_world, cfg) -> list:
    """The true valves seen in a frame: (centre, axis, type) in the sensor frame."""
    from sim.sensors.labels import LabelClass

    out = []
    valve = label["class"] == LabelClass.VALVE
    for instance in np.unique(label["instance"][valve]):
        if np.sum(valve & (label["instance"] == instance)) < cfg.min_valve_points:
            continue
        point = gt_map.points[int(instance) - 1]
        axis = sensor_T_world[:3, :3] @ np.asarray(point.attributes["axis_world"], float)
        out.append((sensor_T_world[:3, :3] @ point.p_world + sensor_T_world[:3, 3], axis,
                    point.attributes["valve_type"]))
    return out


def iea_errors(frames: list[dict]) -> dict:
    """Seed 000 table 5 errors: each predicted run against the true run it overlaps most
    (parallel within 20 degrees, axis within 0.25 m), each valve against the nearest true one
    within 0.3 m, like the seed's comparison with annotated information."""
    length, direction, position, valve_dir, type_ok = [], [], [], [], []
    for frame in frames:
        for p0, p1 in frame["runs"]:
            d = (p1 - p0) / np.linalg.norm(p1 - p0)
            best, best_overlap = None, 0.0
            for g0, g1, gd in frame["true_runs"]:
                mid = 0.5 * (p0 + p1) - g0
                off = np.linalg.norm(mid - (mid @ gd) * gd)
                angle = np.degrees(np.arccos(min(1.0, abs(d @ gd))))
                # The true run this one overlaps most along the axis.
                ta, tb = sorted(((p0 - g0) @ gd, (p1 - g0) @ gd))
                overlap = min(tb, (g1 - g0) @ gd) - max(ta, 0.0)
                if angle < 20.0 and off < 0.25 and overlap > best_overlap:
                    best_overlap = overlap
                    best = (abs(np.linalg.norm(p1 - p0) - np.linalg.norm(g1 - g0)), angle)
            if best is not None:
                length.append(best[0] * 100.0)
                direction.append(best[1])
        for centre, axis, valve_type in frame["valves"]:
            dist = [np.linalg.norm(centre - g[0]) for g in frame["true_valves"]]
            if dist and min(dist) < 0.3:
                g = frame["true_valves"][int(np.argmin(dist))]
                position.append(min(dist) * 100.0)
                valve_dir.append(np.degrees(np.arccos(min(1.0, abs(axis @ g[1])))))
                type_ok.append(valve_type == g[2])

    def mean(values: list) -> float | None:
        return round(float(np.mean(values)), 3) if values else None

    return {"pipe_length_err_cm": mean(length), "pipe_dir_err_deg": mean(direction),
            "valve_pos_err_cm": mean(position), "valve_dir_err_deg": mean(valve_dir),
            "valve_type_acc": mean(type_ok), "matched_runs": len(length),
            "matched_valves": len(position)}


def ms_per_frame(times: list[tuple[int, float]]) -> float:
    """Mean time of the frames, scaled to 30k points (time grows about linearly with points)."""
    return float(np.mean([ms * 30_000 / max(n, 1) for n, ms in times]))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="pipe frames only, no pictures")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument("--sim", type=Path, help="simulated mission folder (held-out set)")
    parser.add_argument("--sim-frames", type=int, default=40, help="at most this many sim frames")
    parser.add_argument("--out", type=Path, default=PROJECT / "runs" / "bench_stereo",
                        help="folder of the per-frame pictures")
    args = parser.parse_args(argv)
    frontend = StereoFrontend(StereoConfig())
    summary: dict = {key: None for key in ("point_2mF1", "instance_f1", "pipe_length_err_cm",
                                           "pipe_dir_err_deg", "valve_pos_err_cm",
                                           "valve_type_acc", "ms_per_frame")}
    times: list[tuple[int, float]] = []
    real = None
    if uib_root(PROJECT).is_dir():
        frames = list(PIPE_FRAMES) if args.quick else list(range(FRAME_COUNT))
        real = real_part(frontend, None if args.quick else args.out, frames)
        times += real["times"]
        summary["real_frames_ok"] = sum(r["ok"] for r in real["rows"])
        summary["real_frames"] = len(real["rows"])
    if args.sim is not None:
        sim = sim_part(frontend, args.sim, args.sim_frames)
        for key in ("point_2mF1", "instance_f1", "pipe_length_err_cm", "pipe_dir_err_deg",
                    "valve_pos_err_cm", "valve_type_acc", "valve_dir_err_deg", "matched_runs",
                    "matched_valves"):
            summary[key] = sim[key]
        summary["sim_frames"] = sim["frames"]
        times += sim["times"]
    if times:
        summary["ms_per_frame"] = round(ms_per_frame(times), 1)
    if args.json:
        print(json.dumps(summary, allow_nan=False))
        return 0
    if real is not None:
        header = ("frame", "points", "expected", "pipe_instances", "runs", "valves", "length_m",
                  "ms", "ok")
        print(" ".join(f"{h:>14}" for h in header))
        for row in real["rows"]:
            print(" ".join(f"{row[h]!s:>14}" for h in header))
        if real["spread"] is not None:
            s = real["spread"]
            print(f"world-frame pipe axes over {s.frames} frames: angle to mean "
                  f"{np.round(s.angle_to_mean_deg, 1).tolist()} deg, offsets "
                  f"{np.round(s.offset_to_line_m, 2).tolist()} m, successive "
                  f"{np.round(s.consecutive_angle_deg, 1).tolist()} deg")
        if not args.quick:
            print(f"pictures: {args.out}")
    for key, value in summary.items():
        print(f"{key:>20}: {'n/a (needs --sim)' if value is None else value}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
