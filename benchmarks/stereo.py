"""Stereo / point-cloud frontend benchmark (seed 000 targets, issue ST), for every
segmentation mode (geometric; learned and both when the network's weights exist).

Held-out simulated set (default): clouds of simulator worlds never used in training, with a
shifted appearance (``frontends.stereo_dataset``, test split, as seed 000's T_EXTRA): point
2mF1 and instance F1 (seed 000 eq. 1-5; instances, as seed 000 scores them, are one clustering
of the predicted labels after the IEA and of the true labels, each valve one instance) and the
IEA errors of seed 000 table 5 (pipe length and direction, elbow and connection positions,
valve position and direction, valve type) against what seed 000's annotators drew: the
visible part of every true run (runs meeting in line at a node with nothing else seen there
are one pipe, and a run is cut where its labelled points leave a gap wider than the union
distance), the elbows and connections where visible runs meet, the true valves.
``gt_segmentation`` holds the same figures of the IEA alone, run on the true labels: seed
000's table 5 scores its IEA against information annotated on the segmentation it was given,
so that is the column its targets compare with; the top-level figures are of the whole
frontend. ``--sim MISSION_DIR`` scores a mission written by ``infraslam simulate`` (stereo
clouds and ``/sim/labels/stereo``) instead.

Real data (``../shared/data/real/stereo_uib``, when present): per frame the pipe instances,
runs, valves and time, a picture per frame (chosen mode, full run), the spread of the pipe
axes placed at the frames' poses (all pipe frames, and ``real_axis_close_pairs``: the pairs
close enough in time for the poses to hold), and ``real_frames_ok``: frames where the frontend
does what ``frontends.uib`` expects.

Speed: ``ms_per_frame`` is the mean CPU time of the whole frontend (segmentation + IEA +
observations) per frame over the real and simulated frames, scaled to 30k points; with
``OMP_NUM_THREADS=1`` and one torch thread that is one core's time, whatever the load.

Usage:
  python benchmarks/stereo.py                       # table
  python benchmarks/stereo.py --quick --json        # one JSON object
  python benchmarks/stereo.py --sim /path/to/sim_mission --out runs/bench_stereo
"""

from __future__ import annotations

import argparse
import itertools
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
from frontends.pointcloud_io import cloud_from_pointcloud2, make_cloud, read_cloud  # noqa: E402
from frontends.segmentation import PIPE, VALVE  # noqa: E402
from frontends.stereo import StereoFrontend  # noqa: E402
from frontends.uib import (  # noqa: E402
    CONSISTENT_GAP_S,
    EDGE_FRAMES,
    FRAME_COUNT,
    PIPE_FRAMES,
    axis_spread,
    close_pair_agreement,
    read_poses,
    read_stamps,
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
        start = time.process_time()
        result = frontend.run(cloud)
        times.append((len(cloud), (time.process_time() - start) * 1e3))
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
    # The poses hold only between frames close in time (frontends.uib): per pair, the angle
    # between the two axes and the larger midpoint offset from their common line.
    close = [{"frames": list(pair.frames), "angle_deg": round(pair.angle_deg, 1),
              "offset_m": round(pair.offset_m, 3)}
             for pair in close_pair_agreement(axes, read_stamps(root / "graph_vertices.txt"))]
    return {"rows": rows, "spread": spread, "close_pairs": close, "times": times}


def mission_samples(mission_dir: Path, max_frames: int, cfg: StereoConfig) -> list:
    """Labelled samples of a simulated mission's stereo clouds (``/sim/labels/stereo``), with
    the visible true runs and valves from its ground truth."""
    from eval.trajectory import read_tum
    from frontends.stereo_dataset import (
        StereoSample,
        seed000_classes,
        visible_runs,
        visible_valves,
    )
    from landmarks.types import LandmarkMap
    from slam.config import load_config
    from slam.mission import Mission, pointcloud2_to_array

    root_cfg = load_config(None)
    topic, label_topic = root_cfg.mission.topics.stereo_cloud, "/sim/labels/stereo"
    clouds, labels = {}, {}
    with Mission(mission_dir / "mission.mcap") as mission:
        for item in mission.messages([topic, label_topic]):
            stamp = item.message.header.stamp
            key = (stamp.sec, stamp.nanosec)
            (clouds if item.topic == topic else labels)[key] = item.message
    keys = sorted(set(clouds) & set(labels))[:max_frames]
    if not keys:
        raise ValueError(f"{mission_dir}: no stereo clouds with labels on {topic} / {label_topic}")
    gt_map = LandmarkMap.load(mission_dir / "ground_truth" / "map.json")
    gt = read_tum(mission_dir / "ground_truth" / "trajectory.tum")
    base_T_stereo = root_cfg.rig.base_T("stereo")
    samples = []
    for key in keys:
        cloud = cloud_from_pointcloud2(clouds[key])
        label = pointcloud2_to_array(labels[key])
        sim_class, instance = np.asarray(label["class"]), np.asarray(label["instance"])
        world_T_base = gt.poses[int(np.argmin(np.abs(gt.stamps_ns - cloud.stamp_ns)))]
        sensor_T_world = np.linalg.inv(world_T_base @ base_T_stereo)
        samples.append(StereoSample(
            cloud.xyz, cloud.rgb, seed000_classes(sim_class),
            visible_runs(sim_class, instance, cloud.xyz, gt_map, sensor_T_world,
                         cfg.min_pipe_points),
            visible_valves(sim_class, instance, gt_map, sensor_T_world, cfg.min_valve_points)))
    return samples


def sim_part(frontend: StereoFrontend, samples: list) -> dict:
    """Point and instance scores (seed 000 eq. 1-5) and IEA errors on labelled samples: of the
    whole frontend, and (``gt_segmentation``) of the IEA alone on the true labels."""
    from frontends.iea import extract

    cfg = frontend.cfg
    times, found, on_truth, kept_samples = [], [], [], []
    for sample in tqdm(samples, desc=f"sim {cfg.segmentation}", leave=False):
        cloud = make_cloud(sample.xyz, sample.rgb)
        start = time.process_time()
        result = frontend.run(cloud)
        times.append((len(cloud), (time.process_time() - start) * 1e3))
        # The frontend drops points beyond its range: score the points it kept.
        kept = sample.xyz[:, 2] < cfg.max_range_m
        kept_samples.append((sample.xyz[kept], sample.labels[kept], sample))
        found.append(result.extraction)
        on_truth.append(extract(sample.xyz[kept], sample.labels[kept], cfg))
    scores = frame_scores(found, kept_samples, cfg)
    truth = frame_scores(on_truth, kept_samples, cfg)
    truth.pop("point_2mF1")  # 1 by construction
    return {"frames": len(samples), **scores, "gt_segmentation": truth, "times": times}


def frame_scores(extractions: list, kept_samples: list, cfg: StereoConfig) -> dict:
    """Point 2mF1, instance F1 and the IEA errors of one extraction per sample."""
    from eval.detection_metrics import instance_scores, per_class_scores
    from frontends.iea import region_grow

    names = np.array(["background", "pipe", "valve"], dtype=object)
    predicted, truth, pred_inst, true_inst, iea_frames = [], [], [], [], []
    pred_class: dict[int, str] = {}
    true_class: dict[int, str] = {}
    for frame, (extraction, (xyz, gt_class, sample)) in enumerate(
            zip(extractions, kept_samples, strict=True)):
        point_class = extraction.point_labels()
        predicted.append(names[point_class])
        truth.append(names[gt_class])
        # Instances as seed 000 scores them: one clustering of the predicted and of the true
        # labels (the IEA's own instances join pieces of one pipe across matching gaps, which
        # the clustering of the true labels keeps apart); the IEA's valves, each one instance
        # (its handle apart from its body), as the true valves below. Instance ids unique over
        # frames: frame * 10^6 + id.
        pred_id = np.full(len(point_class), -1, np.int64)
        for members in region_grow(xyz, np.flatnonzero(point_class == PIPE), cfg,
                                   cfg.min_pipe_points):
            pred_id[members] = frame * 10**6 + len(pred_class)
            pred_class[int(pred_id[members[0]])] = "pipe"
        for valve in extraction.valves:
            pred_id[extraction.instances == valve.instance] = frame * 10**6 + len(pred_class)
            pred_class[frame * 10**6 + len(pred_class)] = "valve"
        pred_inst.append(pred_id)
        # True instances as seed 000 forms them: the same clustering on the true labels;
        # clusters of one true valve (its handle apart from its body) are that one valve.
        gt_id = np.full(len(gt_class), -1, np.int64)
        valve_ids: dict[int, int] = {}
        for cls, minimum in ((PIPE, cfg.min_pipe_points), (VALVE, cfg.min_valve_points)):
            for members in region_grow(xyz, np.flatnonzero(gt_class == cls), cfg, minimum):
                gid = frame * 10**6 + len(true_class)
                if cls == VALVE and sample.true_valves:
                    dist = [np.linalg.norm(xyz[members].mean(0) - v[0])
                            for v in sample.true_valves]
                    if min(dist) < 0.3:
                        gid = valve_ids.setdefault(int(np.argmin(dist)), gid)
                gt_id[members] = gid
                true_class[gid] = str(names[cls])
        true_inst.append(gt_id)
        elbows, tees = true_joints(sample.true_runs, sample.true_valves, cfg.union_angle_deg)
        true_runs = visible_pieces(
            straight_true_runs(sample.true_runs, sample.true_valves, cfg.union_angle_deg),
            xyz[gt_class == PIPE], cfg.union_distance_m, cfg.min_pipe_points)
        iea_frames.append({
            "runs": [(r.p0, r.p1) for r in extraction.runs],
            "valves": [(v.centre, v.axis, v.valve_type) for v in extraction.valves],
            "elbows": extraction.elbows, "tees": extraction.tees,
            "true_runs": true_runs, "true_valves": sample.true_valves,
            "true_elbows": elbows, "true_tees": tees,
        })
    point = per_class_scores(np.concatenate(predicted), np.concatenate(truth),
                             ("background", "pipe", "valve"))
    inst = instance_scores(np.concatenate(pred_inst), pred_class, np.concatenate(true_inst),
                           true_class)
    return {"point_2mF1": round(point["2mF1"], 4), "instance_f1": round(inst["mF1"], 4),
            **iea_errors(iea_frames)}


def straight_true_runs(true_runs: list, true_valves: list, parallel_deg: float) -> list:
    """The visible true runs with those that meet in line at a node with no valve joined: a
    straight pipe through a tee whose branch is out of view is one pipe vector to seed 000's
    annotators (and to its IEA, which sees no joint there)."""
    runs = list(true_runs)
    cos_parallel = np.cos(np.radians(parallel_deg))
    joined = True
    while joined:
        joined = False
        for (i, a), (j, b) in itertools.combinations(enumerate(runs), 2):
            if abs(a[2] @ b[2]) < cos_parallel:
                continue
            meet = [(p, q) for p in (a[0], a[1]) for q in (b[0], b[1])
                    if np.linalg.norm(p - q) < 0.01]
            if not meet or any(np.linalg.norm(meet[0][0] - v[0]) < 0.05 for v in true_valves):
                continue
            branch = [c for k, c in enumerate(runs) if k not in (i, j) and min(
                np.linalg.norm(c[0] - meet[0][0]), np.linalg.norm(c[1] - meet[0][0])) < 0.01]
            if branch:
                continue
            ends = np.array([a[0], a[1], b[0], b[1]])
            t = (ends - a[0]) @ a[2]
            runs[i] = (a[0] + t.min() * a[2], a[0] + t.max() * a[2], a[2])
            del runs[j]
            joined = True
            break
    return runs


def visible_pieces(true_runs: list, pipe_xyz: np.ndarray, max_gap_m: float,
                   min_points: int, reach_m: float = 0.15) -> list:
    """The true runs cut where their labelled points (within ``reach_m`` of the axis) leave a
    gap wider than ``max_gap_m`` along it: seed 000's annotators drew what the cloud shows, and
    its IEA joins pieces of one pipe across gaps up to its union distance, no wider. Pieces with
    fewer than ``min_points`` points are left out."""
    out = []
    for p0, p1, d in true_runs:
        rel = pipe_xyz - p0
        t = rel @ d
        off = np.linalg.norm(rel - np.outer(t, d), axis=1)
        t = np.sort(t[(off < reach_m) & (t >= 0.0) & (t <= (p1 - p0) @ d)])
        if len(t) == 0:
            out.append((p0, p1, d))  # the extent came from the fittings' points only
            continue
        breaks = np.flatnonzero(np.diff(t) > max_gap_m)
        for piece in np.split(t, breaks + 1):
            if len(piece) >= min_points:
                out.append((p0 + piece[0] * d, p0 + piece[-1] * d, d))
    return out


def true_joints(true_runs: list, true_valves: list, parallel_deg: float) -> tuple[list, list]:
    """Elbows and connections among the visible true runs: a point where two of them end
    and their directions differ by more than ``parallel_deg`` is an elbow, one where three or
    more end is a connection (tee); not where a valve is (runs end at valves too)."""
    ends = [(end, d) for p0, p1, d in true_runs for end in (p0, p1)]
    elbows, tees, used = [], [], set()
    for i, (point, _) in enumerate(ends):
        if i in used:
            continue
        group = [j for j, (q, _) in enumerate(ends) if np.linalg.norm(q - point) < 0.01]
        used.update(group)
        if any(np.linalg.norm(point - valve[0]) < 0.01 for valve in true_valves):
            continue
        directions = [ends[j][1] for j in group]
        if len(group) >= 3:
            tees.append(point)
        elif len(group) == 2 and abs(directions[0] @ directions[1]) < np.cos(
                np.radians(parallel_deg)):
            elbows.append(point)
    return elbows, tees


def _point_errors(found: list, true: list, gate_m: float = 0.3) -> list[float]:
    """Distance (cm) of each found point to the nearest true one, when within ``gate_m``."""
    out = []
    for p in found:
        dist = [np.linalg.norm(p - q) for q in true]
        if dist and min(dist) < gate_m:
            out.append(min(dist) * 100.0)
    return out


def iea_errors(frames: list[dict]) -> dict:
    """Seed 000 table 5 errors: each predicted run against the true run it overlaps most
    (parallel within 20 degrees, axis within 0.25 m), each valve, elbow and connection against
    the nearest true one within 0.3 m, like the seed's comparison with annotated information."""
    length, direction, position, valve_dir, type_ok = [], [], [], [], []
    elbow, tee = [], []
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
        elbow += _point_errors(frame["elbows"], frame["true_elbows"])
        tee += _point_errors(frame["tees"], frame["true_tees"])

    def mean(values: list) -> float | None:
        return round(float(np.mean(values)), 3) if values else None

    return {"pipe_length_err_cm": mean(length), "pipe_dir_err_deg": mean(direction),
            "valve_pos_err_cm": mean(position), "valve_dir_err_deg": mean(valve_dir),
            "valve_type_acc": mean(type_ok), "elbow_err_cm": mean(elbow),
            "connection_err_cm": mean(tee), "matched_runs": len(length),
            "matched_valves": len(position), "matched_elbows": len(elbow),
            "matched_connections": len(tee),
            "elbows": sum(len(f["elbows"]) for f in frames),
            "true_elbows": sum(len(f["true_elbows"]) for f in frames),
            "connections": sum(len(f["tees"]) for f in frames),
            "true_connections": sum(len(f["true_tees"]) for f in frames)}


def ms_per_frame(times: list[tuple[int, float]]) -> float:
    """Mean time of the frames, scaled to 30k points (time grows about linearly with points)."""
    return float(np.mean([ms * 30_000 / max(n, 1) for n, ms in times]))


KEYS = ("point_2mF1", "instance_f1", "pipe_length_err_cm", "pipe_dir_err_deg",
        "valve_pos_err_cm", "valve_type_acc", "ms_per_frame")
EXTRA_KEYS = ("valve_dir_err_deg", "elbow_err_cm", "connection_err_cm", "matched_runs",
              "matched_valves", "matched_elbows", "elbows", "true_elbows", "matched_connections",
              "connections", "true_connections", "real_frames_ok", "real_frames")


def evaluate_mode(cfg: StereoConfig, samples: list, frames: list[int], out_dir: Path | None):
    """Every figure of one segmentation mode: held-out sim scores, real-data checks, speed."""
    frontend = StereoFrontend(cfg)
    frontend.run(make_cloud(samples[0].xyz, samples[0].rgb))  # load models, warm caches
    row: dict = {}
    times: list[tuple[int, float]] = []
    real = None
    if uib_root(PROJECT).is_dir():
        real = real_part(frontend, out_dir, frames)
        times += real["times"]
        row["real_frames_ok"] = sum(r["ok"] for r in real["rows"])
        row["real_frames"] = len(real["rows"])
        if real["spread"] is not None:
            row["real_axis_frames"] = real["spread"].frames
            row["real_axis_angle_to_mean_deg"] = np.round(real["spread"].angle_to_mean_deg,
                                                          1).tolist()
            row["real_axis_offset_m"] = np.round(real["spread"].offset_to_line_m, 3).tolist()
        row["real_axis_close_pairs"] = real["close_pairs"]
    sim = sim_part(frontend, samples)
    row.update({key: sim[key] for key in KEYS + EXTRA_KEYS if key in sim})
    times += sim["times"]
    row["ms_per_frame"] = round(ms_per_frame(times), 1)
    row["gt_segmentation"] = sim["gt_segmentation"]
    return row, real


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true",
                        help="a smaller held-out set and no pictures")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument("--sim", type=Path,
                        help="score a simulated mission folder instead of the held-out set")
    parser.add_argument("--sim-frames", type=int, default=40, help="at most this many sim frames")
    parser.add_argument("--seed", type=int, default=0, help="seed of the held-out set")
    parser.add_argument("--out", type=Path, default=PROJECT / "runs" / "bench_stereo",
                        help="folder of the per-frame pictures")
    args = parser.parse_args(argv)
    import torch

    from frontends.stereo_dataset import generate
    from frontends.stereo_learned import DEFAULT_WEIGHTS

    torch.set_num_threads(1)
    chosen = StereoConfig()
    if args.sim is not None:
        samples = mission_samples(args.sim, args.sim_frames, chosen)
    else:
        worlds, per_world = (6, 8) if args.quick else (10, 10)
        samples = generate(args.seed, worlds, per_world, test=True,
                           min_points=(chosen.min_pipe_points, chosen.min_valve_points))
    modes = ["geometric"]
    if chosen.model_path or DEFAULT_WEIGHTS.is_file():
        modes += ["learned", "both"]
    rows, reals = {}, {}
    for mode in tqdm(modes, desc="modes", leave=False):
        cfg = chosen.model_copy(update={"segmentation": mode})
        pictures = None if args.quick or mode != chosen.segmentation else args.out
        rows[mode], reals[mode] = evaluate_mode(cfg, samples, list(range(FRAME_COUNT)),
                                                pictures)
    summary = {"mode": chosen.segmentation, **rows[chosen.segmentation],
               "sim_frames": len(samples), "modes": rows}
    if args.json:
        print(json.dumps(summary, allow_nan=False))
        return 0
    real = reals[chosen.segmentation]
    if real is not None:
        header = ("frame", "points", "expected", "pipe_instances", "runs", "valves", "length_m",
                  "ms", "ok")
        print(f"real UIB frames, {chosen.segmentation} segmentation")
        print(" ".join(f"{h:>14}" for h in header))
        for row in real["rows"]:
            print(" ".join(f"{row[h]!s:>14}" for h in header))
        if real["spread"] is not None:
            s = real["spread"]
            print(f"world-frame pipe axes over {s.frames} frames: angle to mean "
                  f"{np.round(s.angle_to_mean_deg, 1).tolist()} deg, offsets "
                  f"{np.round(s.offset_to_line_m, 2).tolist()} m, successive "
                  f"{np.round(s.consecutive_angle_deg, 1).tolist()} deg")
        for pair in real["close_pairs"]:
            print(f"frames {pair['frames']} (at most {CONSISTENT_GAP_S:g} s apart): "
                  f"{pair['angle_deg']} deg, {pair['offset_m']} m")
        if not args.quick:
            print(f"pictures: {args.out}")
    source = args.sim or f"held-out simulated set (seed {args.seed})"
    print(f"\n{len(samples)} frames of {source}; seed 000 targets in the first column")
    targets = {"point_2mF1": ">= 0.90", "instance_f1": ">= 0.96", "pipe_length_err_cm": "<= 1.94",
               "pipe_dir_err_deg": "<= 4.20", "valve_pos_err_cm": "<= 1.63",
               "valve_type_acc": ">= 0.85", "ms_per_frame": "<= 150",
               "valve_dir_err_deg": "<= 13.31", "elbow_err_cm": "<= 2.70",
               "connection_err_cm": "<= 1.69"}
    # The IEA on the true labels shares every mode's extraction code: one column.
    gt = rows[modes[0]]["gt_segmentation"]
    print(f"{'':>20} {'target':>8} " + " ".join(f"{m:>10}" for m in modes) + "   true labels")
    for key in KEYS + EXTRA_KEYS:
        values = " ".join(f"{rows[m].get(key)!s:>10}" for m in modes)
        print(f"{key:>20} {targets.get(key, ''):>8} {values}   {gt.get(key, '')!s:>10}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
