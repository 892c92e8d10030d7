"""Recordings to frames: the one reading layer of training, streaming and the audit.

Every reader yields :class:`StreamFrame` objects, one per sweep:

* :func:`directory_frames`: a folder of scan files at a fixed rate or with a timestamp file;
* :func:`rosbag_frames`: a ROS 1 bag or ROS 2 bag (SQLite3 or MCAP storage) of PointCloud2
  messages or of Velodyne packets (``velodyne_msgs/VelodyneScan``);
* :func:`pcap_frames`: a Velodyne pcap, or an Ouster pcap with its metadata JSON;
* :func:`recording_frames`: whichever of the two above a bag or capture file needs.

A frame that cannot be read (a file that fails to parse, a PointCloud2 with bad fields, a sweep
with truncated packets, an empty sweep) comes through with ``error`` set, and the stream goes
on; a recording that cannot be opened, or ends inside a record, raises a ``ValueError`` that
names the file. What each format holds and the limits: ``docs/formats.md``. The streams of the
monitor (and its simulated drive with faults) are :mod:`jaxfault.monitor.frames`.
"""

from __future__ import annotations

import dataclasses
import logging
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from jaxfault.io import PointCloudError, list_scan_files, read_points
from jaxfault.ros import VELODYNE_SCAN, decode_pointcloud2, time_span, typestore
from jaxfault.sensors import CATALOGUE
from jaxfault.udp import udp_datagrams

__all__ = [
    "BAG_SUFFIXES",
    "PCAP_MODELS",
    "PCAP_SUFFIXES",
    "StreamFrame",
    "directory_frames",
    "pcap_frames",
    "recording_frames",
    "rosbag_frames",
]

logger = logging.getLogger(__name__)

# The file suffixes of the recordings :func:`recording_frames` reads (a ROS 2 bag may also be
# its folder, with its metadata.yaml).
BAG_SUFFIXES = (".bag", ".mcap", ".db3")
PCAP_SUFFIXES = (".pcap", ".pcapng")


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
      fault: the parameters of an injected fault (:func:`jaxfault.monitor.inject.inject_faults`),
        None elsewhere.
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
    ids = list_scan_files(path)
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

# The message types a bag's sweeps come in: decoded clouds, or the Velodyne driver's packets.
_CLOUD_TYPES = ("sensor_msgs/msg/PointCloud2", VELODYNE_SCAN)


def rosbag_frames(
    path: str, *, topic: str | None = None, sensor: str | None = None
) -> Iterator[StreamFrame]:
    """The sweeps of a ROS 1 ``.bag``, a ROS 2 bag folder (SQLite3 or MCAP storage) or a bare
    ``.mcap`` / ``.db3`` file, read with the ``rosbags`` library: ``sensor_msgs/PointCloud2``
    messages, or ``velodyne_msgs/VelodyneScan`` packet messages decoded with
    ``velodyne-decoder`` (one message, one sweep). Timestamps come from the message header.

    Args:
      path: the bag.
      topic: the topic to read; needed when the bag has several topics of sweeps.
      sensor: for VelodyneScan packets, a preset of :data:`PCAP_MODELS` whose model byte
        replaces the packets' own (as :func:`pcap_frames` does); None reads the packets' own.

    Raises:
      ValueError: the bag cannot be opened, is truncated or corrupt (the message names the
        file and how many frames were read), holds no topic of sweeps (or not `topic`), or
        several and no `topic` was given.
    """
    from rosbags.highlevel import AnyReader, AnyReaderError

    if sensor is not None and sensor not in PCAP_MODELS:
        raise ValueError(
            f"a packet bag's sensor must be one of {sorted(PCAP_MODELS)}, got {sensor!r}"
        )
    try:
        reader = AnyReader([Path(path)], default_typestore=typestore())
        reader.open()
    except (AnyReaderError, FileNotFoundError, OSError, ValueError) as exc:
        raise ValueError(f"{path}: cannot open the bag ({type(exc).__name__}: {exc})") from None
    index = 0
    try:
        clouds = [c for c in reader.connections if c.msgtype in _CLOUD_TYPES]
        topics = sorted({c.topic for c in clouds})
        if topic is not None:
            clouds = [c for c in clouds if c.topic == topic]
            if not clouds:
                raise ValueError(
                    f"{path}: no PointCloud2 topic {topic!r} (nor VelodyneScan); it has {topics}"
                )
        elif len(topics) > 1:
            raise ValueError(f"{path}: several topics of sweeps {topics}; choose with --topic")
        if not clouds:
            raise ValueError(
                f"{path}: holds no sensor_msgs/PointCloud2 or velodyne_msgs/VelodyneScan messages"
            )
        scans = _ScanDecoder(sensor)
        messages = reader.messages(connections=clouds)
        while True:
            try:
                conn, bag_time, raw = next(messages)
            except StopIteration:
                break
            except Exception as exc:  # the storage layer's own errors: a cut or corrupt file
                raise ValueError(
                    f"{path}: truncated or corrupt bag after {index} frames "
                    f"({type(exc).__name__}: {exc})"
                ) from None
            stamp = bag_time * 1e-9
            try:
                msg = reader.deserialize(raw, conn.msgtype)
                stamp = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9 or stamp
                if conn.msgtype == VELODYNE_SCAN:
                    xyz, duration, ring = scans.decode(msg)
                else:
                    xyz, duration, ring = decode_pointcloud2(msg)
            except PointCloudError as exc:
                yield StreamFrame(index, stamp, None, None, exc.reason, origin=conn.topic)
            except Exception as exc:  # a message the deserializer or decoder cannot parse
                why = f"message cannot be decoded: {type(exc).__name__}: {exc}"
                yield StreamFrame(index, stamp, None, None, why, origin=conn.topic)
            else:
                yield StreamFrame(
                    index, stamp, xyz, duration, _empty_error(xyz), origin=conn.topic, ring=ring
                )
            index += 1
    finally:
        reader.close()


class _ScanDecoder:
    """velodyne_msgs/VelodyneScan messages to (xyz, duration, ring), one message a sweep."""

    def __init__(self, sensor: str | None):
        self.sensor, self.decoder = sensor, None

    def decode(self, msg):
        import velodyne_decoder as vd

        packets = list(msg.packets)
        if not packets:
            return np.zeros((0, 3), np.float32), None, None
        datas = [bytearray(np.asarray(p.data, np.uint8).tobytes()) for p in packets]
        bad = sum(len(d) != vd.PACKET_SIZE for d in datas)
        if bad:
            raise PointCloudError(
                None, f"{bad} of {len(datas)} packets are not {vd.PACKET_SIZE} bytes"
            )
        if self.decoder is None:
            model = PCAP_MODELS[self.sensor][0] if self.sensor else None
            config = vd.Config(model=getattr(vd.Model, model)) if model else vd.Config()
            self.decoder = vd.ScanDecoder(config)
        vector = vd.PacketVector()
        for packet, data in zip(packets, datas, strict=True):
            if self.sensor:
                data[-1] = PCAP_MODELS[self.sensor][1]
            stamp = packet.stamp.sec + packet.stamp.nanosec * 1e-9
            vector.append(vd.VelodynePacket(stamp, bytes(data)))
        _, points = self.decoder.decode(vector)
        xyz = np.ascontiguousarray(points[:, :3], dtype=np.float32)
        duration = time_span(points[:, 4]) if len(points) else None
        ring = points[:, 6].astype(np.int32) if len(points) else None
        return xyz, duration, ring


# --- pcap: Velodyne or Ouster -----------------------------------------------------------


# The catalogue's sensors whose pcap this reader decodes: velodyne-decoder's model and the
# factory byte (the last of a data packet) of each.
PCAP_MODELS = {key: s.pcap for key, s in CATALOGUE.items() if s.pcap is not None}


def pcap_frames(
    path: str, *, port: int | None = None, sensor: str = "hdl32e", metadata: str | None = None
) -> Iterator[StreamFrame]:
    """Sweeps of a Velodyne or an Ouster pcap.

    An Ouster capture is recognised by its metadata JSON: `metadata`, else ``NAME.json``
    beside ``NAME.pcap``; it is decoded by :mod:`jaxfault.ouster`, one sweep per frame id,
    and `sensor` does not apply (the metadata describes the sensor). Anything else is read as
    Velodyne data packets, decoded with ``velodyne-decoder``.

    Each sweep's timestamp is the capture time of its last packet (Ouster) or its last firing
    (Velodyne); the duration is the span of its firings' timestamps; each point's ring comes
    with it (0 the lowest beam). Lidar packets of the wrong length are counted as truncated
    and named in the error of the sweep they fall in.

    Args:
      path: the capture.
      port: the UDP port of the lidar packets; None for the sensor's own (2368 Velodyne, the
        metadata's ``udp_port_lidar`` for Ouster).
      sensor: the Velodyne sensor preset (a key of :data:`PCAP_MODELS`). The packets' own
        model byte is overwritten with its one, for recordings whose byte is wrong (some
        VLP-16 captures read HDL-32E).
      metadata: an Ouster metadata JSON, when it is not beside the capture.

    Raises:
      ValueError: not a pcap file, a capture cut inside a record header, an unknown sensor,
        or a metadata JSON that does not read; the message names the file.
    """
    from jaxfault import ouster

    if metadata is None:
        beside = Path(path).with_suffix(".json")
        metadata = str(beside) if beside.is_file() and ouster.is_metadata(beside) else None
    if metadata is not None:
        return _ouster_frames(path, ouster.read_metadata(metadata), port)
    if sensor not in PCAP_MODELS:
        raise ValueError(f"a pcap's sensor must be one of {sorted(PCAP_MODELS)}, got {sensor!r}")
    return _velodyne_frames(path, 2368 if port is None else port, sensor)


def _velodyne_frames(path: str, port: int, sensor: str) -> Iterator[StreamFrame]:
    import velodyne_decoder as vd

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

    for stamp, _, payload in udp_datagrams(path, (port,)):
        stamps.append(stamp)
        if len(payload) != vd.PACKET_SIZE:
            bad += 1
            continue
        data = bytearray(payload)
        data[-1] = factory
        result = decoder.decode(stamp, bytes(data))
        if result is not None:
            yield frame(result)
    result = decoder.finish()
    if result is not None:
        yield frame(result)


def _ouster_frames(path: str, meta, port: int | None) -> Iterator[StreamFrame]:
    from jaxfault.ouster import decode_columns, sweep_points

    index, current, parts, bad, stamps = 0, None, [], 0, []

    def frame():
        nonlocal index, parts, bad, stamps
        measurement = np.concatenate([p[0] for p in parts]) if parts else np.zeros(0, np.int64)
        times = np.concatenate([p[1] for p in parts]) if parts else np.zeros(0, np.uint64)
        ranges = np.concatenate([p[2] for p in parts]) if parts else np.zeros((0, 1, meta.pixels))
        xyz, ring = sweep_points(meta, measurement, ranges)
        errors = [f"{bad} truncated lidar packet(s)"] if bad else []
        if len(xyz) == 0:
            errors.append("empty sweep (no points)")
        span = float(times.max() - times.min()) * 1e-9 if len(times) else None
        columns = len(np.unique(measurement))
        out = StreamFrame(
            index, stamps[-1], xyz, span, "; ".join(errors) or None,
            origin=f"frame {current}, {columns}/{meta.columns} columns, packets at "
            f"{stamps[0]:.6f}..{stamps[-1]:.6f} s", ring=ring,
        )  # fmt: skip
        index, parts, bad, stamps = index + 1, [], 0, []
        return out

    for stamp, _, payload in udp_datagrams(path, (meta.port if port is None else port,)):
        try:
            frame_id, measurement, times, ranges = decode_columns(meta, payload)
        except ValueError:
            bad += 1
            stamps.append(stamp)
            continue
        if frame_id is not None and frame_id != current and (parts or bad):
            yield frame()
        current = frame_id if frame_id is not None else current
        stamps.append(stamp)
        parts.append((measurement, times, ranges))
    if parts or bad:
        yield frame()


# --- any recording ----------------------------------------------------------------------


def recording_frames(
    path: str, *, sensor: str | None = None, topic: str | None = None
) -> Iterator[StreamFrame]:
    """The frames of a bag or a capture, by what it is: a ROS 2 bag folder (its
    ``metadata.yaml``) or a file ending in :data:`BAG_SUFFIXES` goes to :func:`rosbag_frames`
    (with `topic`; `sensor` overrides a packet bag's model byte), one ending in
    :data:`PCAP_SUFFIXES` to :func:`pcap_frames` (`sensor` the Velodyne preset, ``hdl32e``
    when None; an Ouster capture is known by its metadata JSON).

    Raises:
      FileNotFoundError: no such file or folder.
      ValueError: anything else; as the readers say.
    """
    where = Path(path)
    if not where.exists():
        raise FileNotFoundError(f"{path}: no such recording")
    if (where / "metadata.yaml").is_file() or where.suffix.lower() in BAG_SUFFIXES:
        return rosbag_frames(str(path), topic=topic, sensor=sensor)
    if where.suffix.lower() in PCAP_SUFFIXES:
        return pcap_frames(str(path), sensor=sensor or "hdl32e")
    kinds = ", ".join((*BAG_SUFFIXES, *PCAP_SUFFIXES))
    raise ValueError(f"{path}: not a recording (a ROS 2 bag folder or a file ending {kinds})")
