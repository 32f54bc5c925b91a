"""Per-frame label encoding of the simulated sensors (topics under ``/sim/labels/``).

Frontends never read these topics; training and detection metrics do.

Semantic class codes (``uint8``), the same for every sensor:

====  ===========  =====================================================================
code  name         instance id (``uint32``; 0 = none)
====  ===========  =====================================================================
0     none         no return / water / unmatched
1     seabed       0
2     rock         1 + index of the rock in ``seabed.rocks``
3     pipe         1 + index of the run in the ground-truth map's ``pipe_runs``
4     valve        1 + index of the point in the ground-truth map's ``points`` (body and
                   handle)
5     elbow        1 + index in ``points``
6     tee          1 + index in ``points``
7     pipe_end     1 + index in ``points`` (the end cap)
8     net          1 + index of the panel in the ground-truth map's ``planes`` (twine)
9     sewer_wall   1 + index of the sewer run in ``pipe_runs``
10    sewer_joint  1 + index in ``points`` of the joint's ``defect`` landmark (type ``joint``)
11    defect       1 + index in ``points``
12    hole         1 + index in ``points`` (camera masks only: a hole is an absence of twine)
====  ===========  =====================================================================

The ground-truth map is the ``ground_truth/map.json`` written beside the mission, so an
instance id resolves to a landmark id with ``gt_map.points[instance - 1].id`` (or
``pipe_runs`` / ``planes`` as listed).

Topics (each message has the header stamp and frame of the sensor message it labels):

- ``/sim/labels/stereo`` and ``/sim/labels/lidar``: ``sensor_msgs/PointCloud2`` with fields
  ``x y z`` (float32, the sensor cloud's points, same order and count) and ``class`` (uint8)
  ``instance`` (uint32): point ``i`` of the label cloud labels point ``i`` of the sensor cloud.
- ``/sim/labels/sonar``: ``sensor_msgs/Image`` ``mono8`` of ``height = range bins`` and
  ``width = beams`` (the sonar image's own layout, row = range bin); each pixel holds the class
  whose echo energy dominates the bin, where the bin's echo stands out of the noise (0 else),
  from the energies the image is made of, before its speckle and noise (``sim.sensors.sonar``).
- ``/sim/labels/camera``: ``sensor_msgs/Image`` ``mono8`` per-pixel class mask (8 where net
  twine covers more than a quarter of the pixel, 12 inside a hole's outline, 0 elsewhere) and
  ``/sim/labels/camera_holes``: ``std_msgs/String`` JSON ``{"holes": [{"id", "instance",
  "box": [u_min, v_min, u_max, v_max], "diameter_m", "p_camera": [x, y, z]}]}`` (pixel boxes
  of holes whose centre is in the image and in front of the camera, around the outline on the
  billowed net as drawn; ``p_camera`` is the map's hole centre, on the panel's plane).
"""

from __future__ import annotations

from enum import IntEnum


class LabelClass(IntEnum):
    """Semantic class codes of the label topics."""

    NONE = 0
    SEABED = 1
    ROCK = 2
    PIPE = 3
    VALVE = 4
    ELBOW = 5
    TEE = 6
    PIPE_END = 7
    NET = 8
    SEWER_WALL = 9
    SEWER_JOINT = 10
    DEFECT = 11
    HOLE = 12


LABEL_TOPIC_PREFIX = "/sim/labels"
