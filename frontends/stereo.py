"""Stereo / point-cloud frontend (seed 000): a cloud in, pipe and point observations out.

``segment`` labels pipe and valve points (``StereoConfig.segmentation``: geometric, no training,
``frontends.segmentation``; learned, the EdgeConv network of ``frontends.stereo_learned``; or
both, the network's labels confirmed by cylinder fits, the geometric one where none is);
``frontends.iea`` extracts runs, valves, elbows, tees and pipe ends; this module turns them into
``PipeObservation`` / ``PointObservation`` in the sensor frame with covariances from the
stereo noise model of the rig (``StereoConfig``): a point triangulated from pixel (u, v) and
disparity d = f b / z has the covariance J diag(su^2, su^2, sd^2) J^T, J = d(x, y, z)/d(u, v, d),
so the range sigma is z^2 sd / (f b) and the lateral one z su / f. The same path takes LiDAR or
laser clouds: give them their own noise values.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from frontends.config import StereoConfig
from frontends.iea import Extraction, extract
from frontends.observations import PipeEnd, PipeObservation, PointKind, PointObservation
from frontends.pointcloud_io import Cloud, cloud_from_pointcloud2
from frontends.segmentation import Segmentation, segment_geometric


def stereo_covariance(p_sensor: np.ndarray, cfg: StereoConfig) -> np.ndarray:
    """3x3 covariance of a stereo point (camera optical frame, z forward) from the pixel and
    disparity noise of the rig (see the module docstring)."""
    x, y, z = (float(c) for c in p_sensor)
    z = max(z, 1e-3)
    f, b = cfg.focal_px, cfg.baseline_m
    d = f * b / z
    u, v = f * x / z, f * y / z
    jac = np.array([[b / d, 0.0, -u * b / d**2], [0.0, b / d, -v * b / d**2],
                    [0.0, 0.0, -f * b / d**2]])
    noise = np.diag([cfg.pixel_noise_px**2, cfg.pixel_noise_px**2, cfg.disparity_noise_px**2])
    return jac @ noise @ jac.T


@dataclass(frozen=True)
class StereoResult:
    """One frame's segmentation, extraction and observations."""

    segmentation: Segmentation
    extraction: Extraction
    observations: list[PipeObservation | PointObservation]


_END_KIND = {"cut": PipeEnd.CUT, "end": PipeEnd.END, "elbow": PipeEnd.ELBOW, "tee": PipeEnd.TEE,
             "valve": PipeEnd.VALVE}


class StereoFrontend:
    """Per-frame stereo frontend: ``process(cloud)`` -> observations (pure, no state)."""

    def __init__(self, cfg: StereoConfig | None = None) -> None:
        self.cfg = cfg or StereoConfig()
        self._learned = None
        if self.cfg.segmentation != "geometric":
            from frontends.stereo_learned import LearnedSegmenter

            self._learned = LearnedSegmenter(self.cfg)

    def segment(self, cloud: Cloud) -> Segmentation:
        """Per-point labels (0 background, 1 pipe, 2 valve) of ``cloud`` by the configured
        segmentation (geometric, learned, or learned confirmed by the geometry, the geometric
        one where the network has no pipe the geometry confirms)."""
        if self._learned is None:
            return segment_geometric(cloud, self.cfg)
        learned = self._learned.segment(cloud)
        if self.cfg.segmentation == "learned":
            return learned
        from frontends.stereo_learned import confirm_with_geometry

        confirmed = confirm_with_geometry(cloud.xyz, cloud.rgb, learned.labels, self.cfg)
        if confirmed.cylinders:
            return confirmed
        # The network confirms no pipe: the cloud may be unlike its training set (what the
        # no-training segmentation is for), or hold no pipe, where the geometry finds none.
        return segment_geometric(cloud, self.cfg)

    def run(self, cloud: Cloud) -> StereoResult:
        """Segmentation, IEA and observations of one cloud."""
        in_range = cloud.xyz[:, 2] < self.cfg.max_range_m
        if not in_range.all():
            rgb = None if cloud.rgb is None else cloud.rgb[in_range]
            cloud = Cloud(cloud.xyz[in_range], rgb, cloud.stamp_ns, cloud.frame_id)
        segmentation = self.segment(cloud)
        extraction = extract(cloud.xyz, segmentation.labels, self.cfg, segmentation.cylinders)
        return StereoResult(segmentation, extraction, self.observations(extraction, cloud))

    def process(self, cloud: Cloud) -> list[PipeObservation | PointObservation]:
        """Observations of one cloud."""
        return self.run(cloud).observations

    def process_message(self, msg: Any) -> list[PipeObservation | PointObservation]:
        """Observations of one ``sensor_msgs/PointCloud2`` message."""
        return self.process(cloud_from_pointcloud2(msg))

    def observations(
        self, extraction: Extraction, cloud: Cloud
    ) -> list[PipeObservation | PointObservation]:
        """The extraction as observations stamped and framed as ``cloud``."""
        cfg, stamp, frame = self.cfg, cloud.stamp_ns, cloud.frame_id
        out: list[PipeObservation | PointObservation] = []
        for run in extraction.runs:
            n = max(2, int(np.ceil(run.length_m / cfg.axis_sample_spacing_m)) + 1)
            samples = run.p0 + np.linspace(0.0, 1.0, n)[:, None] * (run.p1 - run.p0)
            out.append(PipeObservation(
                stamp, frame, samples, np.stack([stereo_covariance(p, cfg) for p in samples]),
                run.diameter_m, (_END_KIND[run.ends[0]], _END_KIND[run.ends[1]]),
            ))
        for valve in extraction.valves:
            # Registration error adds to the triangulation noise of the centre.
            cov = stereo_covariance(valve.centre, cfg) + np.eye(3) * valve.rmse_m**2
            out.append(PointObservation(
                stamp, frame, PointKind.VALVE, valve.centre, cov,
                {"valve_type": valve.valve_type, "axis": valve.axis.tolist(),
                 "fitness": valve.fitness},
                score=valve.fitness,
            ))
        for kind, points in ((PointKind.ELBOW, extraction.elbows), (PointKind.TEE, extraction.tees),
                             (PointKind.PIPE_END, extraction.pipe_ends)):
            for p in points:
                out.append(PointObservation(stamp, frame, kind, p, stereo_covariance(p, cfg)))
        return out


def observation_to_json(obs: PipeObservation | PointObservation) -> dict[str, Any]:
    """A JSON-ready dict of one observation (positions in the sensor frame, metres)."""
    if isinstance(obs, PipeObservation):
        return {
            "kind": "pipe",
            "frame_id": obs.frame_id,
            "stamp_ns": obs.stamp_ns,
            "p0": obs.axis_sensor[0].tolist(),
            "p1": obs.axis_sensor[-1].tolist(),
            "length_m": obs.length_m,
            "diameter_m": obs.diameter_m,
            "ends": [str(e) for e in obs.ends],
            "axis_samples": obs.axis_sensor.tolist(),
            "sigma_m": np.sqrt(np.trace(obs.covariances, axis1=1, axis2=2)).tolist(),
        }
    entry = {
        "kind": str(obs.kind),
        "frame_id": obs.frame_id,
        "stamp_ns": obs.stamp_ns,
        "p": obs.p_sensor.tolist(),
        "sigma_m": float(np.sqrt(np.trace(obs.covariance))),
    }
    entry.update(obs.attributes)
    return entry
