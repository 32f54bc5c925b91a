"""The ``infraslam`` command line: the one module that sees every package.

User errors (bad files, bad config, bad arguments) exit non-zero with one short message and
no traceback; ``--debug`` shows the traceback.
"""

from __future__ import annotations

import json
import sys
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Annotated

import typer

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
