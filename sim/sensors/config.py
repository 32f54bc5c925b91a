"""Configuration of the simulated sensors (section ``sim.sensors``)."""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict, Field


class SensorsConfig(BaseModel):
    """Which simulated sensors run, and their models."""

    model_config = ConfigDict(extra="forbid", validate_assignment=True)

    enabled: bool = Field(True, description="simulate sensor data (off: navigation and oracle only)")
