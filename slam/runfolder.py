"""Run folders and atomic file writes.

A run folder is ``<root>/<mission>/<YYYY-mm-dd_HH-MM-SS>/`` with a ``latest`` link beside it.
Every file is written to a temporary name in the same folder and renamed into place, so a
crash never leaves a half-written file under its final name.
"""

from __future__ import annotations

import contextlib
import datetime as dt
import json
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import IO, Any


@contextlib.contextmanager
def atomic_open(path: str | Path, mode: str = "w") -> Iterator[IO[Any]]:
    """Open ``path`` for writing through a temporary file renamed into place on success."""
    if mode not in ("w", "wb"):
        raise ValueError(f"atomic_open: mode must be 'w' or 'wb', got {mode!r}")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp_name = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    # mkstemp creates the file 0600; give it the mode an ordinary open() would (0666 - umask).
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp_name, 0o666 & ~umask)
    try:
        with os.fdopen(fd, mode) as handle:
            yield handle
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(tmp_name, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp_name)
        raise


def atomic_write_text(path: str | Path, text: str) -> Path:
    """Write ``text`` to ``path`` atomically; returns the path."""
    with atomic_open(path, "w") as handle:
        handle.write(text)
    return Path(path)


def atomic_write_bytes(path: str | Path, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically; returns the path."""
    with atomic_open(path, "wb") as handle:
        handle.write(data)
    return Path(path)


def atomic_write_json(path: str | Path, obj: Any) -> Path:
    """Write ``obj`` as indented JSON atomically (NaN is refused: JSON has no NaN)."""
    return atomic_write_text(
        path, json.dumps(obj, indent=2, sort_keys=False, allow_nan=False) + "\n"
    )


def atomic_temp_path(path: str | Path) -> Path:
    """A temporary sibling of ``path`` for tools that write a file themselves; rename it
    into place with ``os.replace(tmp, path)`` when done."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    return path.with_name(f".{path.name}.{os.getpid()}.tmp")


def mission_name(mission_path: str | Path) -> str:
    """A folder-safe mission name from its path (``D/mission.mcap`` -> ``D``'s name if generic)."""
    path = Path(mission_path)
    stem = path.stem if path.is_file() or path.suffix else path.name
    if stem in ("mission", "bag", "recording") and path.parent.name:
        stem = path.parent.name
    return "".join(c if c.isalnum() or c in "-_." else "_" for c in stem) or "mission"


def create_run_folder(root: str | Path, mission: str, now: dt.datetime | None = None) -> Path:
    """Create ``root/mission/<timestamp>`` (unique) and point ``root/mission/latest`` at it."""
    now = now or dt.datetime.now()
    base = Path(root) / mission
    base.mkdir(parents=True, exist_ok=True)
    stamp = now.strftime("%Y-%m-%d_%H-%M-%S")
    folder = base / stamp
    suffix = 1
    while True:
        try:
            folder.mkdir()
            break
        except FileExistsError:
            folder = base / f"{stamp}_{suffix}"
            suffix += 1
    link = base / "latest"
    tmp_link = base / f".latest.{os.getpid()}.tmp"
    with contextlib.suppress(FileNotFoundError):
        tmp_link.unlink()
    tmp_link.symlink_to(folder.name)
    os.replace(tmp_link, link)
    return folder
