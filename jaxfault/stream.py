"""Stream sources and the streaming detector CLI.

    python -m jaxfault.stream --source sim --frames 200 --fault partial_occlusion@50:120
    python -m jaxfault.stream --source directory --path scans/ [--rate 10 | --timestamps t.txt]
    python -m jaxfault.stream --source rosbag --path drive.bag [--topic /velodyne_points]
    python -m jaxfault.stream --source pcap --path drive.pcap

Every source yields :class:`StreamFrame` objects. A frame that cannot be read (a file that
fails to parse, a PointCloud2 with bad fields, a sweep with truncated packets, an empty sweep)
comes through with ``error`` set, and the stream goes on. The CLI runs each frame through the
:class:`jaxfault.verifier.Verifier` and prints one JSON line per frame, then a summary line.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import sys
import time
from collections.abc import Iterable, Iterator
from pathlib import Path

import numpy as np

from jaxfault import CLASSES, scoring
from jaxfault.io import PointCloud, PointCloudError, read_points
from jaxfault.ros import decode_pointcloud2, pointcloud2_xyz, time_span
from jaxfault.sources import SourceConfig, list_scans

__all__ = [
    "StreamFrame",
    "directory_frames",
    "pcap_frames",
    "pointcloud2_xyz",
    "rosbag_frames",
    "run_stream",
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


# Factory byte (the last of a data packet) of the models whose packets carry one.
PCAP_MODELS = {"HDL32E": 0x21, "VLP16": 0x22, "PuckHiRes": 0x24, "VLP32C": 0x28}


def pcap_frames(path: str, *, port: int = 2368, model: str = "HDL32E") -> Iterator[StreamFrame]:
    """Sweeps of a Velodyne pcap, decoded with ``velodyne-decoder``. The timestamp is the
    sweep's (its last firing's) and the duration is the span of its packets' timestamps; each
    point's ring comes with it. Data packets on `port` that are not 1,206 bytes long are
    counted as truncated and named in the error of the sweep they fall in.

    Args:
      model: the sensor (a key of :data:`PCAP_MODELS`). The packets' own model byte is
        overwritten with this one, for recordings whose byte is wrong (some VLP-16 captures
        read HDL-32E).
    """
    import dpkt
    import velodyne_decoder as vd

    if model not in PCAP_MODELS:
        raise ValueError(f"pcap model must be one of {sorted(PCAP_MODELS)}, got {model!r}")
    factory = PCAP_MODELS[model]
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


def parse_fault(spec: str) -> tuple[str, int, int | None]:
    """``class[/method]@start[:stop]`` -> (class[/method], first frame, stop frame or None);
    ``method`` picks a channel failure's (``clusters``, ``rings`` or ``mixed``)."""
    try:
        name, frames = spec.split("@")
        start, _, stop = frames.partition(":")
        parsed = (name, int(start), int(stop) if stop else None)
    except ValueError:
        raise ValueError(f"fault spec must be class[/method]@start[:stop], got {spec!r}") from None
    _fault_config(name)
    if parsed[1] < 0 or (parsed[2] is not None and parsed[2] <= parsed[1]):
        raise ValueError(f"fault spec {spec!r}: need 0 <= START < STOP")
    return parsed


def _fault_config(name: str):
    """``(class id, FaultConfig)`` of a fault name ``class[/method]``."""
    from jaxfault.config import FaultConfig

    fault_class, _, method = name.partition("/")
    if fault_class not in CLASSES[1:]:
        raise ValueError(f"unknown fault class {fault_class!r}; one of {CLASSES[1:]}")
    config = FaultConfig()
    if method:
        if fault_class != "channel_failure" or method not in ("clusters", "rings", "mixed"):
            raise ValueError(
                f"{name!r}: only channel_failure takes a method (clusters, rings or mixed)"
            )
        config = dataclasses.replace(
            config, channel_failure=dataclasses.replace(config.channel_failure, method=method)
        )
    return CLASSES.index(fault_class), config


def inject_faults(
    frames: Iterable[StreamFrame], faults: tuple[tuple[str, int, int | None], ...], seed: int = 0
) -> Iterator[StreamFrame]:
    """`frames` with each fault ``(class[/method], start, stop)`` applied by the project's
    generators from frame index start up to (not including) stop; the first fault that covers
    a frame applies. One key per fault (from `seed` and its place in `faults`) fixes its
    parameters, so a blocked sector or a set of dead channels stays the same while the fault
    lasts. A faulty frame's label is the class, its ``fault`` the drawn parameters; others are
    labelled normal. Frames without a sweep pass through as they are."""
    from jaxfault.faults import apply_fault

    configs = [_fault_config(name) for name, _, _ in faults]
    for frame in frames:
        if frame.xyz is None:
            yield frame
            continue
        label, params, xyz, ring = "normal", None, frame.xyz, frame.ring
        for number, (_, start, stop) in enumerate(faults):
            if frame.index >= start and (stop is None or frame.index < stop):
                class_id, config = configs[number]
                cloud = PointCloud(xyz, ring=ring)
                cloud, info = apply_fault(class_id, cloud, (seed * 1009 + number) % 2**31, config)
                xyz, ring, label, params = cloud.xyz, cloud.ring, CLASSES[class_id], info.params
                break
        yield dataclasses.replace(frame, xyz=xyz, ring=ring, label=label, fault=params)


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


# --- the detector loop and CLI ----------------------------------------------------------


def run_stream(
    frames, verifier, *, out=None, diagnostic: bool = False, drop_ring: bool = False
) -> dict:
    """Runs every frame through `verifier`, writing one JSON line per frame to `out` (a text
    file; None writes nothing), and returns the summary. A STALE line comes first when a
    frame arrives more than the verifier's ``stale_timeout`` after the previous one."""
    from jaxfault.verifier import Level, dumps

    latencies, faults, malformed = [], [], 0
    levels = {level.name: 0 for level in Level}
    labels, latched, new_lidar, indices = [], [], [], []

    def emit(line: str):
        if out is not None:
            out.write(line + "\n")

    for frame in frames:
        if latencies and np.isfinite(frame.timestamp):  # not before the first frame
            stale = verifier.tick(frame.timestamp)
            if stale is not None:
                levels["STALE"] += 1
                emit(
                    json.dumps(stale.to_diagnostic(verifier.config)) if diagnostic else dumps(stale)
                )
        start = time.perf_counter()
        ring = None if drop_ring else frame.ring
        verdict = verifier.observe(
            frame.xyz, frame.timestamp, duration=frame.duration, error=frame.error, ring=ring
        )
        latency = (time.perf_counter() - start) * 1e3
        latencies.append(latency)
        levels[verdict.level.name] += 1
        malformed += verdict.error is not None
        faults.extend(fault.to_dict() for fault in verdict.new_faults)
        labels.append(frame.label)
        latched.append(any(f.kind == "lidar_fault" for f in verdict.faults))
        new_lidar.append(any(f.kind == "lidar_fault" for f in verdict.new_faults))
        indices.append(frame.index)
        if diagnostic:
            emit(json.dumps(verdict.to_diagnostic(verifier.config)))
        else:
            emit(
                dumps(
                    verdict,
                    latency_ms=round(latency, 3),
                    duration=frame.duration,
                    origin=frame.origin,
                    rings=None if verifier.last_rings is None else verifier.last_rings.to_dict(),
                    **({"label": frame.label} if frame.label is not None else {}),
                )
            )
    lat = np.asarray(latencies) if latencies else np.zeros(1)
    summary = {
        "frames": len(latencies),
        "levels": levels,
        "malformed_frames": int(malformed),
        "faults": faults,
        "latency_ms": {
            "median": float(np.median(lat)),
            "p95": float(np.percentile(lat, 95)),
            "max": float(lat.max()),
        },
    }
    if any(label is not None for label in labels):  # a labelled (simulated) stream
        onsets = []
        for episode in scoring.episodes(labels, latched):
            row = episode.to_dict()
            row["onset"] = indices[episode.onset]
            row["alarm"] = None if episode.alarm is None else indices[episode.alarm]
            onsets.append(row)
        summary["onsets"] = onsets
        summary["alarms_on_normal_frames"] = scoring.false_alarms(labels, new_lidar)
    return summary


def _frames_from_args(args) -> Iterator[StreamFrame]:
    faults = tuple(parse_fault(spec) for spec in args.fault)
    if args.source == "sim":
        if not args.rotation_hz > 0:
            raise ValueError(f"--rotation-hz must be positive, got {args.rotation_hz}")
        return sim_frames(
            args.frames, faults=faults, seed=args.seed, scene=tuple(args.scene.split(",")),
            rotation_hz=args.rotation_hz, sensor=args.sensor or "hdl32e",
        )  # fmt: skip
    if args.path is None:
        raise ValueError(f"--source {args.source} needs --path")
    if args.source == "directory":
        if not args.rate > 0:
            raise ValueError(f"--rate must be a positive frame rate in Hz, got {args.rate}")
        frames = directory_frames(args.path, rate=args.rate, timestamps=args.timestamps)
    elif args.source == "rosbag":
        frames = rosbag_frames(args.path, topic=args.topic)
    else:
        frames = pcap_frames(args.path, model=args.lidar_model)
    return inject_faults(frames, faults, args.seed) if faults else frames


def _elevations(args):
    """The elevation table of ``--sensor`` for a recorded source (None for sim or none)."""
    if args.sensor is None:
        return None
    from jaxfault.config import SENSOR_PRESETS

    if args.sensor not in SENSOR_PRESETS:
        raise ValueError(f"unknown --sensor {args.sensor!r}; known: {SENSOR_PRESETS}")
    if args.source == "sim":
        return None
    from jaxfault.sim import PRESETS

    return PRESETS[args.sensor].elevations_deg


def _yes_no(text: str) -> bool:
    """A boolean option's value: true/false, yes/no, on/off or 1/0."""
    words = {"true": True, "yes": True, "on": True, "1": True,
             "false": False, "no": False, "off": False, "0": False}  # fmt: skip
    if text.lower() not in words:
        raise argparse.ArgumentTypeError(f"expected true or false, got {text!r}")
    return words[text.lower()]


def _default_model():
    from jaxfault.predict import DEFAULT_MODEL

    return DEFAULT_MODEL


def main(argv=None) -> int:
    from jaxfault.verifier import Verifier, VerifierConfig

    parser = argparse.ArgumentParser(
        prog="python -m jaxfault.stream",
        description="Run the stepwise lidar fault verifier on a stream; one JSON line a frame.",
    )
    parser.add_argument("--source", required=True, choices=("directory", "rosbag", "pcap", "sim"))
    parser.add_argument("--path", help="scan directory, bag (file or ROS2 folder) or pcap")
    parser.add_argument(
        "--lidar-model",
        default="HDL32E",
        choices=sorted(PCAP_MODELS),
        help="pcap: the Velodyne model to decode as (its packets' model byte is overridden)",
    )
    parser.add_argument("--topic", help="PointCloud2 topic of a bag (needed if it has several)")
    parser.add_argument("--rate", type=float, default=10.0, help="directory frame rate, Hz")
    parser.add_argument("--timestamps", help="directory side file: 'timestamp [duration]' lines")
    parser.add_argument("--frames", type=int, default=100, help="sim: frames to simulate")
    parser.add_argument(
        "--fault", action="append", default=[], metavar="CLASS[/METHOD]@START[:STOP]",
        help="inject a fault from frame START (to STOP), any source; repeatable; METHOD is a "
        "channel failure's (clusters, rings, mixed)",
    )  # fmt: skip
    parser.add_argument("--seed", type=int, default=0, help="sim: scene seed; the faults' key")
    parser.add_argument(
        "--scene", default="urban", help="sim: scene families, comma-separated, one per 100 frames"
    )
    parser.add_argument("--rotation-hz", type=float, default=10.0, help="sim: spin rate, Hz")
    parser.add_argument(
        "--sensor",
        help="a sensor preset (jaxfault.sim.PRESETS; sim: the one simulated, hdl32e by default; "
        "other sources: its elevation table gives rings to sweeps that carry none)",
    )
    parser.add_argument(
        "--model", default=str(_default_model()),
        help="model folder (default: the shipped pretrained/default); 'none' skips the model",
    )  # fmt: skip
    parser.add_argument(
        "--drop-ring", action="store_true",
        help="withhold the sweeps' ring field: rings are recovered from point order or geometry",
    )  # fmt: skip
    parser.add_argument("--diagnostic", action="store_true", help="print DiagnosticStatus dicts")
    parser.add_argument("--output", help="write the JSON lines here instead of stdout")
    for field in dataclasses.fields(VerifierConfig):
        kind = _yes_no if isinstance(field.default, bool) else type(field.default)
        parser.add_argument(
            f"--{field.name.replace('_', '-')}", type=kind, default=field.default,
            help=f"verifier {field.name} (default {field.default})",
        )  # fmt: skip
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    try:
        names = [f.name for f in dataclasses.fields(VerifierConfig)]
        config = VerifierConfig(**{name: getattr(args, name) for name in names})
        predictor = None
        if args.model.lower() != "none":
            from jaxfault.predict import load_predictor

            predictor = load_predictor(args.model)
        frames = _frames_from_args(args)
        out = open(args.output, "w") if args.output else sys.stdout  # noqa: SIM115
        try:
            verifier = Verifier(predictor, config, elevations_deg=_elevations(args))
            verifier.warmup()
            summary = run_stream(
                frames, verifier, out=out, diagnostic=args.diagnostic, drop_ring=args.drop_ring
            )
            out.write(json.dumps({"summary": summary}) + "\n")
        finally:
            if out is not sys.stdout:
                out.close()
    except (ValueError, OSError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
