"""The stereo frontend on real sea clouds (UIB, yellow pipe over rocks; ``../shared``).

Skips when the shared data folder is absent (a user's clone has none).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from frontends.config import StereoConfig
from frontends.observations import PipeObservation
from frontends.pointcloud_io import read_cloud
from frontends.segmentation import PIPE
from frontends.stereo import StereoFrontend
from frontends.uib import (
    CONSISTENT_GAP_S,
    EDGE_FRAMES,
    FRAME_COUNT,
    PIPE_FRAMES,
    axis_spread,
    close_pair_agreement,
    read_poses,
    read_stamps,
    uib_root,
)

ROOT = uib_root(Path(__file__).resolve().parents[1])
pytestmark = pytest.mark.skipif(not ROOT.is_dir(), reason=f"real stereo data not found at {ROOT}")


@pytest.fixture(scope="module", params=["geometric", "both"])
def results(request):
    # The network alone still calls some rock ridges pipe here (benchmarks/stereo.py), so
    # the modes held to the real frames are the two that check its labels or do without.
    frontend = StereoFrontend(StereoConfig(segmentation=request.param))
    out = {}
    for k in range(FRAME_COUNT):
        cloud = read_cloud(ROOT / "pointclouds" / f"{k}.pcd")
        out[k] = (cloud, frontend.run(cloud))
    return out


def _pipe_instances(result) -> int:
    return sum(1 for c in result.extraction.instance_class.values() if c == PIPE)


def test_pcd_colours_come_through():
    cloud = read_cloud(ROOT / "pointclouds" / "9.pcd")
    assert len(cloud) == 20033 and cloud.rgb is not None
    # The pale yellow pipe in a grey scene: red and green well above blue.
    r, g, b = cloud.rgb.T
    yellow = (r > 0.5) & (g > 0.5) & ((r + g) / 2 - b > 0.15)
    assert 300 < yellow.sum() < 3000


def test_one_pipe_where_visible_none_elsewhere(results):
    for k, (_, result) in results.items():
        pipes = [o for o in result.observations if isinstance(o, PipeObservation)]
        if k in PIPE_FRAMES:
            assert _pipe_instances(result) == 1, f"frame {k}"
            assert pipes, f"frame {k}: no pipe observation"
            for pipe in pipes:
                # A sensible axis: on the seabed 1-2 m below the camera, pipe-sized, and
                # running across the view rather than along the viewing direction.
                assert np.all((pipe.axis_sensor[:, 2] > 0.8) & (pipe.axis_sensor[:, 2] < 2.5))
                assert 0.03 < pipe.diameter_m < 0.15, f"frame {k}: {pipe.diameter_m}"
                d = pipe.axis_sensor[-1] - pipe.axis_sensor[0]
                assert abs(d[2]) / np.linalg.norm(d) < 0.8, f"frame {k}"
            assert max(p.length_m for p in pipes) > 0.3, f"frame {k}"
        elif k in EDGE_FRAMES:
            assert _pipe_instances(result) <= 1, f"frame {k}"
        else:
            assert result.observations == [], f"frame {k}: {result.observations}"


def _world_axes(results, poses) -> dict[int, tuple[np.ndarray, np.ndarray]]:
    """The longest run's axis ends of every pipe frame, placed at the frame's pose."""
    axes = {}
    for k in PIPE_FRAMES:
        pipe = max((o for o in results[k][1].observations if isinstance(o, PipeObservation)),
                   key=lambda o: o.length_m)
        world_T_camera = poses[k]
        ends = pipe.axis_sensor[[0, -1]] @ world_T_camera[:3, :3].T + world_T_camera[:3, 3]
        axes[k] = (ends[0], ends[1])
    return axes


def test_frames_close_in_time_give_one_pipe(results):
    """The frames placed at their poses give one pipe where the poses hold: every pair of pipe
    frames at most ``CONSISTENT_GAP_S`` apart (8-9, 8-10, 9-10, 16-19) agrees in direction and
    lies on one line. The whole dive's spread is printed, not asserted: the visual-SLAM poses
    drift between frames far apart in time (see ``frontends.uib``). Read as optical-frame
    poses (without ``BASE_T_CAMERA``), the file puts pairs 8-10, 9-10 and 16-19 0.28-0.48 m
    off their common line; read as here, every pair is within 0.17 m."""
    path = ROOT / "graph_vertices.txt"
    axes = _world_axes(results, read_poses(path))
    pairs = close_pair_agreement(axes, read_stamps(path), CONSISTENT_GAP_S)
    assert {(8, 9), (9, 10), (16, 19)} <= {pair.frames for pair in pairs}
    spread = axis_spread(axes)
    print(f"\naxis spread over {spread.frames} frames: angle to the mean direction "
          f"{np.round(spread.angle_to_mean_deg, 1)} deg, midpoint offsets from the common line "
          f"{np.round(spread.offset_to_line_m, 2)} m")
    for pair in pairs:
        print(f"frames {pair.frames}: {pair.angle_deg:.1f} deg, {pair.offset_m:.2f} m")
        assert pair.angle_deg < 25.0, pair.frames
        assert pair.offset_m < 0.25, pair.frames


@pytest.mark.parametrize("pair", [(5, 6), (8, 9), (19, 20)])
def test_poses_predict_the_camera_motion(pair):
    """The camera motion between two overlapping frames that ``read_poses`` predicts is where
    ICP of their clouds settles (the file's vehicle poses read as camera poses predict motions
    33-49 cm and 2-10 degrees off the ICP answer on these pairs, and ICP fails from there)."""
    import open3d as o3d
    from scipy.spatial.transform import Rotation

    poses = read_poses(ROOT / "graph_vertices.txt")
    clouds = []
    for k in pair:
        xyz = read_cloud(ROOT / "pointclouds" / f"{k}.pcd").xyz.astype(float)
        cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(xyz)).voxel_down_sample(0.02)
        cloud.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=0.08, max_nn=30))
        clouds.append(cloud)
    predicted = np.linalg.inv(poses[pair[0]]) @ poses[pair[1]]  # camera_i_T_camera_j
    reg = o3d.pipelines.registration
    result = reg.registration_icp(clouds[1], clouds[0], 0.05, predicted,
                                  reg.TransformationEstimationPointToPlane(),
                                  reg.ICPConvergenceCriteria(max_iteration=80))
    correction = np.linalg.inv(predicted) @ result.transformation
    assert result.fitness > 0.6 and result.inlier_rmse < 0.02
    assert np.degrees(Rotation.from_matrix(correction[:3, :3]).magnitude()) < 3.0
    assert np.linalg.norm(correction[:3, 3]) < 0.15
