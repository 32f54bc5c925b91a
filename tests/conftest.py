"""Shared test helpers: where the read-only real data lives, and running the CLI."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

PROJECT_ROOT = Path(__file__).resolve().parents[1]
REAL_DATA = PROJECT_ROOT.parent / "shared" / "data" / "real"


def real_data(relative: str) -> Path:
    """Path of a file under ../shared/data/real, or skip the test when it is absent."""
    path = REAL_DATA / relative
    if not path.exists():
        pytest.skip(f"real data {path} is absent (it lives in ../shared, outside a user's clone)")
    return path


def run_cli(
    *args: str, env: dict[str, str] | None = None, timeout_s: float = 120.0
) -> subprocess.CompletedProcess:
    """``infraslam ARGS`` in a fresh interpreter (as a user runs it), output captured."""
    return subprocess.run(
        [sys.executable, "-c", "from slam.cli import main; main()", *args],
        capture_output=True,
        text=True,
        timeout=timeout_s,
        env=env,
    )
