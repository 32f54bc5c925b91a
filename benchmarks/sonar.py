"""Sonar frontend benchmark on held-out simulated pings (other layouts, seabeds, gains, poses).

    .venv/bin/python benchmarks/sonar.py            # table, 60 pipe pings + 100 pipe-free
    .venv/bin/python benchmarks/sonar.py --quick --json

Metrics (targets of issue SO in brackets):
- ``dice``, ``iou``: the learned detector's pipe mask against the simulator's pipe labels
  (the bins whose echo energy, integrated over the vertical beam before speckle and noise, is
  dominated by a pipe or fitting and stands out of the noise: the pipe's returns, not its
  shadow; see :mod:`frontends.sonar_dataset`), pooled over the pipe pings [>= 0.80, >= 0.70]; the
  per-detector tables also give the mean of the per-ping Dice (``dice_per_image``);
- ``dir_err_deg``: median angle between a detected axis and the ground-truth run it lies on,
  in the levelled plane [<= 3];
- ``lateral_err_m``: median horizontal distance from the detected axis to that run at 3 m
  ground range (traces that reach 2.5-3.5 m) [<= 0.10];
- ``fp_rate``: share of pipe-free pings with any detection [<= 0.02]; its counterpart
  ``detection_rate``, the share of pipe pings with at least one trace on a true run, keeps a
  detector from buying a low false-positive rate with blindness;
- ``hz_learned``, ``hz_classical``: frames per CPU second of the whole frontend on a 512 x 512
  fan, one thread (median of the timed frames; what one dedicated core does) [>= 10, >= 50];
  the table also shows wall-clock rates, which on a shared machine include waiting.
The JSON keys report the learned detector for the mask metrics and the geometry of the
detector named by ``--detector`` (default: learned when its weights exist, else classical);
the table shows both detectors.
"""

from __future__ import annotations

import argparse
import json
import time

import cv2
import numpy as np

from eval.detection_metrics import dice_iou
from frontends.config import SonarConfig
from frontends.sonar import SonarFrontend
from frontends.sonar_dataset import SonarSample, generate, trace_errors
from frontends.sonar_learned import DEFAULT_WEIGHTS
from slam.config import InfraslamConfig
from slam.mission import SonarFan

TEST_SPLIT = 9000  # dataset seeds of the held-out split (training uses 1000+, 2000+)


def evaluate(frontend: SonarFrontend, samples: list[SonarSample]) -> dict:
    """Mask, geometry and false-positive scores of one frontend over a split."""
    predicted, truth, per_image = [], [], []
    direction, lateral = [], []
    unmatched = detections = pipe_free = pipe_free_hits = pipe_hits = 0
    for sample in samples:
        detection = frontend.detect(
            sample.fan(), 0, 255.0, sample.altitude_m, sample.roll_rad, sample.pitch_rad
        )
        if not sample.has_structure:
            pipe_free += 1
            pipe_free_hits += bool(detection.traces)
            continue
        if not sample.has_pipe:
            continue  # only the net or the sewer in view: neither pipe-free nor a pipe image
        predicted.append(detection.mask)
        truth.append(sample.pipe_mask)
        per_image.append(dice_iou(detection.mask, sample.pipe_mask)["dice"])
        found_run = False
        runs_level = sample.runs_level(detection.seabed.level_R_sonar)
        for trace in detection.traces:
            detections += 1
            error_deg, lateral_m, matched = trace_errors(trace.xy, runs_level)
            if not matched:
                unmatched += 1
                continue
            found_run = True
            direction.append(error_deg)
            if lateral_m is not None:
                lateral.append(lateral_m)
        pipe_hits += found_run
    scores = dice_iou(np.stack(predicted), np.stack(truth)) if predicted else {}
    return {
        **scores,
        "dice_per_image": float(np.mean(per_image)) if per_image else None,
        "dir_err_deg": float(np.median(direction)) if direction else None,
        "dir_err_deg_p90": float(np.percentile(direction, 90)) if direction else None,
        "lateral_err_m": float(np.median(lateral)) if lateral else None,
        "lateral_err_m_p90": float(np.percentile(lateral, 90)) if lateral else None,
        "lateral_count": len(lateral),
        "detections": detections,
        "unmatched": unmatched,
        "pipe_images": len(predicted),
        "pipe_free_images": pipe_free,
        "fp_rate": pipe_free_hits / pipe_free if pipe_free else None,
        "detection_rate": pipe_hits / len(predicted) if predicted else None,
    }


def frame_rate(
    frontend: SonarFrontend, samples: list[SonarSample], frames: int
) -> tuple[float, float]:
    """Frames per second on fans resampled to 512 range bins x 512 beams, one thread:
    ``(per CPU second of this process, per wall-clock second)``, medians over the frames after
    the first. CPU time is what one dedicated core would take; wall time also counts the
    waits of a shared machine."""
    import torch

    torch.set_num_threads(1)
    cv2.setNumThreads(1)
    cpu_times, wall_times = [], []
    for k in range(frames):
        sample = samples[k % len(samples)]
        intensity = cv2.resize(sample.intensity, (512, 512), interpolation=cv2.INTER_LINEAR)
        ranges = np.linspace(sample.ranges_m[0], sample.ranges_m[-1], 512)
        fan = SonarFan(intensity.astype(np.float32), ranges, sample.azimuths_rad,
                       sample.elevation_aperture_rad)
        start_cpu, start_wall = time.process_time(), time.perf_counter()
        frontend.detect(fan, 0, 255.0, sample.altitude_m, sample.roll_rad, sample.pitch_rad)
        cpu_times.append(time.process_time() - start_cpu)
        wall_times.append(time.perf_counter() - start_wall)
    cpu, wall = (np.median(t[1:] if len(t) > 1 else t) for t in (cpu_times, wall_times))
    return float(1.0 / cpu), float(1.0 / wall)


def main(argv: list[str] | None = None) -> None:
    """Run the benchmark and print a table or one JSON object."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="24 pipe + 50 pipe-free pings")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument("--seed", type=int, default=0, help="held-out split seed offset")
    parser.add_argument("--detector", choices=["classical", "learned"], default=None)
    args = parser.parse_args(argv)
    cfg = InfraslamConfig()
    # Enough pipe-free pings that one false positive is no more than the 0.02 target.
    pipe_count, free_count = (24, 50) if args.quick else (60, 100)
    progress = None if args.json else "simulate held-out pings"
    samples = generate(TEST_SPLIT + args.seed, pipe_count, pipe_free_fraction=0.0,
                       progress=progress)
    samples += generate(TEST_SPLIT + 500 + args.seed, free_count, pipe_free_fraction=1.0,
                        progress=progress)
    base_T_sonar = cfg.rig.base_T("sonar")
    detectors = ["classical"] + (["learned"] if DEFAULT_WEIGHTS.is_file() else [])
    results = {}
    for name in detectors:
        frontend = SonarFrontend(SonarConfig(detector=name), base_T_sonar)
        results[name] = evaluate(frontend, samples)
        results[name]["hz"], results[name]["hz_wall"] = frame_rate(
            frontend, samples, 12 if args.quick else 30
        )
    primary = args.detector or ("learned" if "learned" in results else "classical")
    masks = results.get("learned", {})
    summary = {
        "dice": masks.get("dice"),
        "iou": masks.get("iou"),
        "dir_err_deg": results[primary]["dir_err_deg"],
        "lateral_err_m": results[primary]["lateral_err_m"],
        "fp_rate": results[primary]["fp_rate"],
        "detection_rate": results[primary]["detection_rate"],
        "hz_learned": masks.get("hz"),
        "hz_classical": results["classical"]["hz"],
        "geometry_detector": primary,
        "detectors": results,
        "pipe_images": pipe_count,
        "pipe_free_images": free_count,
    }
    if args.json:
        print(json.dumps(summary, indent=2))
        return
    keys = ["dice", "iou", "dice_per_image", "dir_err_deg", "dir_err_deg_p90", "lateral_err_m",
            "lateral_err_m_p90", "lateral_count", "fp_rate", "detection_rate", "detections",
            "unmatched", "hz", "hz_wall"]
    print(f"held-out: {pipe_count} pipe pings, {free_count} pipe-free pings")
    print(f"{'metric':<20}" + "".join(f"{name:>12}" for name in results))
    for key in keys:
        cells = []
        for name in results:
            value = results[name].get(key)
            cells.append(f"{value:>12.3f}" if isinstance(value, float) else f"{value!s:>12}")
        print(f"{key:<20}" + "".join(cells))


if __name__ == "__main__":
    main()
