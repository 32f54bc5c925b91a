"""Simulator speed: frames per second of every sensor renderer and oracle detector, and the
wall time of a whole mission (``infraslam simulate``).

    .venv/bin/python benchmarks/simulator.py                       # the default mission, table
    .venv/bin/python benchmarks/simulator.py --duration 60 --json  # one JSON object
    .venv/bin/python benchmarks/simulator.py --no-sensors          # navigation and oracle only

Rows: ``sensor:<name>`` (ray-cast rendering, sim/sensors) and ``oracle:<name>`` (ground-truth
observations, sim/oracle.py): frames made, seconds spent, frames per second of that time.
``navigation_s`` is the world, trajectory and navigation simulation; ``wall_s`` the whole run
including writing the MCAP and previews; ``realtime_factor`` vehicle seconds per wall second.
"""

from __future__ import annotations

import argparse
import json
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
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    args = parser.parse_args()

    cfg = load_config(args.config)
    if args.duration is not None:
        cfg.sim.duration_s = args.duration
    cfg.sim.sensors.enabled = cfg.sim.sensors.enabled and not args.no_sensors
    cfg.sim.previews = False
    with tempfile.TemporaryDirectory(prefix="simbench-") as folder:
        result = simulate(cfg, Path(folder), args.seed)
    rows = {f"sensor:{name}": stats for name, stats in result.sensor_stats.items()}
    rows |= {f"oracle:{name}": stats for name, stats in result.oracle_stats.items()}
    summary = {
        "seed": args.seed,
        "vehicle_s": round(result.duration_s, 3),
        "wall_s": round(result.wall_time_s, 3),
        "navigation_s": round(result.navigation_s, 3),
        "realtime_factor": round(result.duration_s / result.wall_time_s, 2),
        "messages": sum(result.message_counts.values()),
        "frames": rows,
    }
    if args.json:
        print(json.dumps(summary, indent=2))
        return
    print(f"{'stream':<16} {'frames':>8} {'seconds':>9} {'frames/s':>10}")
    for name, stats in rows.items():
        rate = stats["frames_per_second"]
        print(f"{name:<16} {stats['frames']:>8} {stats['seconds']:>9.2f} {rate:>10.1f}")
    print(
        f"mission: {summary['vehicle_s']:.0f} vehicle s, {summary['messages']} messages, "
        f"navigation {summary['navigation_s']:.2f} s, wall {summary['wall_s']:.1f} s "
        f"({summary['realtime_factor']:.1f}x real time)"
    )


if __name__ == "__main__":
    main()
