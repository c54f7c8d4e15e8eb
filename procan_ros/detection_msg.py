"""The ``/detector/detections`` message: 2D CubeSat boxes as a ``sensor_msgs/PointCloud2`` table.

There is no vision_msgs here, so detections travel in a stamped stock type whose layout is
self-describing: a PointCloud2 with ``height = 1``, ``width = N`` detections and five float32
fields per detection, in this order:

    u_min, v_min, u_max, v_max   box corners in pixels of the image (u right, v down; the
                                 top-left pixel's centre is (0, 0)), frame of the image header
    score                        detector confidence in [0, 1]

The header is copied from the ``sensor_msgs/Image`` the detections were computed on (stamp and
``camera_optical`` frame), so consumers match them to ``/camera/camera_info`` and to the robot's
state at the exposure time. An image without a detection gives a message with ``width = 0``
(the "nothing seen" answer is information too).
"""
from __future__ import annotations

from typing import List, NamedTuple, Sequence

import numpy as np
from sensor_msgs.msg import PointCloud2, PointField

FIELDS = ("u_min", "v_min", "u_max", "v_max", "score")
DTYPE = np.dtype([(name, "<f4") for name in FIELDS])


class Box(NamedTuple):
    """One detection in pixels."""

    u_min: float
    v_min: float
    u_max: float
    v_max: float
    score: float


def boxes_to_msg(boxes: Sequence[Sequence[float]], header) -> PointCloud2:
    """Boxes (each ``u_min, v_min, u_max, v_max, score``) → PointCloud2 with ``header``."""
    table = np.zeros(len(boxes), dtype=DTYPE)
    for i, b in enumerate(boxes):
        table[i] = tuple(float(x) for x in b[:5])
    msg = PointCloud2()
    msg.header = header
    msg.height = 1
    msg.width = len(boxes)
    msg.fields = [PointField(name=n, offset=4 * i, datatype=PointField.FLOAT32, count=1)
                  for i, n in enumerate(FIELDS)]
    msg.is_bigendian = False
    msg.point_step = DTYPE.itemsize
    msg.row_step = DTYPE.itemsize * len(boxes)
    msg.data = table.tobytes()
    msg.is_dense = True
    return msg


def msg_to_boxes(msg) -> List[Box]:
    """PointCloud2 (this layout) → boxes. Raises ValueError for any other layout or a buffer of
    the wrong size; boxes with a non-finite value or ``u_max < u_min`` are left out."""
    names = [f.name for f in msg.fields]
    if names != list(FIELDS) or any(f.datatype != PointField.FLOAT32 or f.offset != 4 * i
                                    for i, f in enumerate(msg.fields)):
        raise ValueError(f"detections must have float32 fields {FIELDS}, got {names}")
    if msg.is_bigendian or msg.point_step != DTYPE.itemsize:
        raise ValueError("detections must be little-endian with point_step 20")
    n = int(msg.width) * int(msg.height)
    data = bytes(msg.data)
    if len(data) != n * DTYPE.itemsize:
        raise ValueError(f"detections buffer holds {len(data)} bytes, {n} boxes need {n * DTYPE.itemsize}")
    table = np.frombuffer(data, dtype=DTYPE)
    out = []
    for row in table:
        vals = [float(row[n]) for n in FIELDS]
        if all(np.isfinite(vals)) and vals[2] >= vals[0] and vals[3] >= vals[1]:
            out.append(Box(*vals))
    return out
