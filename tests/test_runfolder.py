"""Run folders and atomic writes."""

from __future__ import annotations

import datetime as dt

import pytest

from slam.runfolder import atomic_open, atomic_write_json, create_run_folder, mission_name


def test_run_folder_layout_and_latest_link(tmp_path):
    now = dt.datetime(2026, 12, 14, 10, 30, 5)
    first = create_run_folder(tmp_path, "survey", now)
    second = create_run_folder(tmp_path, "survey", now)
    assert first.name == "2026-12-14_10-30-05"
    assert second != first and second.parent == first.parent
    latest = tmp_path / "survey" / "latest"
    assert latest.is_symlink() and latest.resolve() == second.resolve()


def test_failed_write_leaves_no_file_under_the_final_name(tmp_path):
    target = tmp_path / "metrics.json"
    atomic_write_json(target, {"a": 1})
    with pytest.raises(RuntimeError), atomic_open(target) as handle:
        handle.write('{"half": ')
        raise RuntimeError("crash mid-write")
    assert target.read_text().strip().endswith("}")
    assert '"a": 1' in target.read_text()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["metrics.json"]


def test_json_refuses_nan(tmp_path):
    with pytest.raises(ValueError):
        atomic_write_json(tmp_path / "m.json", {"x": float("nan")})
    assert not (tmp_path / "m.json").exists()


def test_mission_name():
    assert mission_name("/data/sim11/mission.mcap") == "sim11"
    assert mission_name("/data/dive 3.bag") == "dive_3"


def test_atomic_write_gives_ordinary_permissions(tmp_path):
    import os

    target = atomic_write_json(tmp_path / "m.json", {"a": 1})
    umask = os.umask(0)
    os.umask(umask)
    assert target.stat().st_mode & 0o777 == 0o666 & ~umask
