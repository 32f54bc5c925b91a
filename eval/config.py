"""Configuration of evaluation against ground truth (section ``evaluation``)."""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field

# Trajectory alignments before ATE (see eval/align.py for what each one fits).
AlignmentMethod = Literal["none", "se3", "sim3", "4dof"]
# The KITTI odometry devkit's sub-sequence lengths for drift, metres.
KITTI_SEGMENT_LENGTHS_M = (100.0, 200.0, 300.0, 400.0, 500.0, 600.0, 700.0, 800.0)


class EvaluationConfig(BaseModel):
    """Trajectory and map metrics. Defaults follow evo (``evo_ape -a``, ``evo_rpe``) and the
    KITTI odometry devkit, so numbers compare with published ones."""

    model_config = ConfigDict(extra="forbid", validate_assignment=True)

    alignment: AlignmentMethod = Field(
        "se3", description="trajectory alignment before ATE: none, se3, sim3 or 4dof (yaw + xyz)"
    )
    max_diff_s: float = Field(0.01, gt=0.0, description="timestamp association tolerance, seconds")
    offset_s: float = Field(
        0.0,
        description="added to the estimate's stamps before association (t_ref = t_est + offset), s",
    )
    n_to_align: int | None = Field(
        None, ge=2, description="fit the alignment to the first N matched poses; null: all poses"
    )
    rpe_delta: float = Field(
        1.0, gt=0.0, description="RPE pair spacing, in rpe_delta_unit (frames: an integer)"
    )
    rpe_delta_unit: Literal["f", "m"] = Field(
        "f", description="unit of rpe_delta: f = frames (matched poses), m = metres travelled"
    )
    rpe_all_pairs: bool = Field(
        False, description="RPE over every pose pair at the delta, not only consecutive ones"
    )
    drift_segment_lengths_m: tuple[float, ...] = Field(
        KITTI_SEGMENT_LENGTHS_M,
        min_length=1,
        description="KITTI drift sub-sequence lengths, metres (shorten them for short missions)",
    )
    drift_step_frames: int = Field(
        10, ge=1, description="KITTI drift: a sub-sequence starts every this many matched poses"
    )
    map_gate_m: dict[str, float] = Field(
        {"valve": 0.5, "elbow": 0.5, "tee": 0.5, "pipe_end": 0.5, "hole": 0.3, "defect": 0.3,
         "pipe_run": 0.5, "panel": 0.5},
        description="map matching gate per class, metres: point distance; for pipe_run the "
        "endpoint-to-line distance; for panel the true centre's distance from the plane",
    )
    map_angle_gate_rad: float = Field(
        0.5236, gt=0.0,
        description="map matching gate on pipe-run direction and panel normal, radians",
    )
