"""Shared test fixtures: where the read-only real data lives."""

from __future__ import annotations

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
