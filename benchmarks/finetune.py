"""A rig or fine-tuning? Both learnt from the same few normal sweeps of one real rig.

    python benchmarks/finetune.py [--pcap ../shared/realdata/vlp16_veloview.pcap]
        [--sensor vlp16] [--reference 10] [--epochs 4] [--draws 3] [--workdir runs/finetune]

The first ``--reference`` sweeps of a real recording are the user's "few normal sweeps": a rig
is learnt from them (``python -m jaxfault.rig learn``), and the shipped model is fine-tuned on
them (``python train.py --init pretrained/default`` with a directory source: the project's
faults synthesised on those sweeps, ``--epochs`` epochs). The recording's other sweeps are then
judged as they are and with ``--draws`` keyed draws of each fault variant, by the shipped model
alone, the shipped model with the rig, the fine-tuned model alone and the fine-tuned model with
the rig; the table gives each one's normal sweeps called normal, its accuracy and its recall of
each variant, and the fine-tuning's wall time.
"""

from __future__ import annotations

import argparse
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from jaxfault import C_THRESH
from jaxfault.io import PointCloud, write_points
from jaxfault.memory import keep_freed_memory

REALDATA = Path(__file__).resolve().parents[2] / "shared" / "realdata"


def _recording(pcap: Path, sensor: str) -> list[PointCloud]:
    from jaxfault.monitor.frames import pcap_frames

    return [PointCloud(f.xyz, ring=f.ring) for f in pcap_frames(str(pcap), sensor=sensor)]


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(
        description=__doc__.splitlines()[0], formatter_class=argparse.ArgumentDefaultsHelpFormatter
    )
    parser.add_argument("--pcap", default=str(REALDATA / "vlp16_veloview.pcap"))
    parser.add_argument("--sensor", default="vlp16", help="the pcap's decoder")
    parser.add_argument("--reference", type=int, default=10, help="normal sweeps to learn from")
    parser.add_argument("--epochs", type=int, default=4, help="fine-tuning epochs")
    parser.add_argument("--draws", type=int, default=3, help="fault draws per variant")
    parser.add_argument("--every", type=int, default=2, help="judge every n-th other sweep")
    parser.add_argument("--workdir", default="runs/finetune", help="fine-tuning run folder")
    parser.add_argument("--one", action="store_true", help="also a rig of the first sweep alone")
    args = parser.parse_args(argv)
    keep_freed_memory()
    from jaxfault.predict import DEFAULT_MODEL, load_predictor
    from jaxfault.realcheck import check_sweeps, summarise
    from jaxfault.rig import Rig

    sweeps = _recording(Path(args.pcap), args.sensor)
    # A recording's last sweep can be cut short (the shared pcap ends 370 returns into one):
    # truncated data, not a normal sweep.
    typical = np.median([len(c) for c in sweeps])
    whole = [i for i, c in enumerate(sweeps) if len(c) >= 0.5 * typical]
    reference = [sweeps[i] for i in whole[: args.reference]]
    judged = whole[args.reference :: args.every]
    others = [sweeps[i] for i in judged]
    work = Path(args.workdir)
    folder = work / "reference"
    folder.mkdir(parents=True, exist_ok=True)
    for i, cloud in enumerate(reference):
        write_points(folder / f"{i:04d}.npz", cloud)
    shipped = load_predictor(DEFAULT_MODEL)
    rig = Rig.learn(reference, shipped.data)
    rigs_of = {"yes": rig, "first sweep": Rig.learn(reference[:1], shipped.data)}
    start = time.perf_counter()
    cmd = [sys.executable, "train.py", "--config", "configs/default.py", "--workdir",
           str(work / "run"), "--init", str(DEFAULT_MODEL), "--no-progress",
           "--config.data.source.kind=directory", f"--config.data.source.path={folder}",
           f"--config.epochs={args.epochs}", "--config.warmup_epochs=0.0"]  # fmt: skip
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
    tuned_s = time.perf_counter() - start
    tuned = load_predictor(work / "run")
    named = {f"sweep {i}": c for i, c in zip(judged, others, strict=True)}
    cut = len(sweeps) - len(whole)
    print(f"{Path(args.pcap).name}: {len(reference)} reference sweeps, {len(named)} judged "
          f"({cut} cut-short sweep{'s' * (cut != 1)} left out), "
          f"{args.draws} draws per fault variant ({platform.machine()}, {os.cpu_count()} CPUs); "
          f"fine-tuning {args.epochs} epochs: {tuned_s:.0f} s")  # fmt: skip
    print("| model | rig | normal called normal | accuracy | ch. clusters | ch. rings "
          "| global | partial |")  # fmt: skip
    print("|---|---|---:|---:|---:|---:|---:|---:|")
    for label, predictor in (("shipped", shipped), ("fine-tuned", tuned)):
        for with_rig in ("no", "yes", "first sweep") if args.one else ("no", "yes"):
            rigs = None if with_rig == "no" else {n: rigs_of[with_rig] for n in named}
            results = check_sweeps(predictor, named, draws=args.draws, rigs=rigs)
            table = summarise(results, C_THRESH)
            normal = sum(r["normal_ok"] for r in table.values())
            accuracy = np.mean([r.predicted == r.label for r in results])
            variants = {
                v: np.mean([row["variants"][v] for row in table.values()])
                for v in next(iter(table.values()))["variants"]
            }
            cells = " | ".join(f"{variants[v]:.2f}" for v in variants)
            print(f"| {label} | {with_rig} | {normal} of {len(table)} "
                  f"| {accuracy:.3f} | {cells} |", flush=True)  # fmt: skip


if __name__ == "__main__":
    main()
