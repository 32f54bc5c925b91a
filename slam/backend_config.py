"""Configuration of the backend: keyframes, factors, association, iSAM2 (section ``backend``)."""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict, Field


class KeyframeConfig(BaseModel):
    """When odometry makes a new keyframe (whichever threshold is crossed first)."""

    model_config = ConfigDict(extra="forbid", validate_assignment=True)

    distance_m: float = Field(0.5, gt=0.0, description="translation since the last keyframe, metres")
    angle_rad: float = Field(0.2, gt=0.0, description="rotation since the last keyframe, radians")
    interval_s: float = Field(2.0, gt=0.0, description="time since the last keyframe, seconds")


class BackendConfig(BaseModel):
    """Factor-graph backend settings."""

    model_config = ConfigDict(extra="forbid", validate_assignment=True)

    keyframes: KeyframeConfig = Field(KeyframeConfig(), description="keyframe selection")
