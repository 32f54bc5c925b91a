"""Simulator speed: frames per second of every sensor renderer and oracle detector, and the
wall time of a whole mission (``infraslam simulate``).

    .venv/bin/python benchmarks/simulator.py                       # the default mission, table
    .venv/bin/python benchmarks/simulator.py --duration 60 --json  # one JSON object
    .venv/bin/python benchmarks/simulator.py --no-sensors          # navigation and oracle only
    .venv/bin/python benchmarks/simulator.py --workers 0           # render in the main process
    .venv/bin/python benchmarks/simulator.py --previews            # with the PNGs, as the CLI

Rows: ``sensor:<name>`` (ray-cast rendering, sim/sensors, in the ``sim.sensors.workers``
processes) and ``oracle:<name>`` (ground-truth observations, sim/oracle.py, in the main
process): frames made, seconds spent, CPU milliseconds per frame, frames per second of the
time spent. ``navigation_s`` is the world, trajectory and navigation simulation; ``wall_s`` the
whole run including writing the MCAP (and the previews with ``--previews``; ``infraslam
simulate`` draws them); ``cpu_s`` the CPU time of the main process (its MCAP writer thread
included) and of the sensor workers (their start included; ``worker_cpu_s`` of it);
``realtime_factor`` vehicle seconds per wall second; ``mission_mb`` the size of the
(zstd-chunked) MCAP written. The machine's load average is printed with the figures: on a
shared machine wall times follow the load, CPU times much less.
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
from pathlib import Path

from sim.mission import simulate
from slam.config import load_config


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--config", type=Path, default=None, help="sparse YAML config")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--duration", type=float, default=None, help="vehicle seconds (default: config)"
    )
    parser.add_argument("--no-sensors", action="store_true", help="skip the sensor renderers")
    parser.add_argument(
        "--workers", type=int, default=None, help="sensor worker processes (default: config)"
    )
    parser.add_argument(
        "--previews", action="store_true", help="draw the preview PNGs too (as the CLI does)"
    )
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    args = parser.parse_args()

    cfg = load_config(args.config)
    if args.duration is not None:
        cfg.sim.duration_s = args.duration
    cfg.sim.sensors.enabled = cfg.sim.sensors.enabled and not args.no_sensors
    cfg.sim.previews = args.previews
    if args.workers is not None:
        cfg.sim.sensors.workers = args.workers
    load_before = os.getloadavg()
    with tempfile.TemporaryDirectory(prefix="simbench-") as folder:
        result = simulate(cfg, Path(folder), args.seed)
        mission_mb = result.mission_path.stat().st_size / 1e6
    rows = {f"sensor:{name}": stats for name, stats in result.sensor_stats.items()}
    rows |= {f"oracle:{name}": stats for name, stats in result.oracle_stats.items()}
    summary = {
        "seed": args.seed,
        "workers": cfg.sim.sensors.workers if cfg.sim.sensors.enabled else 0,
        "load_average_1min": [round(load_before[0], 2), round(os.getloadavg()[0], 2)],
        "vehicle_s": round(result.duration_s, 3),
        "wall_s": round(result.wall_time_s, 3),
        "cpu_s": round(result.cpu_time_s, 3),
        "worker_cpu_s": round(result.worker_cpu_s, 3),
        "navigation_s": round(result.navigation_s, 3),
        "realtime_factor": round(result.duration_s / result.wall_time_s, 2),
        "messages": sum(result.message_counts.values()),
        "mission_mb": round(mission_mb, 1),
        "frames": rows,
    }
    if args.json:
        print(json.dumps(summary, indent=2))
        return
    print(f"{'stream':<16} {'frames':>8} {'seconds':>9} {'cpu ms/frame':>13} {'frames/s':>10}")
    for name, stats in rows.items():
        rate = stats["frames_per_second"]
        cpu_ms = 1e3 * stats["cpu_seconds"] / max(stats["frames"], 1)
        print(
            f"{name:<16} {stats['frames']:>8} {stats['seconds']:>9.2f} {cpu_ms:>13.1f}"
            f" {rate:>10.1f}"
        )
    print(
        f"mission: {summary['vehicle_s']:.0f} vehicle s, {summary['messages']} messages "
        f"({summary['mission_mb']:.0f} MB of MCAP), "
        f"navigation {summary['navigation_s']:.2f} s, wall {summary['wall_s']:.1f} s "
        f"({summary['realtime_factor']:.1f}x real time), CPU {summary['cpu_s']:.1f} s "
        f"(main process {summary['cpu_s'] - summary['worker_cpu_s']:.1f} s, "
        f"{summary['workers']} sensor workers {summary['worker_cpu_s']:.1f} s), "
        f"load average {load_before[0]:.1f} before / "
        f"{summary['load_average_1min'][1]:.1f} after"
    )


if __name__ == "__main__":
    main()
