"""The stream CLI: a source's frames through the verifier, one JSON line a frame.

    python -m jaxfault.stream --source sim --frames 200 --fault partial_occlusion@50:120
    python -m jaxfault.stream --source directory --path scans/ [--rate 10 | --timestamps t.txt]
    python -m jaxfault.stream --source rosbag --path drive.bag [--topic /velodyne_points]
    python -m jaxfault.stream --source pcap --path drive.pcap

(``python -m jaxfault.monitor`` is the same command.)
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from collections.abc import Iterator

from jaxfault import DEFAULT_MODEL
from jaxfault.cli import entry_point, log_to_stderr
from jaxfault.memory import keep_freed_memory
from jaxfault.monitor.frames import (
    PCAP_MODELS,
    StreamFrame,
    directory_frames,
    pcap_frames,
    rosbag_frames,
    sim_frames,
)
from jaxfault.monitor.inject import inject_faults, parse_fault
from jaxfault.monitor.run import run_stream

__all__ = ["main"]

_LIDAR_MODELS = {"HDL32E": "hdl32e", "VLP16": "vlp16", "VLP32C": "vlp32c"}  # --lidar-model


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
        frames = pcap_frames(args.path, sensor=args.sensor or "hdl32e")
    return inject_faults(frames, faults, args.seed) if faults else frames


def _elevations(args):
    """The elevation table of ``--sensor`` for a recorded source (None for sim or none)."""
    if args.sensor is None:
        return None
    from jaxfault.sensors import get_sensor

    sensor = get_sensor(args.sensor)  # a clear error for an unknown key, whatever the source
    if args.source == "sim":
        return None
    return sensor.elevations_deg


def _yes_no(text: str) -> bool:
    """A boolean option's value: true/false, yes/no, on/off or 1/0."""
    words = {"true": True, "yes": True, "on": True, "1": True,
             "false": False, "no": False, "off": False, "0": False}  # fmt: skip
    if text.lower() not in words:
        raise argparse.ArgumentTypeError(f"expected true or false, got {text!r}")
    return words[text.lower()]


def _verifier_config(args):
    """The verifier config: ``--config`` (a file whose ``get_config()`` returns a
    :class:`jaxfault.config.VerifierConfig`, e.g. ``configs/verifier.py``) or the defaults,
    then every threshold flag given on the command line."""
    from jaxfault.config import VerifierConfig, load_config

    base = (
        VerifierConfig() if args.config is None else load_config(args.config, kind=VerifierConfig)
    )
    given = {f.name: getattr(args, f.name) for f in dataclasses.fields(VerifierConfig)}
    return dataclasses.replace(base, **{k: v for k, v in given.items() if v is not None})


@entry_point
def main(argv=None, prog: str = "python -m jaxfault.monitor") -> int:
    from jaxfault.config import VerifierConfig

    parser = argparse.ArgumentParser(
        prog=prog,
        description="Run the stepwise lidar fault verifier on a stream; one JSON line a frame.",
    )
    parser.add_argument("--source", required=True, choices=("directory", "rosbag", "pcap", "sim"))
    parser.add_argument("--path", help="scan directory, bag (file or ROS2 folder) or pcap")
    parser.add_argument(  # the first name of --sensor for a pcap, still understood
        "--lidar-model", choices=sorted(_LIDAR_MODELS), help=argparse.SUPPRESS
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
        help="the sensor, a catalogue key (jaxfault.sensors, docs/sensors.md): sim: the one "
        "simulated; pcap: the one decoded (" + ", ".join(PCAP_MODELS) + "); both hdl32e by "
        "default; other sources: its elevation table gives rings to sweeps that carry none",
    )
    parser.add_argument(
        "--model", default=str(DEFAULT_MODEL),
        help="model folder (default: the shipped pretrained/default); 'none' skips the model",
    )  # fmt: skip
    parser.add_argument(
        "--drop-ring", action="store_true",
        help="withhold the sweeps' ring field: rings are recovered from point order or geometry",
    )  # fmt: skip
    parser.add_argument(
        "--rig", help="the unit's rig (python -m jaxfault.rig learn ... --out RIG.json); without "
        "one, a rig is learnt from the first frames the model calls normal (--learn-rig)",
    )  # fmt: skip
    parser.add_argument(
        "--learn-rig", type=int, default=10, metavar="N",
        help="without --rig: learn the rig from the first N frames called normal (0: never)",
    )  # fmt: skip
    parser.add_argument("--diagnostic", action="store_true", help="print DiagnosticStatus dicts")
    parser.add_argument("--output", help="write the JSON lines here instead of stdout")
    parser.add_argument(
        "--config", help="verifier config file (get_config() -> VerifierConfig), e.g. "
        "configs/verifier.py; the threshold flags below override it",
    )  # fmt: skip
    for field in dataclasses.fields(VerifierConfig):
        kind = _yes_no if isinstance(field.default, bool) else type(field.default)
        parser.add_argument(
            f"--{field.name.replace('_', '-')}", type=kind, default=None,
            help=f"verifier {field.name} (default {field.default})",
        )  # fmt: skip
    args = parser.parse_args(argv)
    if args.learn_rig < 0:
        parser.error(f"--learn-rig must be 0 or more, got {args.learn_rig}")
    if args.lidar_model is not None:
        sensor = _LIDAR_MODELS[args.lidar_model]
        print(f"note: --lidar-model is now --sensor {sensor}", file=sys.stderr)
        args.sensor = args.sensor or sensor
    log_to_stderr()
    keep_freed_memory()
    config = _verifier_config(args)
    predictor = None
    if args.model.lower() != "none":
        from jaxfault.predict import load_predictor

        predictor = load_predictor(args.model)
    frames = _frames_from_args(args)
    out = open(args.output, "w") if args.output else sys.stdout  # noqa: SIM115
    try:
        from jaxfault.monitor.verifier import Verifier

        rig = None
        if args.rig is not None:
            from jaxfault.rig import Rig

            sensor = args.sensor if args.source == "pcap" else None
            rig = Rig.load(args.rig, sensor=sensor)
        with Verifier(
            predictor, config, elevations_deg=_elevations(args), rig=rig,
            learn_rig=args.learn_rig,
        ) as verifier:  # fmt: skip
            verifier.warmup()
            summary = run_stream(
                frames, verifier, out=out, diagnostic=args.diagnostic, drop_ring=args.drop_ring
            )
        out.write(json.dumps({"summary": summary}) + "\n")
    finally:
        if out is not sys.stdout:
            out.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
