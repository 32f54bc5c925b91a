"""Config: defaults, sparse YAML overrides, environment overrides, dump round trip, errors."""

from __future__ import annotations

import numpy as np
import pytest

from slam.config import ConfigError, dump_config, load_config


def test_dump_round_trips_byte_identical(tmp_path):
    text = dump_config(load_config())
    path = tmp_path / "full.yaml"
    path.write_text(text)
    assert dump_config(load_config(path)) == text


def test_sparse_override_changes_only_that_key(tmp_path):
    path = tmp_path / "sparse.yaml"
    path.write_text("backend:\n  keyframes:\n    distance_m: 1.25\n")
    config = load_config(path)
    assert config.backend.keyframes.distance_m == 1.25
    assert config.backend.keyframes.angle_rad == load_config().backend.keyframes.angle_rad
    again = tmp_path / "again.yaml"
    again.write_text(dump_config(config))
    assert dump_config(load_config(again)) == dump_config(config)


def test_environment_overrides_file(tmp_path, monkeypatch):
    path = tmp_path / "c.yaml"
    path.write_text("seed: 3\n")
    monkeypatch.setenv("INFRASLAM_SEED", "7")
    assert load_config(path).seed == 7
    monkeypatch.setenv("INFRASLAM_BACKEND__KEYFRAMES__DISTANCE_M", "2.5")
    assert load_config(path).backend.keyframes.distance_m == 2.5


@pytest.mark.parametrize(
    ("text", "fragments"),
    [
        (
            "backend:\n  keyframes:\n    distance_m: -1\n",
            ["backend.keyframes.distance_m", "-1", "greater than 0"],
        ),
        ("backend:\n  keyframe: {}\n", ["backend.keyframe", "allowed here", "keyframes"]),
        ("evaluation:\n  alignment: bogus\n", ["evaluation.alignment", "bogus", "se3"]),
        ("- a list\n", ["expected a mapping"]),
    ],
)
def test_invalid_config_gives_one_message(tmp_path, text, fragments):
    path = tmp_path / "bad.yaml"
    path.write_text(text)
    with pytest.raises(ConfigError) as info:
        load_config(path)
    message = str(info.value)
    assert "\n" not in message
    assert str(path) in message
    for fragment in fragments:
        assert fragment in message


def test_missing_config_file(tmp_path):
    with pytest.raises(ConfigError, match="not found"):
        load_config(tmp_path / "nope.yaml")


def test_rig_extrinsics_follow_the_frame_conventions():
    rig = load_config().rig
    base_T_stereo = rig.base_T("stereo")
    # Downward optical frame: the camera z axis (viewing direction) points down in base_link.
    assert np.allclose(base_T_stereo[:3, 2], [0.0, 0.0, -1.0], atol=1e-12)
    # Image top forward: the camera -y axis points forward.
    assert np.allclose(-base_T_stereo[:3, 1], [1.0, 0.0, 0.0], atol=1e-12)
    base_T_sonar = rig.base_T("sonar")
    assert np.isclose(np.degrees(np.arcsin(-base_T_sonar[2, 0])), 20.0)
    with pytest.raises(ConfigError, match="unknown sensor frame"):
        rig.base_T("radar")
