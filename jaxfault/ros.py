"""``sensor_msgs/PointCloud2`` decoding, next to :mod:`jaxfault.io`: any field layout (float32
or float64, either endianness, organised clouds, NaN placeholders) to points, the sweep's
duration and the per-point ring. Needs no ROS installation: the messages come from
``rosbags`` (see :func:`jaxfault.monitor.frames.rosbag_frames`) or any object with the same
fields. :func:`typestore` gives the rosbags type store that also knows the Velodyne driver's
packet messages (``velodyne_msgs/VelodyneScan``), for bags that do not carry their definitions.
"""

from __future__ import annotations

import numpy as np

from jaxfault.io import PointCloudError

__all__ = ["VELODYNE_SCAN", "decode_pointcloud2", "pointcloud2_xyz", "time_span", "typestore"]

VELODYNE_SCAN = "velodyne_msgs/msg/VelodyneScan"
# The velodyne driver's message definitions (ROS 1 and ROS 2 spell them alike; ``time`` is
# ROS 1's builtin, read as builtin_interfaces/Time).
_VELODYNE_MSGS = {
    "velodyne_msgs/msg/VelodynePacket": "time stamp\nuint8[1206] data\n",
    VELODYNE_SCAN: "std_msgs/Header header\nvelodyne_msgs/VelodynePacket[] packets\n",
}

_PF_DTYPES = {1: "i1", 2: "u1", 3: "i2", 4: "u2", 5: "i4", 6: "u4", 7: "f4", 8: "f8"}
_TIME_FIELDS = (("time", 1.0), ("timestamp", 1.0), ("time_stamp", 1.0), ("t", 1e-9))
_RING_FIELDS = ("ring", "channel")


def decode_pointcloud2(msg) -> tuple[np.ndarray, float | None, np.ndarray | None]:
    """``(xyz float32 (N, 3), duration s or None, ring int32 (N,) or None)`` from a
    ``sensor_msgs/PointCloud2``.

    The duration is the span of a per-point time field (``time`` or ``timestamp`` in seconds,
    or ``t`` in nanoseconds) when present; the ring is the ``ring`` (Velodyne, Hesai) or
    ``channel`` (Ouster) field when present. Points with a non-finite coordinate (the NaN
    placeholders of organised clouds) are dropped.

    Raises:
      PointCloudError: missing or non-float x/y/z fields, an unknown datatype, a point step or
        data buffer too small for the declared fields and size.
    """
    fields = {}
    for f in msg.fields:
        if f.datatype not in _PF_DTYPES:
            raise PointCloudError(None, f"field {f.name!r} has unknown datatype {f.datatype}")
        fields[f.name] = (np.dtype(_PF_DTYPES[f.datatype]), int(f.offset), max(int(f.count), 1))
    missing = [n for n in "xyz" if n not in fields]
    if missing:
        raise PointCloudError(None, f"PointCloud2 lacks field(s) {', '.join(missing)}")
    order = ">" if msg.is_bigendian else "<"
    step, n = int(msg.point_step), int(msg.width) * int(msg.height)
    for name, (dtype, offset, count) in fields.items():
        if offset + dtype.itemsize * count > step:
            raise PointCloudError(None, f"field {name!r} ends beyond point_step {step}")
    for name in "xyz":
        if fields[name][0].kind != "f":
            raise PointCloudError(None, f"field {name!r} is {fields[name][0]}, not a float")
    data = np.asarray(msg.data, dtype=np.uint8)
    if n and int(msg.row_step) * int(msg.height) > len(data) or step * n > len(data):
        raise PointCloudError(
            None, f"PointCloud2 data holds {len(data)} bytes, needs {step * n} ({n} points)"
        )
    rows = np.frombuffer(data.tobytes(), np.uint8)
    if msg.height > 1:
        rows = rows.reshape(msg.height, -1)[:, : step * msg.width].reshape(-1)
    records = rows[: step * n].reshape(n, step) if n else np.zeros((0, step), np.uint8)

    def column(name):
        dtype, offset, _ = fields[name]
        raw = np.ascontiguousarray(records[:, offset : offset + dtype.itemsize])
        return raw.view(dtype.newbyteorder(order)).reshape(-1)

    xyz = np.stack([column(a) for a in "xyz"], axis=-1).astype(np.float32)
    finite = np.all(np.isfinite(xyz), axis=-1)  # dense=False clouds hold NaN placeholders
    duration = None
    for name, scale in _TIME_FIELDS:
        if name in fields:
            span = time_span(column(name))
            duration = None if span is None else span * scale
            break
    ring = None
    for name in _RING_FIELDS:
        if name in fields:
            ring = column(name)[finite].astype(np.int32)
            break
    return xyz[finite], duration, ring


def typestore(ros1: bool = False):
    """The rosbags type store of ROS 2 Humble (or ROS 1 Noetic) with the velodyne_msgs
    packet types registered."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)
    types = {}
    for name, text in _VELODYNE_MSGS.items():
        types.update(get_types_from_msg(text, name))
    store.register(types)
    return store


def pointcloud2_xyz(msg) -> tuple[np.ndarray, float | None]:
    """``(xyz, duration)`` of :func:`decode_pointcloud2`."""
    xyz, duration, _ = decode_pointcloud2(msg)
    return xyz, duration


def time_span(time_column) -> float | None:
    """The span (max - min) of a per-point time column, ignoring non-finite values; None for
    no column or no finite value."""
    if time_column is None or len(time_column) == 0:
        return None
    t = np.asarray(time_column, dtype=np.float64)
    t = t[np.isfinite(t)]
    return float(t.max() - t.min()) if len(t) else None
