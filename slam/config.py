"""Typed configuration: pydantic models, defaults in code, sparse YAML and environment overrides.

Priority (highest first): environment variables ``INFRASLAM_<SECTION>__<KEY>=value``, the
YAML file given with ``--config``, the defaults below. Every model forbids unknown keys.

Each section's model lives beside the code it configures (``slam/backend_config.py``,
``sim/config.py``, ``frontends/config.py``, ``eval/config.py``); this module composes them
and owns loading and the commented YAML dump.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError
from pydantic_settings import BaseSettings, PydanticBaseSettingsSource, SettingsConfigDict
from scipy.spatial.transform import Rotation

from eval.config import EvaluationConfig
from frontends.config import FrontendsConfig
from sim.config import SimConfig
from slam.backend_config import BackendConfig

ENV_PREFIX = "INFRASLAM_"


class ConfigError(ValueError):
    """A configuration problem, with one message naming the key, the value and what is allowed."""


class StrictModel(BaseModel):
    """Base of every config section: unknown keys are errors, assignments are validated."""

    model_config = ConfigDict(extra="forbid", validate_assignment=True)


class Extrinsic(StrictModel):
    """A sensor mounting ``base_T_sensor``: translation then fixed-axis roll, pitch, yaw."""

    translation_m: tuple[float, float, float] = Field(
        (0.0, 0.0, 0.0), description="sensor origin in base_link (FLU), metres"
    )
    rpy_rad: tuple[float, float, float] = Field(
        (0.0, 0.0, 0.0),
        description="rotation base_R_sensor = Rz(yaw) Ry(pitch) Rx(roll), radians",
    )

    def matrix(self) -> np.ndarray:
        """The 4x4 ``base_T_sensor``."""
        transform = np.eye(4)
        transform[:3, :3] = Rotation.from_euler("xyz", self.rpy_rad).as_matrix()
        transform[:3, 3] = self.translation_m
        return transform


_PI = 3.141592653589793


class RigConfig(StrictModel):
    """Sensor extrinsics. Camera frames are optical (RDF); sonar and LiDAR frames are FLU."""

    base_T_stereo: Extrinsic = Field(
        Extrinsic(translation_m=(0.3, 0.0, -0.2), rpy_rad=(_PI, 0.0, -_PI / 2)),
        description="downward-looking stereo rig, left camera optical frame (image top forward)",
    )
    base_T_sonar: Extrinsic = Field(
        Extrinsic(translation_m=(0.6, 0.0, -0.1), rpy_rad=(0.0, 0.3490658503988659, 0.0)),
        description="forward-looking sonar, x along the boresight, tilted 20 degrees down",
    )
    base_T_lidar: Extrinsic = Field(
        Extrinsic(translation_m=(0.0, 0.0, 0.15)), description="LiDAR (VLP-16 style), FLU"
    )
    base_T_camera: Extrinsic = Field(
        Extrinsic(translation_m=(0.5, 0.0, 0.0), rpy_rad=(-_PI / 2, 0.0, -_PI / 2)),
        description="forward-looking monocular camera, optical frame",
    )

    def base_T(self, sensor: str) -> np.ndarray:
        """``base_T_<sensor>`` as 4x4 for a sensor name (``stereo``, ``sonar``, ...);
        ``base_link`` gives the identity."""
        if sensor == "base_link":
            return np.eye(4)
        field = f"base_T_{sensor}"
        if field not in type(self).model_fields:
            allowed = [name.removeprefix("base_T_") for name in type(self).model_fields]
            raise ConfigError(f"rig: unknown sensor frame {sensor!r}, expected one of {allowed}")
        return getattr(self, field).matrix()


class TopicsConfig(StrictModel):
    """Topic names in a mission recording. An empty name means the stream is absent."""

    odometry: str = Field("/nav/odometry", description="dead reckoning, nav_msgs/Odometry")
    ground_truth: str = Field(
        "/sim/ground_truth/odometry", description="ground-truth pose, nav_msgs/Odometry (optional)"
    )
    imu: str = Field("/nav/imu", description="AHRS attitude, sensor_msgs/Imu (optional)")
    depth: str = Field(
        "/nav/depth",
        description="depth sensor, geometry_msgs/PoseWithCovarianceStamped z (optional)",
    )
    altitude: str = Field(
        "/nav/altitude",
        description="DVL altitude over the seabed, sensor_msgs/Range (optional; +inf: no bottom "
        "lock, REP 117); the sonar frontend's flat seabed uses it",
    )
    stereo_cloud: str = Field(
        "/stereo/points", description="stereo point cloud, sensor_msgs/PointCloud2"
    )
    sonar_image: str = Field(
        "/sonar/image",
        description="forward-looking sonar, marine_acoustic_msgs/ProjectedSonarImage",
    )
    lidar_cloud: str = Field("/lidar/points", description="LiDAR scan, sensor_msgs/PointCloud2")
    camera_image: str = Field(
        "/camera/image_raw", description="monocular camera, sensor_msgs/Image"
    )
    camera_info: str = Field(
        "/camera/camera_info", description="camera intrinsics, sensor_msgs/CameraInfo"
    )
    oracle_prefix: str = Field(
        "/sim/oracle", description="prefix of the simulator's oracle observation topics"
    )


class MissionConfig(StrictModel):
    """What to read from a recording."""

    name: str = Field("", description="mission name for the run folder; empty: from the file name")
    topics: TopicsConfig = Field(TopicsConfig(), description="topic mapping")
    start_offset_s: float = Field(0.0, ge=0.0, description="skip this much from the start")
    duration_s: float = Field(0.0, ge=0.0, description="process only this long; 0: to the end")


class OutputConfig(StrictModel):
    """What a run writes."""

    root: str = Field("runs", description="root folder of run folders")
    write_report: bool = Field(True, description="write report.html")
    write_recording: bool = Field(True, description="write recording.rrd for rerun")
    write_exports: bool = Field(True, description="write map.geojson, inventory.csv, map.ply")


class InfraslamConfig(BaseSettings):
    """The whole configuration of an infraslam run."""

    model_config = SettingsConfigDict(
        extra="forbid",
        env_prefix=ENV_PREFIX,
        env_nested_delimiter="__",
        validate_assignment=True,
    )

    seed: int = Field(0, description="random seed for everything stochastic")
    mission: MissionConfig = Field(MissionConfig(), description="recording and topics")
    rig: RigConfig = Field(RigConfig(), description="sensor extrinsics")
    frontends: FrontendsConfig = Field(FrontendsConfig(), description="per-sensor frontends")
    backend: BackendConfig = Field(
        BackendConfig(), description="keyframes, factors, association, iSAM2"
    )
    evaluation: EvaluationConfig = Field(
        EvaluationConfig(), description="metrics against ground truth"
    )
    output: OutputConfig = Field(OutputConfig(), description="run folder contents")
    sim: SimConfig = Field(SimConfig(), description="the simulator (infraslam simulate)")

    @classmethod
    def settings_customise_sources(
        cls,
        settings_cls: type[BaseSettings],
        init_settings: PydanticBaseSettingsSource,
        env_settings: PydanticBaseSettingsSource,
        dotenv_settings: PydanticBaseSettingsSource,
        file_secret_settings: PydanticBaseSettingsSource,
    ) -> tuple[PydanticBaseSettingsSource, ...]:
        # The environment overrides the YAML file (passed as init kwargs).
        return (env_settings, init_settings)


def _describe_error(error: ValidationError, source: str) -> str:
    first = error.errors()[0]
    key = ".".join(str(part) for part in first["loc"]) or "(root)"
    value = first.get("input")
    if first["type"] == "extra_forbidden":
        parent = _model_at(key.rsplit(".", 1)[0] if "." in key else "")
        allowed = sorted(type(parent).model_fields) if parent is not None else []
        return f"{source}: unknown config key {key!r}; allowed here: {', '.join(allowed)}"
    shown = json.dumps(value, default=str) if not isinstance(value, dict) else "{...}"
    more = f" (and {len(error.errors()) - 1} more)" if len(error.errors()) > 1 else ""
    return f"{source}: config key {key!r} = {shown}: {first['msg']}{more}"


def _model_at(dotted: str) -> BaseModel | None:
    node: Any = InfraslamConfig()
    for part in filter(None, dotted.split(".")):
        node = getattr(node, part, None)
        if not isinstance(node, BaseModel):
            return None
    return node


def load_config(path: str | Path | None = None) -> InfraslamConfig:
    """Defaults, overridden by the YAML file at ``path`` (sparse), overridden by the environment."""
    overrides: dict[str, Any] = {}
    source = "defaults"
    if path is not None:
        path = Path(path)
        source = str(path)
        if not path.is_file():
            raise ConfigError(f"{path}: config file not found")
        try:
            loaded = yaml.safe_load(path.read_text())
        except yaml.YAMLError as error:
            raise ConfigError(f"{path}: not valid YAML ({error})".splitlines()[0]) from None
        if loaded is None:
            loaded = {}
        if not isinstance(loaded, dict):
            raise ConfigError(
                f"{path}: expected a mapping of config sections, got {type(loaded).__name__}"
            )
        overrides = loaded
    env_keys = [key for key in os.environ if key.startswith(ENV_PREFIX)]
    if env_keys:
        source += f" + environment ({', '.join(sorted(env_keys))})"
    try:
        return InfraslamConfig(**overrides)
    except ValidationError as error:
        raise ConfigError(_describe_error(error, source)) from None


def _yaml_scalar(value: Any) -> str:
    if isinstance(value, float):
        return repr(value)
    text = yaml.safe_dump(value, default_flow_style=True, width=10_000).strip()
    return text.removesuffix("\n...").strip()


def _dump_model(model: BaseModel, indent: int, lines: list[str]) -> None:
    pad = "  " * indent
    for name, info in type(model).model_fields.items():
        value = getattr(model, name)
        if info.description:
            lines.append(f"{pad}# {info.description}")
        if isinstance(value, BaseModel):
            lines.append(f"{pad}{name}:")
            _dump_model(value, indent + 1, lines)
        elif (
            isinstance(value, dict)
            and value
            and all(isinstance(v, BaseModel) for v in value.values())
        ):
            lines.append(f"{pad}{name}:")
            for key, item in value.items():
                lines.append(f"{pad}  {_yaml_scalar(key)}:")
                _dump_model(item, indent + 2, lines)
        else:
            lines.append(f"{pad}{name}: {_yaml_scalar(_plain(value))}")


def _plain(value: Any) -> Any:
    if isinstance(value, tuple | list):
        return [_plain(v) for v in value]
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, BaseModel):
        return value.model_dump(mode="json")
    if hasattr(value, "value") and not isinstance(value, int | float | str | bool):
        return value.value
    return value


def dump_config(config: InfraslamConfig) -> str:
    """The full config as commented YAML; loading it back gives the same config and dump."""
    lines = ["# infraslam configuration (every key; a file may set any subset)"]
    _dump_model(config, 0, lines)
    return "\n".join(lines) + "\n"
