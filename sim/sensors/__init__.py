"""Simulated sensors: stereo, forward-looking sonar, LiDAR and camera, ray-cast against the world.

``from sim.sensors import SensorSuite`` is the entry point (see ``sim.sensors.suite``). It is
imported lazily so that loading the configuration (``sim.sensors.config``) never pulls in
open3d.
"""

from __future__ import annotations

from typing import Any

__all__ = ["SensorSuite"]


def __getattr__(name: str) -> Any:
    if name == "SensorSuite":
        from sim.sensors.suite import SensorSuite

        return SensorSuite
    raise AttributeError(f"module 'sim.sensors' has no attribute {name!r}")
