"""Frame readers: every source of a stream yields :class:`StreamFrame` objects.

* :func:`directory_frames`: a folder of scan files at a fixed rate or with a timestamp file;
* :func:`rosbag_frames`: a ROS 1 bag or ROS 2 folder (PointCloud2);
* :func:`pcap_frames`: a Velodyne pcap capture;
* :func:`sim_frames`: a simulated drive with moving traffic, faults injected
  (:mod:`jaxfault.monitor.inject`).

A frame that cannot be read (a file that fails to parse, a PointCloud2 with bad fields, a sweep
with truncated packets, an empty sweep) comes through with ``error`` set, and the stream goes
on.
"""

from __future__ import annotations

import dataclasses
import logging
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from jaxfault.io import PointCloudError, read_points
from jaxfault.ros import decode_pointcloud2, pointcloud2_xyz, time_span
from jaxfault.sensors import CATALOGUE
from jaxfault.sources import SourceConfig, list_scans

__all__ = [
    "PCAP_MODELS",
    "StreamFrame",
    "directory_frames",
    "pcap_frames",
    "pointcloud2_xyz",
    "rosbag_frames",
    "sim_frames",
]

logger = logging.getLogger(__name__)


@dataclasses.dataclass(frozen=True)
class StreamFrame:
    """One frame of a stream.

    Attributes:
      index: position in the stream.
      timestamp: acquisition time, seconds.
      xyz: float32 (N, 3) sweep, or None when the frame could not be read at all.
      duration: acquisition duration, seconds (None when the source cannot tell).
      error: what is wrong with the frame, None for a good one.
      label: the true class of a simulated frame (None elsewhere).
      origin: where it came from (file name, topic, packet range).
      ring: (N,) laser ring of each point where the source gives one (pcap, files with a ring
        field), else None.
      fault: the parameters of an injected fault (:func:`inject_faults`), None elsewhere.
    """

    index: int
    timestamp: float
    xyz: np.ndarray | None
    duration: float | None = None
    error: str | None = None
    label: str | None = None
    origin: str = ""
    ring: np.ndarray | None = None
    fault: dict | None = None


def _empty_error(xyz) -> str | None:
    return "empty sweep (no points)" if xyz is not None and len(xyz) == 0 else None


# --- directory --------------------------------------------------------------------------


def _read_timestamps(path: Path, count: int) -> list[tuple[float, float | None]]:
    rows = []
    for number, line in enumerate(path.read_text().splitlines(), 1):
        line = line.split("#", 1)[0].strip()
        if not line:
            continue
        try:
            values = [float(v) for v in line.replace(",", " ").split()]
        except ValueError:
            values = []
        if len(values) not in (1, 2):
            raise ValueError(f"{path}:{number}: expected 'timestamp [duration]', got {line!r}")
        rows.append((values[0], values[1] if len(values) == 2 else None))
    if len(rows) != count:
        raise ValueError(f"{path} holds {len(rows)} timestamps for {count} scans")
    return rows


def directory_frames(
    path: str, *, rate: float = 10.0, timestamps: str | None = None
) -> Iterator[StreamFrame]:
    """The scans of a directory in sorted order (any format :mod:`jaxfault.io` reads).

    Timestamps come from `timestamps` (one ``timestamp [duration]`` line per scan, in sorted
    order; KITTI's ``times.txt`` has this form), else from ``times.txt`` or ``timestamps.txt``
    in the directory, else from the frame `rate` (Hz). The duration is the span of the
    sweep's per-point time field when the file has one.
    """
    ids = list_scans(SourceConfig(kind="directory", path=str(path)))
    side = Path(timestamps) if timestamps else None
    if side is None:
        found = [Path(path) / n for n in ("times.txt", "timestamps.txt")]
        side = next((p for p in found if p.is_file()), None)
    times = (
        _read_timestamps(side, len(ids)) if side else [(i / rate, None) for i in range(len(ids))]
    )
    for index, (scan_id, (stamp, duration)) in enumerate(zip(ids, times, strict=True)):
        try:
            cloud = read_points(Path(path) / scan_id)
        except PointCloudError as exc:
            yield StreamFrame(index, stamp, None, duration, exc.reason, origin=scan_id)
            continue
        if duration is None:
            duration = time_span(cloud.time)
        yield StreamFrame(
            index, stamp, cloud.xyz, duration, _empty_error(cloud.xyz), origin=scan_id,
            ring=cloud.ring,
        )  # fmt: skip


# --- ROS bags ---------------------------------------------------------------------------


def rosbag_frames(path: str, *, topic: str | None = None) -> Iterator[StreamFrame]:
    """The ``sensor_msgs/PointCloud2`` messages of a ROS1 ``.bag`` or a ROS2 bag folder, read
    with the ``rosbags`` library; timestamps from the message header.

    Raises:
      ValueError: the bag holds no PointCloud2 topic (or not `topic`), or several and no
        `topic` was given.
    """
    from rosbags.highlevel import AnyReader, AnyReaderError
    from rosbags.typesys import Stores, get_typestore

    typestore = get_typestore(Stores.ROS2_HUMBLE)
    try:
        reader = AnyReader([Path(path)], default_typestore=typestore)
        reader.open()
    except AnyReaderError as exc:
        raise ValueError(f"{path}: cannot open the bag ({exc})") from exc
    try:
        clouds = [c for c in reader.connections if c.msgtype == "sensor_msgs/msg/PointCloud2"]
        topics = sorted({c.topic for c in clouds})
        if topic is not None:
            clouds = [c for c in clouds if c.topic == topic]
            if not clouds:
                raise ValueError(f"{path}: no PointCloud2 topic {topic!r}; it has {topics}")
        elif len(topics) > 1:
            raise ValueError(f"{path}: several PointCloud2 topics {topics}; choose with --topic")
        if not clouds:
            raise ValueError(f"{path}: holds no sensor_msgs/PointCloud2 messages")
        for index, (conn, bag_time, raw) in enumerate(reader.messages(connections=clouds)):
            stamp = bag_time * 1e-9
            try:
                msg = reader.deserialize(raw, conn.msgtype)
                stamp = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9 or stamp
                xyz, duration, ring = decode_pointcloud2(msg)
            except PointCloudError as exc:
                yield StreamFrame(index, stamp, None, None, exc.reason, origin=conn.topic)
                continue
            except Exception as exc:  # a message the deserializer cannot parse
                why = f"message cannot be decoded: {type(exc).__name__}: {exc}"
                yield StreamFrame(index, stamp, None, None, why, origin=conn.topic)
                continue
            yield StreamFrame(
                index, stamp, xyz, duration, _empty_error(xyz), origin=conn.topic, ring=ring
            )
    finally:
        reader.close()


# --- Velodyne pcap ----------------------------------------------------------------------


# The catalogue's sensors whose pcap this reader decodes: velodyne-decoder's model and the
# factory byte (the last of a data packet) of each.
PCAP_MODELS = {key: s.pcap for key, s in CATALOGUE.items() if s.pcap is not None}


def pcap_frames(path: str, *, port: int = 2368, sensor: str = "hdl32e") -> Iterator[StreamFrame]:
    """Sweeps of a Velodyne pcap, decoded with ``velodyne-decoder``. The timestamp is the
    sweep's (its last firing's) and the duration is the span of its packets' timestamps; each
    point's ring comes with it. Data packets on `port` that are not 1,206 bytes long are
    counted as truncated and named in the error of the sweep they fall in.

    Args:
      sensor: the sensor preset (a key of :data:`PCAP_MODELS`). The packets' own model byte
        is overwritten with its one, for recordings whose byte is wrong (some VLP-16
        captures read HDL-32E).
    """
    import dpkt
    import velodyne_decoder as vd

    if sensor not in PCAP_MODELS:
        raise ValueError(f"a pcap's sensor must be one of {sorted(PCAP_MODELS)}, got {sensor!r}")
    model, factory = PCAP_MODELS[sensor]
    decoder = vd.StreamDecoder(vd.Config(model=getattr(vd.Model, model)))
    index, bad, stamps = 0, 0, []

    def frame(result):
        nonlocal index, bad, stamps
        pair, points = result
        xyz = np.ascontiguousarray(points[:, :3], dtype=np.float32)
        errors = [f"{bad} truncated data packet(s)"] if bad else []
        if len(xyz) == 0:
            errors.append("empty sweep (no points)")
        duration = time_span(points[:, 4]) if len(points) else None
        out = StreamFrame(
            index, float(pair.host), xyz, duration, "; ".join(errors) or None,
            origin=f"packets at {stamps[0]:.6f}..{stamps[-1]:.6f} s" if stamps else "",
            ring=points[:, 6].astype(np.int32) if len(points) else None,
        )  # fmt: skip
        index, bad, stamps = index + 1, 0, []
        return out

    with open(path, "rb") as fh:
        try:
            reader = dpkt.pcap.Reader(fh)
        except (ValueError, dpkt.dpkt.Error) as exc:
            raise ValueError(f"{path}: not a pcap file ({exc})") from exc
        for stamp, buf in reader:
            try:
                udp = dpkt.ethernet.Ethernet(buf).data.data
            except (dpkt.dpkt.UnpackError, AttributeError):
                continue
            if not isinstance(udp, dpkt.udp.UDP) or udp.dport != port:
                continue
            stamps.append(stamp)
            if len(udp.data) != vd.PACKET_SIZE:
                bad += 1
                continue
            data = bytearray(udp.data)
            data[-1] = factory
            result = decoder.decode(stamp, bytes(data))
            if result is not None:
                yield frame(result)
    result = decoder.finish()
    if result is not None:
        yield frame(result)


# --- simulated drive --------------------------------------------------------------------


def sim_frames(
    num_frames: int,
    *,
    faults: tuple[tuple[str, int, int | None], ...] = (),
    seed: int = 0,
    scene: str | tuple[str, ...] = "urban",
    rotation_hz: float = 10.0,
    segment: int = 100,
    sensor: str = "hdl32e",
) -> Iterator[StreamFrame]:
    """A simulated drive of `num_frames` sweeps with moving traffic: a new scene every
    `segment` frames (seeds ``seed``, ``seed + 1``, ...; families taken in turn from `scene`),
    with `faults` injected by :func:`inject_faults`. `sensor` is a preset of
    :data:`jaxfault.sim.PRESETS`, spun at `rotation_hz`."""
    from jaxfault.monitor.inject import inject_faults

    return inject_faults(
        _drive(num_frames, seed, scene, rotation_hz, segment, sensor), faults, seed
    )


def _drive(num_frames, seed, scene, rotation_hz, segment, sensor) -> Iterator[StreamFrame]:
    from jaxfault.sim import PRESETS, at_rate, simulate_sequence

    unit = PRESETS[sensor]
    unit = unit if unit.rotation_hz == rotation_hz else at_rate(unit, rotation_hz)
    scenes = (scene,) if isinstance(scene, str) else tuple(scene)
    for first in range(0, num_frames, segment):
        count = min(segment, num_frames - first)
        family = scenes[first // segment % len(scenes)]
        drive = simulate_sequence(
            seed + first // segment, count, family, sensor=unit, start_time=first / rotation_hz
        )
        for sim_frame in drive:
            cloud = sim_frame.cloud
            yield StreamFrame(
                first + sim_frame.index, sim_frame.timestamp, cloud.xyz, time_span(cloud.time),
                label="normal", origin=f"sim/{family}/{seed + first // segment}", ring=cloud.ring,
            )  # fmt: skip
