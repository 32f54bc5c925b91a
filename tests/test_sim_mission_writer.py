"""MissionWriter (slam/mission.py), the simulator's recorder: failures leave nothing behind and
never hide the error that caused them."""

from __future__ import annotations

import numpy as np
import pytest
from mcap.records import Chunk
from mcap.stream_reader import StreamReader
from rosbags.rosbag2 import Writer

from slam.mission import WRITE_ZSTD_LEVEL, MissionWriter, array_to_pointcloud2, zstd


def _raise(error: BaseException):
    """A Writer method that fails with ``error``."""

    def broken(self):
        raise error

    return broken


@pytest.mark.parametrize(
    "method, error",
    [("open", OSError("disk full")), ("close", RuntimeError("close failed"))],
)
def test_a_failing_open_or_close_is_raised_and_leaves_nothing(tmp_path, monkeypatch, method, error):
    monkeypatch.setattr(Writer, method, _raise(error))
    with pytest.raises(type(error), match=str(error)), MissionWriter(tmp_path / "m.mcap"):
        pass
    assert list(tmp_path.iterdir()) == []


def test_a_failing_abort_does_not_replace_the_blocks_exception(tmp_path, monkeypatch):
    monkeypatch.setattr(Writer, "abort", _raise(RuntimeError("abort failed")))
    monkeypatch.setattr(
        Writer, "close", _raise(AssertionError("a discarded file is aborted, not closed"))
    )
    with (
        pytest.raises(KeyError, match="the block's own") as raised,
        MissionWriter(tmp_path / "m.mcap") as writer,
    ):
        writer.add_topic("/x", "std_msgs/msg/String")
        raise KeyError("the block's own")
    assert any("abort failed" in note for note in raised.value.__notes__)
    assert list(tmp_path.iterdir()) == []


def test_chunks_are_compressed_at_the_writers_zstd_level(tmp_path):
    # A noisy cloud, as the simulator's: zstd's levels give different sizes for it.
    rng = np.random.default_rng(0)
    cloud = np.zeros(20_000, dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4")])
    for name in ("x", "y", "z"):
        cloud[name] = np.round(rng.normal(0.0, 1.0, len(cloud)), 3)
    path = tmp_path / "m.mcap"
    with MissionWriter(path) as writer:
        writer.add_topic("/points", "sensor_msgs/msg/PointCloud2")
        writer.write("/points", 1, array_to_pointcloud2(cloud, 1, "stereo"))
    with path.open("rb") as handle:
        chunks = [r for r in StreamReader(handle, emit_chunks=True).records if isinstance(r, Chunk)]
    assert chunks and {c.compression for c in chunks} == {"zstd"}
    for chunk in chunks:
        raw = zstd.decompress(chunk.data)
        assert len(zstd.compress(raw, level=3)) != len(zstd.compress(raw, level=WRITE_ZSTD_LEVEL))
        assert len(chunk.data) == len(zstd.compress(raw, level=WRITE_ZSTD_LEVEL))
