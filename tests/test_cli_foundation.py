"""The CLI's foundation: version, dump-config round trip, one-line user errors."""

from __future__ import annotations

from conftest import run_cli


def test_version():
    result = run_cli("--version")
    assert result.returncode == 0
    assert result.stdout.startswith("infraslam ")


def test_dump_config_round_trips_through_therun_cli(tmp_path):
    first = run_cli("dump-config")
    assert first.returncode == 0, first.stderr
    path = tmp_path / "that.yaml"
    path.write_text(first.stdout)
    second = run_cli("dump-config", "--config", str(path))
    assert second.returncode == 0, second.stderr
    assert second.stdout == first.stdout
    assert first.stdout.lstrip().startswith("#")


def test_user_error_is_one_line_and_debug_shows_traceback(tmp_path):
    path = tmp_path / "bad.yaml"
    path.write_text("backend:\n  keyframes:\n    distance_m: nope\n")
    result = run_cli("dump-config", "--config", str(path))
    assert result.returncode != 0
    assert result.stderr.strip().count("\n") == 0
    assert "backend.keyframes.distance_m" in result.stderr and "nope" in result.stderr
    debug = run_cli("--debug", "dump-config", "--config", str(path))
    assert debug.returncode != 0 and "Traceback" in debug.stderr


def test_help_has_worked_examples():
    result = run_cli("--help")
    assert result.returncode == 0
    assert "infraslam info" in result.stdout
