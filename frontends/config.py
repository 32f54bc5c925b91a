"""Configuration of the per-sensor frontends (section ``frontends``)."""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict, Field


class StereoConfig(BaseModel):
    """Stereo / point-cloud frontend (seed 000)."""

    model_config = ConfigDict(extra="forbid", validate_assignment=True)

    enabled: bool = Field(True, description="run this frontend when its topic is present")


class SonarConfig(BaseModel):
    """Forward-looking sonar frontend (seeds 001 and 004)."""

    model_config = ConfigDict(extra="forbid", validate_assignment=True)

    enabled: bool = Field(True, description="run this frontend when its topic is present")


class FrontendsConfig(BaseModel):
    """All frontends."""

    model_config = ConfigDict(extra="forbid", validate_assignment=True)

    stereo: StereoConfig = Field(StereoConfig(), description="stereo point clouds")
    sonar: SonarConfig = Field(SonarConfig(), description="forward-looking sonar images")
