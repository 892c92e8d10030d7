"""``python -m jaxfault.rig learn FILE|DIR|BAG|PCAP [...] --out RIG.json``: learn a rig from a
few normal sweeps of it, print what was found, and save it (:mod:`jaxfault.rig`).

Each input is a sweep file (any format :func:`jaxfault.io.read_points` reads), a directory of
them, a ROS bag (a ``.bag`` file or a ROS2 bag folder) or a Velodyne ``.pcap``; a recording
gives its first ``--frames`` sweeps. Learning leaves out, with a warning, sweeps without returns
or with rings that cannot be recovered, and refuses when none is left; it warns where the
generic model (``--model``) does not call a reference sweep normal, since a rig learnt from a
faulty sweep would take the fault for the rig.
"""

from __future__ import annotations

import argparse
import dataclasses
import itertools
import json
import sys
from pathlib import Path

from jaxfault import C_THRESH, CLASSES, DEFAULT_MODEL, c_model
from jaxfault.cli import entry_point
from jaxfault.io import PointCloud, is_scan_file, read_points
from jaxfault.memory import keep_freed_memory


def _recording_clouds(path: Path, frames: int, sensor: str | None, topic: str | None):
    from jaxfault.monitor.frames import pcap_frames, rosbag_frames

    if path.suffix == ".pcap":
        stream = pcap_frames(str(path), sensor=sensor or "hdl32e")
    else:
        stream = rosbag_frames(str(path), topic=topic)
    out = []
    for frame in itertools.islice(stream, frames):
        if frame.xyz is None or frame.error:
            raise ValueError(f"{path}: frame {frame.index} is broken ({frame.error})")
        out.append((f"{path.name}#{frame.index}", PointCloud(frame.xyz, ring=frame.ring)))
    return out


def read_references(inputs, *, frames: int = 10, sensor=None, topic=None):
    """``[(name, PointCloud)]`` of every input (module docstring)."""
    clouds = []
    for item in inputs:
        path = Path(item)
        if not path.exists():
            raise ValueError(f"{path}: no such file or directory")
        is_bag = path.suffix == ".bag" or (path.is_dir() and (path / "metadata.yaml").exists())
        if path.suffix == ".pcap" or is_bag:
            clouds += _recording_clouds(path, frames, sensor, topic)
        elif path.is_dir():
            files = sorted(p for p in path.iterdir() if is_scan_file(p))
            if not files:
                raise ValueError(f"{path}: holds no sweep files")
            clouds += [(str(p), read_points(p)) for p in files]
        else:
            clouds.append((str(path), read_points(path)))
    return clouds


@entry_point
def main(argv=None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m jaxfault.rig", description=__doc__.split("\n\n")[0]
    )
    commands = parser.add_subparsers(dest="command", required=True)
    learn = commands.add_parser("learn", help="learn a rig from normal sweeps")
    learn.add_argument("inputs", nargs="+", help="sweep files, directories, bags or pcaps")
    learn.add_argument("--out", required=True, help="the rig file to write (JSON)")
    learn.add_argument("--drop-ring", action="store_true", help="withhold the ring field")
    learn.add_argument("--sensor", help="the catalogue key (jaxfault.sensors); pcap: decoder")
    learn.add_argument("--topic", help="a bag's PointCloud2 topic")
    learn.add_argument("--frames", type=int, default=10, help="sweeps of each recording")
    learn.add_argument(
        "--model", default=str(DEFAULT_MODEL),
        help="the generic model that checks the references ('none' skips the check)",
    )  # fmt: skip
    learn.add_argument("--json", action="store_true", help="print the rig's summary as JSON")
    args = parser.parse_args(argv)
    if args.frames < 1:
        parser.error("--frames must be at least 1")
    keep_freed_memory()
    from jaxfault.config import DataConfig
    from jaxfault.rig import Rig

    named = read_references(args.inputs, frames=args.frames, sensor=args.sensor, topic=args.topic)
    predictor = None
    if args.model.lower() != "none":
        from jaxfault.predict import load_predictor

        predictor = load_predictor(args.model)
    data = DataConfig() if predictor is None else predictor.data
    clouds = [cloud for _, cloud in named]
    if args.drop_ring:
        clouds = [dataclasses.replace(c, ring=None) for c in clouds]
    skipped: list[tuple[int, str]] = []
    rig = Rig.learn(clouds, data, sensor=args.sensor, skipped=skipped)
    warnings = [f"warning: {named[i][0]} left out of the rig: {why}" for i, why in skipped]
    if predictor is not None:
        left_out = {i for i, _ in skipped}
        for i, ((name, _), cloud) in enumerate(zip(named, clouds, strict=True)):
            if i in left_out:
                continue
            probs = predictor.predict_cloud(cloud)
            if c_model(probs) >= C_THRESH:
                called = CLASSES[int(probs[1:].argmax()) + 1]
                warnings.append(
                    f"warning: the generic model calls {name} {called} (c_model "
                    f"{c_model(probs):.3f}): learn only from sweeps known to be normal, "
                    "or the rig takes a fault for its own nature"
                )
    rig.save(args.out)
    for line in warnings:
        print(line, file=sys.stderr)
    if args.json:
        print(json.dumps({"rig": args.out, **rig.summary()}))
    else:
        of = f" of {len(clouds)}" if rig.sweeps != len(clouds) else ""
        print(f"{args.out}: rig learnt from {rig.sweeps}{of} sweep{'s' * (len(clouds) != 1)}")
        print("  " + rig.describe().replace("\n", "\n  "))
    return 0


if __name__ == "__main__":
    sys.exit(main())
