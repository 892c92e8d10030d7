"""The shipped model on simulated sweeps of every sensor preset, trained on or not.

    python benchmarks/presets.py [--model pretrained/default] [--presets hdl32e,...]
        [--families highway,urban,rural,campus,indoor] [--seeds 1] [--draws 1]

For every preset of :data:`jaxfault.sim.PRESETS` (the catalogue's units as the simulator has
them) and every scene family, `--seeds` normal sweeps (scene seeds from 90,000 on; the default
dataset's scans are scenes 0-599), each judged as it is and with `--draws`
keyed draws of each fault variant (:func:`jaxfault.realcheck.check_sweeps`, as
``benchmarks/real.py`` judges real sweeps): with the ring field, and without it, the sweep and
each faulted copy numbered afresh (as ``check --drop-ring``). Per preset it prints the normal
sweeps called normal (``c_model`` below the threshold), the faulted examples named right (the
model's most likely class, as ``benchmarks/real.py`` counts them), the examples not judged (a
miss), the largest normal ``c_model`` and the families of the normal sweeps called faulty; the
presets the model was trained on (its config's ``data.source.sensors``) are marked.

Simulated figures say nothing about use on their own (real sweeps decide,
``benchmarks/real.py``); this table says which units and which kinds of place the model has
not learnt, so that a real sweep's miss can be told from the unit's or the scene's.
"""

from __future__ import annotations

import argparse
import os
import platform
import time

import numpy as np

from jaxfault.memory import keep_freed_memory

FIRST_SEED = 90_000


def _judge(predictor, clouds: dict, args, afresh: bool):
    from jaxfault.realcheck import check_sweeps

    frame = (lambda xyz: np.asarray(xyz, np.float32)) if afresh else None
    return check_sweeps(predictor, clouds, draws=args.draws, frame=frame)


def _row(results, c_thresh: float) -> tuple:
    normal = [r for r in results if r.variant == "normal"]
    faults = [r for r in results if r.variant != "normal"]
    normal_ok = sum(r.verdict(c_thresh) == "normal" for r in normal)
    named = sum(r.predicted == r.label for r in faults)
    unjudged = sum(r.predicted < 0 for r in results)
    worst = max((r.c_model for r in normal if np.isfinite(r.c_model)), default=float("nan"))
    failing = sorted({r.sweep.split("/")[1] for r in normal if r.verdict(c_thresh) != "normal"})
    return normal_ok, len(normal), named, len(faults), unjudged, worst, failing


def main() -> None:
    from jaxfault import C_THRESH
    from jaxfault.predict import load_predictor
    from jaxfault.sim import FAMILIES, PRESETS, simulate_scan

    parser = argparse.ArgumentParser(
        description=__doc__.splitlines()[0], formatter_class=argparse.ArgumentDefaultsHelpFormatter
    )
    parser.add_argument("--model", default="pretrained/default", help="the model folder")
    parser.add_argument("--presets", default=",".join(PRESETS), help="comma-separated presets")
    parser.add_argument("--families", default=",".join(FAMILIES), help="scene families")
    parser.add_argument("--seeds", type=int, default=1, help="normal sweeps per family")
    parser.add_argument("--draws", type=int, default=1, help="draws of each fault variant")
    parser.add_argument("--c-thresh", type=float, default=C_THRESH)
    args = parser.parse_args()
    keep_freed_memory()  # as every jaxfault command does
    presets = args.presets.split(",")
    unknown = sorted(set(presets) - set(PRESETS))
    if unknown:
        parser.error(f"unknown presets {unknown}; known: {', '.join(PRESETS)}")
    families = args.families.split(",")
    if set(families) - set(FAMILIES):
        parser.error(f"unknown families {sorted(set(families) - set(FAMILIES))}")
    predictor = load_predictor(args.model)
    source = predictor.config.data.source
    trained_on = set(source.sensors) if source.kind == "sim" else set()
    print(f"# {args.model} on simulated presets ({platform.machine()}, {os.cpu_count()} CPUs; "
          f"{args.seeds} sweep(s) per family of {', '.join(families)}; {args.draws} draw(s) "
          f"per fault variant; scene seeds from {FIRST_SEED})")  # fmt: skip
    head = "| preset | trained | ring | normal | faults named | not judged | max normal c_model "
    print(head + "| normal sweeps called faulty |")
    print("|---|---|---|---:|---:|---:|---:|---|")
    start = time.perf_counter()
    totals = {False: np.zeros(5), True: np.zeros(5)}
    for name in presets:
        clouds = {}
        for f, family in enumerate(families):
            for s in range(args.seeds):
                seed = FIRST_SEED + 100 * f + s
                clouds[f"{name}/{family}/{seed}"] = simulate_scan(
                    seed, family, sensor=PRESETS[name]
                )
        for afresh in (False, True):
            ok, n, named, n_faults, unjudged, worst, failing = _row(
                _judge(predictor, clouds, args, afresh), args.c_thresh
            )
            totals[afresh] += (ok, n, named, n_faults, unjudged)
            trained = "yes" if name in trained_on else ""
            print(f"| {name} | {trained} | {'afresh' if afresh else 'field'} | {ok} of {n} | "
                  f"{named} of {n_faults} | {unjudged} | {worst:.3g} | "
                  f"{', '.join(failing)} |", flush=True)  # fmt: skip
    for afresh, (ok, n, named, n_faults, unjudged) in totals.items():
        print(f"\n{'numbered afresh' if afresh else 'ring field'}: normal {ok:.0f} of {n:.0f} "
              f"({ok / max(n, 1):.3f}), faults named {named:.0f} of {n_faults:.0f} "
              f"({named / max(n_faults, 1):.3f}), not judged {unjudged:.0f}")  # fmt: skip
    print(f"\n{time.perf_counter() - start:.0f} s")


if __name__ == "__main__":
    main()
