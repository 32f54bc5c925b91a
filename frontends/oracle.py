"""The oracle frontend: the simulator's ground-truth observations, carried as JSON in
``std_msgs/msg/String`` messages on ``<mission.topics.oracle_prefix>/<sensor>``. This module is
the one definition of that format (the simulator encodes with it, ``--frontends oracle``
decodes with it).

One message is one detector frame::

    {"schema": "infraslam.oracle/1", "stamp_ns": int, "frame_id": "stereo",
     "observations": [
        {"type": "point", "stamp_ns": ..., "frame_id": ..., "kind": "valve",
         "p_sensor": [x, y, z], "covariance": [[3x3]], "attributes": {...}, "score": s},
        {"type": "pipe", "stamp_ns": ..., "frame_id": ..., "axis_sensor": [[x, y, z], ...],
         "covariances": [[[3x3]], ...], "diameter_m": d, "ends": ["cut", "elbow"], "score": s},
        {"type": "plane", "stamp_ns": ..., "frame_id": ..., "normal": [x, y, z],
         "distance_m": d, "covariance": [[3x3]], "panel_hint": null}],
     "labels": ["valve-0", null, ...]}

Geometry is in the sensor frame ``frame_id`` (see frontends/observations.py). ``labels`` names
the ground-truth landmark behind each observation (``null`` for a false positive); it is for
evaluation only: :func:`decode` ignores it, :func:`decode_labels` reads it. Floats are written
with ``repr`` precision, so decode(encode(x)) == x exactly.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from typing import Any

import numpy as np

from frontends.observations import (
    LandmarkObservation,
    PipeEnd,
    PipeObservation,
    PlaneObservation,
    PointKind,
    PointObservation,
)
from slam.mission import typestore

ORACLE_SCHEMA = "infraslam.oracle/1"
ORACLE_MSGTYPE = "std_msgs/msg/String"


def _point(obs: PointObservation) -> dict[str, Any]:
    return {
        "type": "point",
        "stamp_ns": int(obs.stamp_ns),
        "frame_id": obs.frame_id,
        "kind": str(obs.kind),
        "p_sensor": obs.p_sensor.tolist(),
        "covariance": obs.covariance.tolist(),
        "attributes": obs.attributes,
        "score": float(obs.score),
    }


def _pipe(obs: PipeObservation) -> dict[str, Any]:
    return {
        "type": "pipe",
        "stamp_ns": int(obs.stamp_ns),
        "frame_id": obs.frame_id,
        "axis_sensor": obs.axis_sensor.tolist(),
        "covariances": obs.covariances.tolist(),
        "diameter_m": float(obs.diameter_m),
        "ends": [str(end) for end in obs.ends],
        "score": float(obs.score),
    }


def _plane(obs: PlaneObservation) -> dict[str, Any]:
    return {
        "type": "plane",
        "stamp_ns": int(obs.stamp_ns),
        "frame_id": obs.frame_id,
        "normal": obs.normal.tolist(),
        "distance_m": float(obs.distance_m),
        "covariance": obs.covariance.tolist(),
        "panel_hint": obs.panel_hint,
    }


def encode_text(
    stamp_ns: int,
    frame_id: str,
    observations: Sequence[LandmarkObservation],
    labels: Sequence[str | None] | None = None,
) -> str:
    """The JSON text of one frame."""
    if labels is not None and len(labels) != len(observations):
        raise ValueError(f"encode: {len(labels)} labels for {len(observations)} observations")
    encoders = {PointObservation: _point, PipeObservation: _pipe, PlaneObservation: _plane}
    items = []
    for obs in observations:
        encoder = encoders.get(type(obs))
        if encoder is None:
            raise ValueError(f"encode: cannot encode a {type(obs).__name__}")
        items.append(encoder(obs))
    document = {
        "schema": ORACLE_SCHEMA,
        "stamp_ns": int(stamp_ns),
        "frame_id": frame_id,
        "observations": items,
        "labels": list(labels) if labels is not None else [None] * len(items),
    }
    return json.dumps(document, allow_nan=False)


def encode(
    stamp_ns: int,
    frame_id: str,
    observations: Sequence[LandmarkObservation],
    labels: Sequence[str | None] | None = None,
) -> Any:
    """One frame as a ``std_msgs/msg/String`` message."""
    return typestore(2).types[ORACLE_MSGTYPE](
        data=encode_text(stamp_ns, frame_id, observations, labels)
    )


def _document(message: Any) -> dict[str, Any]:
    text = message if isinstance(message, str) else getattr(message, "data", None)
    if not isinstance(text, str):
        raise ValueError(f"oracle: expected a std_msgs/String or str, got {type(message).__name__}")
    try:
        document = json.loads(text)
    except json.JSONDecodeError as error:
        raise ValueError(f"oracle: message is not JSON ({error})") from None
    if not isinstance(document, dict) or document.get("schema") != ORACLE_SCHEMA:
        schema = document.get("schema") if isinstance(document, dict) else None
        raise ValueError(f"oracle: expected schema {ORACLE_SCHEMA!r}, got {schema!r}")
    return document


def _observation(item: dict[str, Any]) -> LandmarkObservation:
    kind = item.get("type")
    if kind not in ("point", "pipe", "plane"):
        raise ValueError(
            f"oracle: unknown observation type {kind!r}, expected point, pipe or plane"
        )
    common = {"stamp_ns": int(item["stamp_ns"]), "frame_id": str(item["frame_id"])}
    if kind == "point":
        return PointObservation(
            **common,
            kind=PointKind(item["kind"]),
            p_sensor=np.array(item["p_sensor"]),
            covariance=np.array(item["covariance"]),
            attributes=dict(item["attributes"]),
            score=float(item["score"]),
        )
    if kind == "pipe":
        ends = item["ends"]
        return PipeObservation(
            **common,
            axis_sensor=np.array(item["axis_sensor"]),
            covariances=np.array(item["covariances"]),
            diameter_m=float(item["diameter_m"]),
            ends=(PipeEnd(ends[0]), PipeEnd(ends[1])),
            score=float(item["score"]),
        )
    return PlaneObservation(
        **common,
        normal=np.array(item["normal"]),
        distance_m=float(item["distance_m"]),
        covariance=np.array(item["covariance"]),
        panel_hint=item.get("panel_hint"),
    )


def decode(message: Any) -> list[LandmarkObservation]:
    """The observations of one oracle frame (a ``std_msgs/String`` or its text)."""
    document = _document(message)
    try:
        return [_observation(item) for item in document["observations"]]
    except (KeyError, TypeError) as error:
        raise ValueError(f"oracle: malformed observation ({error!r})") from None


def decode_labels(message: Any) -> list[str | None]:
    """The ground-truth landmark id behind each observation (None: false positive)."""
    return list(_document(message)["labels"])
