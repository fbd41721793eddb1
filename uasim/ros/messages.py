"""ROS 2 message objects (rosbags' Jazzy types) from uasim's arrays: headers, poses, clouds, grids.

Frames follow REP 103 (ENU world, FLU body) and REP 105: ``map`` (the ENU world) -> ``odom`` (the same,
no drift: the vehicle flies its true pose) -> ``base_link`` (the body) -> ``<sensor>_link`` (the mount)
-> ``<camera>_optical`` (x right, y down, z forward).
"""

from __future__ import annotations

import struct
from functools import lru_cache
from typing import Any

import numpy as np

from uasim.ros.bag import typestore
from uasim.ros.cdr import CdrBatch

__all__ = ["CLOUD_DTYPE", "header", "make", "pointcloud2_cdr", "pose", "quaternions_xyzw", "ros_time",
           "transform_stamped"]

_NUMPY = {"bool": np.bool_, "byte": np.uint8, "char": np.uint8, "int8": np.int8, "uint8": np.uint8,
          "int16": np.int16, "uint16": np.uint16, "int32": np.int32, "uint32": np.uint32, "int64": np.int64,
          "uint64": np.uint64, "float32": np.float32, "float64": np.float64}


def _default(field_type):
    from rosbags.interfaces import Nodetype

    kind, detail = field_type
    if kind == Nodetype.NAME:
        return make(detail)
    if kind == Nodetype.BASE:
        name = detail[0]
        return "" if name == "string" else False if name == "bool" else 0.0 if name.startswith("float") else 0
    (inner_kind, inner), length = detail
    if inner_kind == Nodetype.BASE and inner[0] in _NUMPY:
        return np.zeros(length if kind == Nodetype.ARRAY else 0, _NUMPY[inner[0]])
    if kind == Nodetype.ARRAY:
        return [_default((inner_kind, inner)) for _ in range(length)]
    return []


@lru_cache(maxsize=None)
def _defaults(msgtype: str) -> dict[str, Any]:
    """Every field's ROS default, made once per type and shared (messages are built, never changed)."""
    return {name: _default(field_type) for name, field_type in typestore().fielddefs[msgtype][1]}


def make(msgtype: str, **values: Any):
    """A ``msgtype`` message with ``values``; every field not given takes its ROS default (0, "", empty)."""
    return typestore().types[msgtype](**{**_defaults(msgtype), **values})


def ros_time(t_ns: int):
    """builtin_interfaces/Time of ``t_ns`` ns since the Unix epoch."""
    return typestore().types["builtin_interfaces/msg/Time"](sec=int(t_ns) // 1_000_000_000,
                                                            nanosec=int(t_ns) % 1_000_000_000)


def header(t_ns: int, frame_id: str):
    return typestore().types["std_msgs/msg/Header"](stamp=ros_time(t_ns), frame_id=frame_id)


def quaternions_xyzw(rotations: np.ndarray) -> np.ndarray:
    """(N, 4) unit quaternions (x, y, z, w), w >= 0, of rotation matrices (N, 3, 3) or (3, 3)."""
    from scipy.spatial.transform import Rotation

    q = Rotation.from_matrix(np.asarray(rotations, float)).as_quat()
    q = np.atleast_2d(q)
    return np.where(q[:, 3:4] < 0, -q, q)


def _vec(msgtype: str, xyz) -> Any:
    return typestore().types[msgtype](x=float(xyz[0]), y=float(xyz[1]), z=float(xyz[2]))


def _quat(q) -> Any:
    return typestore().types["geometry_msgs/msg/Quaternion"](x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3]))


def pose(xyz, q_xyzw):
    """geometry_msgs/Pose at ``xyz`` (m) with orientation ``q_xyzw``."""
    return typestore().types["geometry_msgs/msg/Pose"](position=_vec("geometry_msgs/msg/Point", xyz),
                                                       orientation=_quat(q_xyzw))


def transform_stamped(t_ns: int, parent: str, child: str, xyz, q_xyzw):
    """geometry_msgs/TransformStamped: ``child`` in ``parent`` (the pose of the child frame)."""
    types = typestore().types
    return types["geometry_msgs/msg/TransformStamped"](
        header=header(t_ns, parent), child_frame_id=child,
        transform=types["geometry_msgs/msg/Transform"](translation=_vec("geometry_msgs/msg/Vector3", xyz),
                                                       rotation=_quat(q_xyzw)))


# PointCloud2 layout of a LIDAR scan: (name, numpy type, PointField datatype).
CLOUD_FIELDS = (("x", "<f4", 7), ("y", "<f4", 7), ("z", "<f4", 7), ("intensity", "<f4", 7), ("t", "<f4", 7),
                ("ring", "<u2", 4), ("return_number", "u1", 2), ("instance_id", "<i4", 5))
CLOUD_DTYPE = np.dtype({"names": [f[0] for f in CLOUD_FIELDS], "formats": [f[1] for f in CLOUD_FIELDS],
                        "offsets": [0, 4, 8, 12, 16, 20, 22, 24], "itemsize": 28})


@lru_cache(maxsize=None)
def _cloud_template(frame_id: str) -> tuple[bytes, int, int]:
    """A PointCloud2's CDR up to its data (stamp 0, width 0), and where width and row_step lie."""
    batch = CdrBatch(1).stamp(np.zeros(1, np.int64), frame_id).scalar(np.uint32, 1)  # height
    width_at = batch.offset(4)
    batch.scalar(np.uint32, 0).scalar(np.uint32, len(CLOUD_FIELDS))
    for name, _, code in CLOUD_FIELDS:
        batch.string(name).scalar(np.uint32, CLOUD_DTYPE.fields[name][1]).scalar(np.uint8, code).scalar(np.uint32, 1)
    batch.scalar(np.uint8, 0).scalar(np.uint32, CLOUD_DTYPE.itemsize)  # is_bigendian, point_step
    row_at = batch.offset(4)
    batch.scalar(np.uint32, 0)  # row_step; the data's length follows, 4-aligned
    return batch.messages()[0], 4 + width_at, 4 + row_at


def pointcloud2_cdr(t_ns: int, frame_id: str, points: np.ndarray) -> bytes:
    """The CDR of a sensor_msgs/PointCloud2 of ``points``, a :data:`CLOUD_DTYPE` array (one row, dense)."""
    template, width_at, row_at = _cloud_template(frame_id)
    data = np.ascontiguousarray(points, CLOUD_DTYPE).tobytes()
    head = bytearray(template)
    struct.pack_into("<iI", head, 4, int(t_ns) // 1_000_000_000, int(t_ns) % 1_000_000_000)
    struct.pack_into("<I", head, width_at, len(points))
    struct.pack_into("<I", head, row_at, len(data))
    return bytes(head) + struct.pack("<I", len(data)) + data + b"\x01"
