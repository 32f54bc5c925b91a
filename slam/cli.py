"""The ``infraslam`` command line: the one module that sees every package.

User errors (bad files, bad config, bad arguments) exit non-zero with one short message and
no traceback; ``--debug`` shows the traceback.
"""

from __future__ import annotations

import json
import sys
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Annotated, Literal

import typer

from eval.config import AlignmentMethod, EvaluationConfig
from slam.config import ConfigError, InfraslamConfig, dump_config, load_config

app = typer.Typer(
    name="infraslam",
    help=(
        "Factor-graph SLAM and global mapping for pipe and net inspection.\n\n"
        "Examples:\n\n"
        "  infraslam demo\n\n"
        "  infraslam info mission.bag --json\n\n"
        "  infraslam dump-config > my.yaml\n\n"
        "  infraslam simulate --seed 11 -o sim11\n\n"
        "  infraslam run sim11/mission.mcap --frontends oracle -o runs/sim11"
    ),
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)

_STATE = {"debug": False}

ConfigOption = Annotated[
    Path | None, typer.Option("--config", "-c", help="sparse YAML config overriding the defaults")
]


class UserError(Exception):
    """An error caused by the user's input; printed as one line without a traceback."""


# Errors that come from the user's input rather than from a bug.
USER_ERRORS: tuple[type[BaseException], ...] = (
    UserError,
    ConfigError,
    FileNotFoundError,
    NotADirectoryError,
    IsADirectoryError,
    PermissionError,
    ValueError,
)


def _version() -> str:
    try:
        return version("infraslam")
    except PackageNotFoundError:
        return "unknown (not installed)"


def _version_callback(value: bool) -> None:
    if value:
        typer.echo(f"infraslam {_version()}")
        raise typer.Exit()


@app.callback()
def _root(
    debug: Annotated[bool, typer.Option("--debug", help="show tracebacks of errors")] = False,
    _show_version: Annotated[
        bool,
        typer.Option(
            "--version", callback=_version_callback, is_eager=True, help="print the version"
        ),
    ] = False,
) -> None:
    _STATE["debug"] = debug


def config_from(path: Path | None) -> InfraslamConfig:
    """Load the config for a command (defaults + file + environment)."""
    return load_config(path)


def echo_json(obj: object) -> None:
    """Print one JSON object on stdout."""
    typer.echo(json.dumps(obj, indent=2, allow_nan=False))


@app.command("dump-config")
def dump_config_command(config: ConfigOption = None) -> None:
    """Print the full configuration as commented YAML (the defaults, or CONFIG applied to them).

    Example: infraslam dump-config > my.yaml && infraslam dump-config --config my.yaml
    """
    typer.echo(dump_config(config_from(config)), nl=False)


@app.command("info")
def info_command(
    mission: Annotated[
        Path, typer.Argument(help="a ROS1 .bag, a ROS2 bag folder (.db3) or an .mcap file")
    ],
    as_json: Annotated[bool, typer.Option("--json", help="print one JSON object")] = False,
) -> None:
    """List the topics of a recording (type, count, rate, start/end) and suggest a topic mapping.

    Example: infraslam info mission.bag --json
    """
    from slam.mission import mission_info

    info = mission_info(mission)
    if as_json:
        echo_json(info)
        return
    duration_s = (info["end_ns"] - info["start_ns"]) * 1e-9
    typer.echo(
        f"{info['path']}: {duration_s:.3f} s, start {info['start_ns']} ns, end {info['end_ns']} ns"
    )
    width = max(len(t["name"]) for t in info["topics"])
    for topic in info["topics"]:
        typer.echo(
            f"  {topic['name']:<{width}}  {topic['count']:>8}  "
            f"{topic['rate_hz']:>9.3f} Hz  {topic['type']}"
        )
    if info["suggested_topics"]:
        typer.echo("suggested config (mission.topics):")
        typer.echo("mission:\n  topics:")
        for key, name in info["suggested_topics"].items():
            typer.echo(f"    {key}: {name}")


AlignOption = Annotated[
    AlignmentMethod | None,
    typer.Option(
        "--align",
        help="alignment before ATE: none, se3 (Umeyama), sim3 (Umeyama + scale), "
        "4dof (yaw + xyz); default: evaluation.alignment",
    ),
]
MaxDiffOption = Annotated[
    float | None, typer.Option("--max-diff", help="timestamp association tolerance, seconds")
]
OffsetOption = Annotated[
    float | None, typer.Option("--offset", help="added to the estimate's stamps, seconds")
]
DeltaOption = Annotated[float | None, typer.Option("--delta", help="RPE pair spacing")]
DeltaUnitOption = Annotated[
    Literal["f", "m"] | None,
    typer.Option("--delta-unit", help="unit of --delta: f (frames) or m (metres travelled)"),
]
AllPairsOption = Annotated[
    bool, typer.Option("--all-pairs", help="RPE over all pairs at the delta, not consecutive ones")
]
NToAlignOption = Annotated[
    int | None, typer.Option("--n-to-align", help="fit the alignment to the first N matched poses")
]
JsonOption = Annotated[bool, typer.Option("--json", help="print one JSON object")]


def _evaluation_config(config: Path | None, **overrides: object) -> EvaluationConfig:
    """The ``evaluation`` section of the config with the given command-line values (None:
    keep the config's) applied and validated."""
    from pydantic import ValidationError

    section = config_from(config).evaluation.model_dump()
    section.update({key: value for key, value in overrides.items() if value is not None})
    try:
        return EvaluationConfig.model_validate(section)
    except ValidationError as error:
        first = error.errors()[0]
        key = ".".join(str(part) for part in first["loc"])
        raise UserError(f"evaluation.{key} = {first.get('input')!r}: {first['msg']}") from None


@app.command("eval")
def eval_command(
    ref: Annotated[Path, typer.Argument(help="reference (ground-truth) trajectory file")],
    est: Annotated[Path, typer.Argument(help="estimated trajectory file")],
    fmt: Annotated[
        Literal["tum", "kitti", "euroc"], typer.Option("--format", help="format of REF (and EST)")
    ] = "tum",
    est_fmt: Annotated[
        Literal["tum", "kitti", "euroc"] | None,
        typer.Option("--est-format", help="format of EST; default: --format"),
    ] = None,
    align: AlignOption = None,
    max_diff: MaxDiffOption = None,
    offset: OffsetOption = None,
    delta: DeltaOption = None,
    delta_unit: DeltaUnitOption = None,
    all_pairs: AllPairsOption = False,
    n_to_align: NToAlignOption = None,
    config: ConfigOption = None,
    as_json: JsonOption = False,
) -> None:
    """Trajectory errors of EST against REF: ATE, RPE, KITTI drift, final error (evo's rules).

    Reference first, like evo. Every result says its alignment and how many poses matched.

    Examples:

      infraslam eval gt.tum slam.tum --align se3 --max-diff 0.02 --delta 1 --delta-unit m --json

      infraslam eval KITTI_00_gt.txt KITTI_00_ORB.txt --format kitti

      infraslam eval mav0/state_groundtruth_estimate0/data.csv est.tum --format euroc
      --est-format tum
    """
    from eval.metrics import evaluate
    from eval.summary import metrics_table
    from eval.trajectory import read_trajectory

    settings = _evaluation_config(
        config,
        alignment=align,
        max_diff_s=max_diff,
        offset_s=offset,
        rpe_delta=delta,
        rpe_delta_unit=delta_unit,
        rpe_all_pairs=all_pairs or None,
        n_to_align=n_to_align,
    )
    metrics = evaluate(read_trajectory(ref, fmt), read_trajectory(est, est_fmt or fmt), settings)
    if as_json:
        echo_json(metrics.to_json())
        return
    typer.echo(f"reference: {ref}\nestimate:  {est}")
    typer.echo(metrics_table(metrics, title=est.name))


@app.command("compare")
def compare_command(
    run_dir: Annotated[
        Path,
        typer.Argument(
            help="run folder with trajectory_gt.tum, trajectory_dr.tum, trajectory_slam.tum"
        ),
    ],
    align: AlignOption = None,
    max_diff: MaxDiffOption = None,
    delta: DeltaOption = None,
    delta_unit: DeltaUnitOption = None,
    config: ConfigOption = None,
    as_json: JsonOption = False,
) -> None:
    """GT / DR / SLAM trajectory errors of a run folder side by side, with SLAM/DR ratios.

    DR and SLAM are each evaluated against the run's ground truth with the same settings;
    a ratio below 1 means SLAM is better.

    Example:

      infraslam compare runs/sim11/latest --align se3 --delta 5 --delta-unit m
    """
    from eval.summary import compare_run

    settings = _evaluation_config(
        config, alignment=align, max_diff_s=max_diff, rpe_delta=delta, rpe_delta_unit=delta_unit
    )
    comparison = compare_run(run_dir, settings)
    if as_json:
        echo_json(comparison.to_json())
        return
    typer.echo(f"run: {run_dir}")
    typer.echo(comparison.to_text())


@app.command("export")
def export_command(
    source: Annotated[Path, typer.Argument(help="a run folder (holding map.json) or a map.json")],
    fmt: Annotated[
        Literal["geojson", "csv", "ply", "all"],
        typer.Option("--format", help="geojson (map.geojson), csv (inventory.csv), ply (map.ply)"),
    ] = "all",
    out_dir: Annotated[
        Path | None, typer.Option("--output", "-o", help="output folder; default: beside the map")
    ] = None,
    origin: Annotated[
        str | None,
        typer.Option(
            "--origin",
            help="LAT,LON[,HEIGHT] of the map origin (WGS84 degrees, metres): GeoJSON in "
            "lon/lat instead of local ENU metres",
        ),
    ] = None,
) -> None:
    """Export a map as GeoJSON (local ENU metres, or WGS84 with --origin), an inventory CSV
    (one row per landmark) and a coloured PLY point cloud.

    Example: infraslam export runs/sim11/latest --format all --origin 60.39,5.32,0 -o exports
    """
    from landmarks.export import GeoOrigin, export_map
    from landmarks.types import LandmarkMap

    map_path = source / "map.json" if source.is_dir() else source
    geo_origin = None
    if origin is not None:
        try:
            values = [float(v) for v in origin.split(",")]
        except ValueError:
            values = []
        if len(values) not in (2, 3):
            raise UserError(f"--origin {origin!r}: expected LAT,LON or LAT,LON,HEIGHT numbers")
        geo_origin = GeoOrigin(*values)
    formats = ("geojson", "csv", "ply") if fmt == "all" else (fmt,)
    written = export_map(
        LandmarkMap.load(map_path), out_dir or map_path.parent, formats, geo_origin
    )
    for path in written:
        typer.echo(str(path))


detect_app = typer.Typer(
    help="Run one frontend on one frame of a file and print what it found.",
    no_args_is_help=True,
)
app.add_typer(detect_app, name="detect")


@detect_app.command("sonar")
def detect_sonar_command(
    source: Annotated[
        Path,
        typer.Argument(
            help="a recording (.bag, .mcap, ROS2 bag folder; topic mission.topics.sonar_image) "
            "or a polar image (.png, .npy: rows range bins, columns beams port to starboard)"
        ),
    ],
    index: Annotated[int, typer.Option("--index", "-n", help="which sonar message (0: first)")] = 0,
    altitude: Annotated[
        float | None,
        typer.Option("--altitude", help="DVL altitude of base_link, m (default: config)"),
    ] = None,
    detector: Annotated[
        Literal["classical", "learned"] | None,
        typer.Option("--detector", help="classical (seed 004) or learned (seed 001)"),
    ] = None,
    plot: Annotated[
        Path | None, typer.Option("--plot", help="write a PNG of the detection")
    ] = None,
    config: ConfigOption = None,
    as_json: JsonOption = False,
) -> None:
    """Detect pipes in one forward-looking sonar frame: axis samples in the sonar frame on the
    flat seabed (altitude), their ends, score and uncertainty (largest sigma: elevation arc).

    Example: infraslam detect sonar sim11/mission.mcap --index 20 --altitude 2.0 --json
    --plot sonar.png
    """
    from frontends.sonar import SonarFrontend, detection_summary, read_sonar_frame

    cfg = config_from(config)
    sonar_cfg = cfg.frontends.sonar
    if detector is not None:
        sonar_cfg = sonar_cfg.model_copy(update={"detector": detector})
    fan, full_scale, stamp_ns = read_sonar_frame(
        source, sonar_cfg, cfg.mission.topics.sonar_image, index
    )
    frontend = SonarFrontend(sonar_cfg, cfg.rig.base_T("sonar"))
    detection = frontend.detect(fan, stamp_ns, full_scale, altitude)
    summary = {"source": str(source), "index": index, "stamp_ns": stamp_ns}
    summary |= detection_summary(detection, sonar_cfg.detector)
    if plot is not None:
        from frontends.sonar_plot import plot_detection

        summary["plot"] = str(plot_detection(fan, full_scale, detection, plot))
    if as_json:
        echo_json(summary)
        return
    typer.echo(
        f"{source} [{index}] stamp {stamp_ns} ns, {sonar_cfg.detector} detector, sonar "
        f"{summary['sonar_altitude_m']:.2f} m over the seabed: {len(summary['pipes'])} pipe(s)"
    )
    for number, pipe in enumerate(summary["pipes"]):
        typer.echo(
            f"  pipe {number}: {len(pipe['axis_sensor'])} samples, {pipe['length_m']:.2f} m, "
            f"direction {pipe['direction_sensor']}, ends {'/'.join(pipe['ends'])}, "
            f"score {pipe['score']:.2f}, sigma {pipe['sigma_m']} m"
        )


@detect_app.command("stereo")
def detect_stereo_command(
    source: Annotated[
        Path,
        typer.Argument(
            help="a point cloud (.pcd, .ply, .npy) or a recording (.bag, .mcap, ROS2 bag "
            "folder; topic mission.topics.stereo_cloud)"
        ),
    ],
    index: Annotated[int, typer.Option("--index", "-n", help="which cloud message (0: first)")] = 0,
    plot: Annotated[
        Path | None, typer.Option("--plot", help="write a PNG (top view) of the result")
    ] = None,
    config: ConfigOption = None,
    as_json: JsonOption = False,
) -> None:
    """Detect pipes, valves, elbows, tees and pipe ends in one stereo / point cloud (seed 000:
    segmentation + information extraction); positions in the sensor frame.

    Example: infraslam detect stereo ../shared/data/real/stereo_uib/pointclouds/9.pcd --json
    --plot frame9.png
    """
    import time

    from frontends.pointcloud_io import read_cloud_frame
    from frontends.stereo import StereoFrontend, observation_to_json

    cfg = config_from(config)
    cloud = read_cloud_frame(source, cfg.mission.topics.stereo_cloud, index)
    start = time.perf_counter()
    result = StereoFrontend(cfg.frontends.stereo).run(cloud)
    elapsed_ms = (time.perf_counter() - start) * 1e3
    summary = {
        "source": str(source), "index": index, "stamp_ns": cloud.stamp_ns,
        "frame_id": cloud.frame_id, "points": len(cloud), "ms": round(elapsed_ms, 1),
        "observations": [observation_to_json(o) for o in result.observations],
    }
    if plot is not None:
        from frontends.stereo_plot import plot_result

        summary["plot"] = str(plot_result(cloud, result, plot, title=str(source)))
    if as_json:
        echo_json(summary)
        return
    typer.echo(
        f"{source} [{index}]: {len(cloud)} points in {cloud.frame_id!r}, "
        f"{len(summary['observations'])} observation(s) in {elapsed_ms:.0f} ms"
    )
    def rounded(values: list[float], digits: int = 3) -> list[float]:
        return [round(v, digits) for v in values]

    for obs in summary["observations"]:
        if obs["kind"] == "pipe":
            typer.echo(
                f"  pipe     {obs['length_m']:.2f} m, diameter {obs['diameter_m']:.3f} m, from "
                f"{rounded(obs['p0'])} to {rounded(obs['p1'])}, ends {'/'.join(obs['ends'])}"
            )
            continue
        extra = ""
        if obs["kind"] == "valve":
            extra = f", {obs['valve_type']}, axis {rounded(obs['axis'], 2)}"
        typer.echo(f"  {obs['kind']:<8} at {rounded(obs['p'])}{extra}")


@app.command("simulate")
def simulate_command(
    out: Annotated[Path, typer.Option("--out", "-o", help="output folder (created)")],
    seed: Annotated[
        int | None, typer.Option("--seed", help="random seed (default: the config's seed)")
    ] = None,
    config: ConfigOption = None,
    as_json: JsonOption = False,
) -> None:
    """Simulate an inspection mission (pipe-field survey, net panel, in-pipe crawl): writes
    OUT/mission.mcap (navigation, ground truth, oracle observations, sensors),
    OUT/ground_truth/{map.json,trajectory.tum}, OUT/dead_reckoning.tum and OUT/preview/*.png.

    Example: infraslam simulate --seed 11 -o sim11 && infraslam info sim11/mission.mcap
    """
    from sim.mission import simulate

    cfg = config_from(config)
    result = simulate(cfg, out, cfg.seed if seed is None else seed)
    summary = result.summary()
    if as_json:
        echo_json(summary)
        return
    typer.echo(
        f"{result.mission_path}: {summary['duration_s']:.0f} s, {summary['distance_m']:.1f} m, "
        f"DR drift {summary['dr_final_error_percent_of_distance']:.2f} % of distance, "
        f"{sum(summary['message_counts'].values())} messages in {summary['wall_time_s']:.1f} s"
    )
    observed = ", ".join(f"{name} {count}" for name, count in summary["observation_counts"].items())
    typer.echo(f"oracle observations: {observed}")
    typer.echo(f"ground truth: {result.map_path}, {result.trajectory_path}")
    for path in result.previews:
        typer.echo(f"preview: {path}")


def _echo_map_rows(metrics: dict) -> None:
    """Print one line per landmark class of a run's `metrics.json` map section."""
    for kind, values in metrics.get("map", {}).items():
        rmse = values.get("position_rmse_m")
        typer.echo(
            f"  {kind:<9} est {values['n_est']:>3} gt {values['n_gt']:>3}  "
            f"P {values['precision']:.2f} R {values['recall']:.2f}  "
            f"RMSE {'-' if rmse is None else f'{100 * rmse:.1f} cm'}  "
            f"duplicates {values['duplicates']}"
        )


@app.command("run")
def run_command(
    mission: Annotated[
        Path, typer.Argument(help="a ROS1 .bag, a ROS2 bag folder (.db3) or an .mcap file")
    ],
    config: ConfigOption = None,
    frontends: Annotated[
        Literal["oracle", "sensors"],
        typer.Option(
            "--frontends",
            help="oracle: the simulator's oracle observation topics; sensors: the stereo and "
            "sonar frontends on mission.topics' sensor topics (frontends.runner.workers "
            "processes; LiDAR and camera have no frontend yet and are skipped)",
        ),
    ] = "oracle",
    out: Annotated[
        Path | None,
        typer.Option("--out", "-o", help="run folder (default: output.root/<mission>/<time>)"),
    ] = None,
    as_json: JsonOption = False,
) -> None:
    """Run the SLAM backend over a mission and write the run folder: config.yaml,
    trajectory_slam.tum, trajectory_dr.tum, trajectory_gt.tum (with ground truth), map.json
    and metrics.json (against DIR/ground_truth/map.json when it is next to the mission).
    With --frontends sensors, metrics.json also says what each frontend did (frames, failed
    frames, observations, CPU time) and which topics it skipped.

    Example: infraslam simulate --seed 11 -o sim11 &&
    infraslam run sim11/mission.mcap --frontends oracle -o runs/sim11

    Example (sonar only): INFRASLAM_FRONTENDS__STEREO__ENABLED=false
    infraslam run sim11/mission.mcap --frontends sensors -o runs/sim11-sonar
    """
    from slam.pipeline import run_mission

    result = run_mission(mission, config_from(config), out, frontends=frontends)
    metrics = result.metrics
    if as_json:
        echo_json(metrics)
        return
    typer.echo(f"run folder: {result.run_dir}")
    for topic, stats in metrics.get("frontends", {}).get("topics", {}).items():
        typer.echo(
            f"  {topic}: {stats['frames']} frames ({stats['failed']} failed), "
            f"{stats['observations']} observations"
        )
    trajectory = metrics.get("trajectory", {})
    if trajectory:
        slam, dr = trajectory["slam"]["ate_rmse_m"], trajectory["dr"]["ate_rmse_m"]
        typer.echo(f"ATE RMSE: SLAM {slam:.3f} m, DR {dr:.3f} m (ratio {slam / dr:.2f})")
    _echo_map_rows(metrics)
    runtime = metrics["runtime"]
    typer.echo(
        f"iSAM2 update median {runtime['isam2_update_ms_median']:.1f} ms, "
        f"p99 {runtime['isam2_update_ms_p99']:.1f} ms; backend {runtime['backend_s']:.1f} s"
    )


@app.command("demo")
def demo_command(
    out: Annotated[Path, typer.Option("--out", "-o", help="demo folder (created)")] = Path(
        "runs/demo"
    ),
    seed: Annotated[int, typer.Option("--seed", help="simulator seed")] = 11,
    config: ConfigOption = None,
) -> None:
    """Simulate the built-in inspection mission, run SLAM on it and evaluate it against ground
    truth: OUT/sim holds the mission, OUT/run the run folder (trajectories, map, metrics,
    report). Prints SLAM against dead reckoning.

    Example: infraslam demo -o runs/demo --seed 11
    """
    from eval.summary import compare_run
    from sim.mission import simulate
    from slam.pipeline import run_mission

    cfg = config_from(config)
    typer.echo(f"[1/3] simulating the default mission (seed {seed}) into {out / 'sim'}")
    simulated = simulate(cfg, out / "sim", seed)
    summary = simulated.summary()
    typer.echo(
        f"      {summary['duration_s']:.0f} s, {summary['distance_m']:.1f} m, DR drift "
        f"{summary['dr_final_error_percent_of_distance']:.2f} % of distance "
        f"({summary['wall_time_s']:.0f} s wall)"
    )
    typer.echo("[2/3] running the iSAM2 backend on the simulator's oracle observations")
    run = run_mission(simulated.mission_path, cfg, out / "run", frontends="oracle")
    typer.echo(f"[3/3] evaluating {run.run_dir}")
    typer.echo(compare_run(run.run_dir, cfg.evaluation).to_text())
    _echo_map_rows(run.metrics)
    products = sorted(p.name for p in run.run_dir.iterdir() if not p.name.startswith("."))
    typer.echo(f"run folder {run.run_dir}: {', '.join(products)}")
    if (run.run_dir / "report.html").is_file():
        typer.echo(f"report: {run.run_dir / 'report.html'}")
        typer.echo(f"view the recording with: rerun {run.run_dir / 'recording.rrd'}")
    typer.echo(
        "not in this demo yet: SLAM from the sensor frontends' own detections "
        "(run `infraslam run OUT/sim/mission.mcap --frontends sensors` to try the ones that "
        "exist) and LiDAR odometry in the pipe."
    )


def main() -> None:
    """Entry point of the console script."""
    debug = "--debug" in sys.argv[1:]
    try:
        app()  # standalone: typer prints usage errors itself and exits 2
    except USER_ERRORS as error:
        if debug:
            raise
        message = str(error).strip() or type(error).__name__
        typer.echo(f"error: {message}", err=True)
        sys.exit(2)
