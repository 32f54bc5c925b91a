"""Configuration of evaluation against ground truth (section ``evaluation``)."""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field


class EvaluationConfig(BaseModel):
    """Trajectory and map metrics."""

    model_config = ConfigDict(extra="forbid", validate_assignment=True)

    alignment: Literal["none", "se3", "sim3", "4dof"] = Field(
        "se3", description="trajectory alignment before ATE: none, se3, sim3 or 4dof (yaw + xyz)"
    )
    max_diff_s: float = Field(0.01, gt=0.0, description="timestamp association tolerance, seconds")
