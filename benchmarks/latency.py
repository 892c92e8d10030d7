"""Per-frame latency of ``Verifier.observe``, every stage on, split by phase.

    python benchmarks/latency.py [--model pretrained/default] [--frames 20] [--warmup 5]
        [--sim vlp16,hdl32e,hdl64e,os1_128,vls128] [--no-real]

For every shared real sweep and one simulated urban sweep of each ``--sim`` preset (16 to 128
beams; the VLS-128 also with its no-returns kept, the size of a raw 10 Hz sweep), with the ring
field and with it withheld: a new :class:`jaxfault.monitor.Verifier` with the shipped model
sees the sweep ``--warmup + --frames`` times at 10 Hz; the first ``--warmup`` frames are not
timed (the rings' layout and the count reference are learnt there, as on a real stream). Prints
the median and 95th percentile of the whole ``observe`` and the median of each phase
(``Verifier.last_timings``): ring recovery, sampling (the host's part), cells and grid, the
model (what the host still waits for after the cells: the hybrid's point half runs on a
second thread beside the rings and cells, then its head reads the grid), the stages.

``--rig`` gives every verifier a rig (:mod:`jaxfault.rig`) learnt from another sweep of the
same unit (a simulated preset's seed-1 sweep; a real sweep's rig from itself), learnt with the
ring field where the sweep has one and without it for the withheld rows: ring-less sweeps are
then numbered by the rig's layout.
"""

from __future__ import annotations

import argparse
import os
import platform
from pathlib import Path

import numpy as np

from jaxfault.memory import keep_freed_memory

REALDATA = Path(__file__).resolve().parents[2] / "shared" / "realdata"
PHASES = ("rings", "sampling", "cells", "model", "stages")


def _sweeps(args):
    from jaxfault.io import is_scan_file, read_points
    from jaxfault.sim import PRESETS, simulate_scan

    if not args.no_real:
        for path in sorted(p for p in Path(args.realdata).iterdir() if is_scan_file(p)):
            cloud = read_points(path)
            yield path.name, cloud, cloud
    for name in filter(None, args.sim.split(",")):
        unit = PRESETS[name]
        reference = simulate_scan(1, "urban", sensor=unit)
        yield f"sim {name}", simulate_scan(0, "urban", sensor=unit), reference
        if name == "vls128":
            raw = simulate_scan(0, "urban", sensor=unit, returns_only=False)
            yield f"sim {name} raw", raw, simulate_scan(1, "urban", sensor=unit, returns_only=False)


def _run(predictor, cloud, ring, frames: int, warmup: int, rig=None):
    import time

    from jaxfault.monitor import Verifier, VerifierConfig

    totals, phases = [], {p: [] for p in PHASES}
    with Verifier(predictor, VerifierConfig(), rig=rig) as verifier:
        verifier.warmup()
        for i in range(warmup + frames):
            start = time.perf_counter()
            verifier.observe(cloud.xyz, 0.1 * i, duration=0.1, ring=ring)
            elapsed = (time.perf_counter() - start) * 1e3
            if i >= warmup:
                totals.append(elapsed)
                for phase in PHASES:
                    phases[phase].append(verifier.last_timings.get(phase, 0.0))
    return np.asarray(totals), {p: float(np.median(v)) for p, v in phases.items()}


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(
        description=__doc__.splitlines()[0], formatter_class=argparse.ArgumentDefaultsHelpFormatter
    )
    parser.add_argument("--model", default=None, help="model folder (default: the shipped one)")
    parser.add_argument("--frames", type=int, default=20, help="timed frames per sweep")
    parser.add_argument("--warmup", type=int, default=5, help="untimed frames first")
    parser.add_argument(
        "--sim", default="vlp16,hdl32e,hdl64e,os1_128,vls128", help="simulated presets"
    )
    parser.add_argument("--no-real", action="store_true", help="skip the shared real sweeps")
    parser.add_argument("--rig", action="store_true", help="a rig for every verifier")
    parser.add_argument(
        "--realdata", default=os.environ.get("JAXFAULT_REALDATA", str(REALDATA)), help="sweeps"
    )
    parser.add_argument(
        "--plain-malloc",
        action="store_true",
        help="measure without jaxfault.keep_freed_memory (freed memory back to the kernel)",
    )
    args = parser.parse_args(argv)
    if not args.plain_malloc:
        keep_freed_memory()  # as every jaxfault command does

    import jax

    from jaxfault import DEFAULT_MODEL
    from jaxfault.predict import load_predictor

    predictor = load_predictor(args.model or DEFAULT_MODEL)
    print(f"{platform.machine()}, {os.cpu_count()} CPUs, jax {jax.__version__}")
    print(
        "| sweep | points | ring | median ms | p95 ms | "
        + " | ".join(f"{p} ms" for p in PHASES)
        + " |"
    )
    print("| --- | ---: | --- | ---: | ---: |" + " ---: |" * len(PHASES))
    for name, cloud, reference in _sweeps(args):
        options = [("field", cloud.ring)] if cloud.ring is not None else []
        for how, ring in options + [("withheld", None)]:
            rig = None
            if args.rig:
                from jaxfault.rig import Rig

                rig = Rig.learn([reference], predictor.data, drop_ring=ring is None)
            totals, phases = _run(predictor, cloud, ring, args.frames, args.warmup, rig)
            cells = " | ".join(f"{phases[p]:.1f}" for p in PHASES)
            print(
                f"| {name} | {len(cloud.xyz):,} | {how} | {np.median(totals):.1f} | "
                f"{np.percentile(totals, 95):.1f} | {cells} |",
                flush=True,
            )


if __name__ == "__main__":
    main()
