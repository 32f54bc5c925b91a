"""Configuration of the simulator (section ``sim``)."""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict, Field

from sim.sensors.config import SensorsConfig


class SimConfig(BaseModel):
    """Simulated inspection mission."""

    model_config = ConfigDict(extra="forbid", validate_assignment=True)

    duration_s: float = Field(240.0, gt=0.0, description="mission length, seconds of vehicle time")
    sensors: SensorsConfig = Field(SensorsConfig(), description="simulated sensors")
