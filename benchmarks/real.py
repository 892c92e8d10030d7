"""Real sweeps decide: the shipped model on every sweep and recording of ../shared/realdata/.

    python benchmarks/real.py [--model pretrained/default] [--realdata ../shared/realdata]
                              [--draws 12] [--c-thresh 0.9]

Every sweep is checked twice: with its ring field where the file has one, and with the field
withheld (rings recovered from the point order or geometry, :mod:`jaxfault.rings`). A third
table gives the ring recovery itself: the share of returns whose recovered ring is right, in
file order and with the points shuffled, on every sweep that has a ring field to compare with.

Each real sweep is classified as it is (it must be called normal: ``c_model < c_thresh``) and
with --draws keyed draws of each fault generator on it (channel failure by clusters and by
rings, global occlusion, partial occlusion; applied to every return of the sweep, as the dataset
builder does). Then the real VLP-16 pcap runs through the stream CLI
(``python -m jaxfault.stream --source pcap --sensor vlp16``) and its false alarms are
counted. Prints one table (and the pcap's line); figures are deterministic for a model. Under
each table: accuracy per sensor, the normal sweeps called normal, the examples right pooled over
every sweep, and the paper's channel failure (clusters) caught by the share of the sweep's
returns each draw removed (the generator's draws range from a few percent to nearly all).

The rig tables (``--tables rig`` prints them alone) judge every sweep against a rig
(:mod:`jaxfault.rig`) learnt from ANOTHER sweep of the same rig where the folder holds one
(:data:`PARTNERS`), else from the sweep itself, with the same fault draws, with the ring field
and with it withheld (the rig then learnt without it too). Then the VLP-16 pcap is streamed with
a rig learnt by ``python -m jaxfault.rig learn`` from its first 10 sweeps: its false alarms,
and the frames from a fault's onset (sweep 20) to its conclusion.

The tilted tables (``--tables tilted``, not part of the default run) judge every sweep as a
unit pitched and rolled on its mount (:data:`TILTS`) whose points are given in the vehicle's
frame, as many ROS pipelines publish them: the faults act in the sensor's frame, then the
sweep and each faulted copy are turned and judged without a ring field, each numbered afresh
(the first table, level, is that protocol's reference: what ``check --drop-ring`` gives on a
faulted file).
"""

from __future__ import annotations

import argparse
import dataclasses
import itertools
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from jaxfault import C_THRESH, CLASSES
from jaxfault.grid import returns_mask
from jaxfault.io import read_points
from jaxfault.memory import keep_freed_memory
from jaxfault.predict import load_predictor
from jaxfault.realcheck import check_sweeps, summarise
from jaxfault.rings import NO_RETURN, recover_rings, ring_accuracy

# What each shared file is (../shared/realdata/SOURCES.md); unknown files are listed by name.
SENSORS = {
    "nuscenes_hdl32e.pcd.bin": "HDL-32E 20 Hz",
    "hdl32e_fastgicp.pcd": "HDL-32E 10 Hz",
    "kitti_hdl64e.bin": "HDL-64E",
    "kitti_hdl64e_2.npz": "HDL-64E",
    "vlp16.npz": "VLP-16",
    "pandar40p.npz": "Pandar40P",
    "pandarqt64.npz": "PandarQT64",
    "pandarxt32.npz": "PandarXT-32",
    "ouster_os1_128.npz": "OS1-128",
    "rsbpearl.npz": "RS-Bpearl",
    "rsrubyplus.npz": "RS-Ruby Plus",
    "av2_vlp32c_lower.npz": "VLP-32C, lower (upside down)",
    "av2_vlp32c_upper.npz": "VLP-32C, upper",
}
PCAP = ("vlp16_veloview.pcap", "vlp16")
# Other sweeps of the same rig in the folder: KITTI's two sweeps are of one car's HDL-64E.
PARTNERS = {"kitti_hdl64e.bin": "kitti_hdl64e_2.npz", "kitti_hdl64e_2.npz": "kitti_hdl64e.bin"}


def _pcap_row(model: str, path: Path, drop_ring: bool = False, extra=()) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "lines.jsonl"
        cmd = [sys.executable, "-m", "jaxfault.stream", "--source", "pcap", "--path", str(path),
               "--sensor", PCAP[1], "--model", model, "--output", str(out)]  # fmt: skip
        cmd += ["--drop-ring"] if drop_ring else []
        cmd += list(extra)
        subprocess.run(cmd, check=True)
        lines = [json.loads(line) for line in out.read_text().splitlines()]
    frames = [line for line in lines if "summary" not in line]
    c_model = [f["stages"]["model_confidence"]["value"] for f in frames if f.get("stages")]
    c_model = [c for c in c_model if c is not None]
    summary = lines[-1]["summary"]
    return {"summary": summary, "c_model_max": max(c_model) if c_model else None}


def _ring_table(clouds: dict) -> None:
    """Ring recovery against the ring field, in file order and shuffled (one fixed shuffle)."""
    print("## Ring recovery (ring field withheld), share of returns with the right ring")
    print("| sweep | sensor | rings (field) | file order: source | right "
          "| shuffled: source | right | ms |")  # fmt: skip
    print("|---|---|---:|---|---:|---|---:|---:|")
    for name, cloud in clouds.items():
        if cloud.ring is None:
            continue
        keep = returns_mask(cloud.xyz, NO_RETURN)
        start = time.perf_counter()
        ordered = recover_rings(cloud.xyz)
        ms = (time.perf_counter() - start) * 1e3
        perm = np.random.default_rng(0).permutation(len(cloud))
        shuffled = recover_rings(cloud.xyz[perm])
        right = ring_accuracy(ordered.ring[keep], cloud.ring[keep])
        right_shuffled = ring_accuracy(shuffled.ring[keep[perm]], cloud.ring[perm][keep[perm]])
        print(f"| {name} | {SENSORS.get(name, '?')} | {len(np.unique(cloud.ring[keep]))} "
              f"| {ordered.source} ({ordered.n_rings}) | {right:.4f} "
              f"| {shuffled.source} ({shuffled.n_rings}) | {right_shuffled:.4f} "
              f"| {ms:.0f} |")  # fmt: skip
    print()


def _rig_stream(model: str, pcap: Path, drop_ring: bool) -> None:
    """The pcap streamed with a rig learnt from its first 10 sweeps, as is and with faults
    from sweep 20."""
    with tempfile.TemporaryDirectory() as tmp:
        rig = Path(tmp) / "rig.json"
        learn = [sys.executable, "-m", "jaxfault.rig", "learn", str(pcap), "--sensor", PCAP[1],
                 "--frames", "10", "--out", str(rig), "--model", model]  # fmt: skip
        subprocess.run(learn + (["--drop-ring"] if drop_ring else []), check=True)
        flag = ", --drop-ring" if drop_ring else ""
        for fault in (None, "channel_failure/rings@20", "partial_occlusion@20",
                      "global_occlusion@20", "channel_failure/clusters@20"):  # fmt: skip
            extra = ["--rig", str(rig)] + (["--fault", fault] if fault else [])
            s = _pcap_row(model, pcap, drop_ring, extra)["summary"]
            if fault is None:
                print(f"{PCAP[0]} with its rig ({PCAP[1]}{flag}): {s['frames']} frames, "
                      f"{len(s['faults'])} concluded fault(s) (false alarms)")  # fmt: skip
                continue
            onset = next((o for o in s.get("onsets", ()) if o["onset"] == 20), None)
            alarm = None if onset is None or onset["alarm"] is None else onset["alarm"] - 20
            print(f"{PCAP[0]} with its rig ({PCAP[1]}{flag}), {fault}: concluded "
                  f"{'never' if alarm is None else f'{alarm} frames after onset'}, "
                  f"{s.get('alarms_on_normal_frames')} alarm(s) on normal frames")  # fmt: skip


def _rig_tables(predictor, clouds: dict, args) -> dict:
    from jaxfault.rig import Rig

    tables = {}
    for label, drop in (("rig, ring field as read", False), ("rig, ring field withheld", True)):
        sweeps = {n: dataclasses.replace(c, ring=None) if drop else c for n, c in clouds.items()}
        rigs, learnt_from = {}, {}
        for name in sweeps:
            source = PARTNERS.get(name) if PARTNERS.get(name) in sweeps else name
            rigs[name] = Rig.learn([sweeps[source]], predictor.data)
            learnt_from[name] = source
        title = (
            f"{label} (learnt from another sweep of the rig: "
            + ", ".join(f"{n} <- {s}" for n, s in learnt_from.items() if s != n)
            + "; else from the sweep itself)"
        )
        tables[label] = _model_table(predictor, sweeps, args, title, rigs=rigs)
    return tables


# Tilted units in a vehicle-frame cloud: (pitch, roll) in degrees; the first, level, is the
# same protocol's reference (each copy numbered afresh, without its field).
TILTS = ((0.0, 0.0), (15.0, 5.0), (30.0, 10.0))


def _tilted(pitch_deg: float, roll_deg: float):
    """The points of a unit pitched and rolled by these angles, in the vehicle's frame."""
    p, r = np.radians(pitch_deg), np.radians(roll_deg)
    pitch = np.array([[np.cos(p), 0, np.sin(p)], [0, 1, 0], [-np.sin(p), 0, np.cos(p)]])
    roll = np.array([[1, 0, 0], [0, np.cos(r), -np.sin(r)], [0, np.sin(r), np.cos(r)]])
    turn = pitch @ roll
    return lambda xyz: (np.asarray(xyz, np.float64) @ turn.T).astype(np.float32)


def _tilted_tables(predictor, clouds: dict, args, level_only: bool = False) -> dict:
    tables = {}
    for pitch, roll in ((0.0, 0.0),) if level_only else TILTS:
        label = (
            f"tilted (pitch {pitch:g}, roll {roll:g} degrees), vehicle frame, no ring field"
            if pitch or roll
            else "level, no ring field, each copy numbered afresh"
        )
        tables[label] = _model_table(predictor, clouds, args, label, frame=_tilted(pitch, roll))
    return tables


def _model_table(predictor, clouds: dict, args, label: str, rigs=None, frame=None) -> dict:
    start = time.perf_counter()
    results = check_sweeps(predictor, clouds, draws=args.draws, rigs=rigs, frame=frame)
    table = summarise(results, args.c_thresh)
    seconds = time.perf_counter() - start
    print(f"## {label}: {args.model} ({platform.machine()}, {os.cpu_count()} CPUs; "
          f"{args.draws} draws per fault variant; {seconds:.0f} s)")  # fmt: skip
    head = ["sweep", "sensor", "accuracy"] + [c.replace("_", " ") for c in CLASSES]
    head += ["ch. clusters", "ch. rings", "normal c_model", "normal?"]
    print("| " + " | ".join(head) + " |")
    print("|" + "---|" * len(head))
    for name, row in table.items():
        cells = [name, SENSORS.get(name, "?"), f"{row['accuracy']:.3f}"]
        cells += [f"{row['recall'][c]:.2f}" for c in CLASSES]
        cells += [f"{row['variants']['channel_failure/clusters']:.2f}"]
        cells += [f"{row['variants']['channel_failure/rings']:.2f}"]
        cells += [f"{row['normal_c_model']:.3g}", "yes" if row["normal_ok"] else "**no**"]
        print("| " + " | ".join(cells) + " |")
    by_sensor: dict[str, list] = {}
    for r in results:
        by_sensor.setdefault(SENSORS.get(r.sweep, r.sweep), []).append(r.predicted == r.label)
    print()
    print("accuracy per sensor: " + ", ".join(
        f"{s} {np.mean(v):.3f}" for s, v in sorted(by_sensor.items())))  # fmt: skip
    normals = [row["normal_ok"] for row in table.values()]
    print(f"normal sweeps called normal: {sum(normals)} of {len(normals)}")
    right = sum(r.predicted == r.label for r in results)
    unjudged = sum(r.predicted < 0 for r in results)
    print(f"pooled: {right} of {len(results)} examples right ({right / len(results):.3f}); "
          f"not judged (a miss): {unjudged}")  # fmt: skip
    if rigs is not None:
        checked = sum(r.verdict(args.c_thresh) == CLASSES[r.label] for r in results)
        share = checked / len(results)
        print(f"as `check --rig` judges them (c_model >= {args.c_thresh:g} flags, else the "
              f"rig's marks or a blocked sector beside the model): {checked} of {len(results)} "
              f"({share:.4f})")  # fmt: skip
    _by_share_removed(results, "channel_failure/clusters")
    print()
    return table


def _by_share_removed(results, variant: str) -> None:
    """How often `variant` is caught, by the share of the sweep's returns its draw removed."""
    rows = [r for r in results if r.variant == variant]
    if not rows:
        return
    edges = (0.0, 0.2, 0.3, 0.4, 0.5, 1.01)
    cells = []
    for low, high in itertools.pairwise(edges):
        inside = [r for r in rows if low <= r.removed < high]
        caught = sum(r.predicted == r.label for r in inside)
        cells.append(f"{100 * low:.0f}-{min(100, 100 * high):.0f} %: {caught} of {len(inside)}")
    print(f"{variant} caught, by the share of the sweep's returns the draw removed: "
          + ", ".join(cells))  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__.splitlines()[0], formatter_class=argparse.ArgumentDefaultsHelpFormatter
    )
    parser.add_argument("--model", default="pretrained/default", help="the model folder")
    parser.add_argument(
        "--realdata",
        default=str(Path(__file__).parents[2] / "shared/realdata"),
        help="the folder of real sweeps and recordings",
    )
    parser.add_argument(
        "--draws", type=int, default=12, help="keyed draws of each fault generator per sweep"
    )
    parser.add_argument(
        "--c-thresh",
        type=float,
        default=C_THRESH,
        help="a sweep is called normal when c_model = 1 - p(normal) is below this",
    )
    parser.add_argument("--json", help="also write the per-sweep summary to this JSON file")
    parser.add_argument(
        "--tables",
        choices=("all", "rig", "tilted", "afresh"),
        default="all",
        help="rig: the rig tables alone; tilted: the tilted units' tables alone; afresh: the "
        "level one alone (no ring field, each faulted copy numbered afresh, as check "
        "--drop-ring numbers a faulted file)",
    )
    args = parser.parse_args()
    keep_freed_memory()  # as every jaxfault command does
    root = Path(args.realdata)
    predictor = load_predictor(args.model)
    names = sorted(p.name for p in root.iterdir() if p.suffix in (".bin", ".pcd", ".npz", ".npy"))
    clouds = {name: read_points(root / name) for name in names}
    tables = {}
    if args.tables == "all":
        _ring_table(clouds)
        for label, drop in (("ring field as read", False), ("ring field withheld", True)):
            sweeps = {
                n: dataclasses.replace(c, ring=None) if drop else c for n, c in clouds.items()
            }
            tables[label] = _model_table(predictor, sweeps, args, label)
    if args.tables in ("tilted", "afresh"):
        tables.update(_tilted_tables(predictor, clouds, args, level_only=args.tables == "afresh"))
    if args.tables in ("all", "rig"):
        tables.update(_rig_tables(predictor, clouds, args))
    pcap = root / PCAP[0]
    if pcap.is_file() and args.tables in ("all", "rig"):
        for drop in (False, True):
            _rig_stream(args.model, pcap, drop)
    if pcap.is_file() and args.tables == "all":
        for drop in (False, True):
            row = _pcap_row(args.model, pcap, drop)
            s = row["summary"]
            print(f"{PCAP[0]} through the stream ({PCAP[1]}{', --drop-ring' if drop else ''}): "
                  f"{s['frames']} frames, {len(s['faults'])} concluded fault(s) (false alarms), "
                  f"levels {s['levels']}, max c_model {row['c_model_max']}")  # fmt: skip
    if args.json:
        Path(args.json).write_text(json.dumps(tables, indent=2))


if __name__ == "__main__":
    main()
