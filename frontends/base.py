"""The per-message frontend interface: one decoded sensor message (plus the navigation state
the sensor needs) in, landmark observations in the sensor frame out.

A frontend is pure and works frame by frame (DESIGN.md, "Data flow"), so a runner can call it
in any process and in any order. It knows nothing of the graph: the observations carry the
rig frame name (``config.rig.base_T_<frame_id>``) the backend looks the extrinsics up with.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Protocol

from frontends.observations import LandmarkObservation


@dataclass(frozen=True)
class NavigationContext:
    """What navigation knew of ``base_link`` at a sensor frame: roll and pitch from the AHRS
    (radians, 0 when none was received yet) and the DVL altitude over the seabed (metres,
    ``None`` when the recording has none: the frontend then uses its configured value)."""

    stamp_ns: int
    roll_rad: float = 0.0
    pitch_rad: float = 0.0
    altitude_m: float | None = None


class MessageFrontend(Protocol):
    """A frontend the mission runner can call on every message of its topic."""

    frame_id: str  # rig frame of the observations (``stereo``, ``sonar``, ...)

    def process_message(
        self, message: Any, msgtype: str, navigation: NavigationContext
    ) -> list[LandmarkObservation]:
        """Observations of one decoded message of type ``msgtype``, in ``frame_id``."""
        ...
