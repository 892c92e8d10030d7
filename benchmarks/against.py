"""Normal sweeps against a rig learnt from ANOTHER normal sweep of the same unit: what each mark
of the occupancy stage would flag, and what the shipped model flags.

    python benchmarks/against.py [--model pretrained/default] [--realdata ../shared/realdata]

A single sweep judged against its rig (``check --rig``) takes a fault from the marks of
:func:`jaxfault.rig.against.against_rig` where the model calls it normal. Only marks that a
change of scene between the rig's sweep and this one cannot make may do that. This script
counts, on normal sweeps only, how often each candidate mark fires:

* ``not judged``: sweeps that ``check --rig`` would not judge (no rig learnt from the
  reference, a sweep that does not fit it, rings below the trust rule); no mark is counted
  on them;
* ``dead``: dead rings (a laser dark between live ones), as :func:`against_rig` finds them;
* ``whole``: the whole sweep thinned;
* ``decides``: either of those, the marks that decide a verdict;
* ``sector``: a blocked sector (drawn, decides nothing alone);
* ``sector+model``: a blocked sector where the model's most likely class is partial occlusion,
  below its flag threshold (:func:`jaxfault.rig.against.judge` decides partial occlusion);
* ``band``: two rings or more that lost at least 35 % of their judged returns, in at least
  half of their judged sectors (the rule that is not built);
* ``model``: the shipped model flags the sweep (``c_model >= 0.9``).

The sweeps, each with its ring field and with it withheld (the rig then learnt without it too):
the KITTI pair (each against a rig of the other), the shared VLP-16 recording (its 50 whole
sweeps: 1-49 against 0, 10-49 against 0-9), the OS1-128 recording's three sweeps (the
last two against the first, the first two against the last), simulated drives of ten units and
places (frames 5, 10, ..., 55 against frame 0), simulated units judged in another kind of
place than their rig's (six units; each ordered pair of five kinds of place), and simulated
rigs that hide part of their own view in every sweep (five units, from a VLP-32C to the dense
VLS-128 and RS-Ruby Plus, each with one to three static occlusions, driven through a street and
open country: frames 5, 10, ..., 55 against frame 0).
"""

from __future__ import annotations

import argparse
import dataclasses
import itertools
import os
import platform
import time
from pathlib import Path

import numpy as np

from jaxfault import C_THRESH, CLASSES, flags_fault
from jaxfault.config import VerifierConfig
from jaxfault.io import PointCloud, read_points
from jaxfault.occupancy import judged_cells
from jaxfault.predict import load_predictor
from jaxfault.recordings import pcap_frames
from jaxfault.rig import Rig, RigError
from jaxfault.rig.against import against_rig, judge

MARKS = ("not judged", "dead", "whole", "decides", "sector", "sector+model", "band", "model")
DRIVES = [("hdl32e", "urban", 1), ("hdl32e", "highway", 2), ("hdl32e", "rural", 3),
          ("vlp16", "campus", 4), ("hdl64e", "urban", 5), ("os1_128", "urban", 6),
          ("vlp32c", "highway", 7), ("hdl32e", "indoor", 8), ("os1_64", "rural", 9),
          ("hdl32e", "campus", 10)]  # fmt: skip
PLACES = ("urban", "highway", "rural", "campus", "indoor")
# Rigs that hide part of their own view in every sweep (jaxfault.sources.rig_blocks: a second
# unit, a mast, brackets, the body), driven through two kinds of place each.
RIG_UNITS = (("vlp32c", 21), ("hdl32e", 22), ("os1_64", 23), ("vls128", 24), ("rs_ruby_plus", 25))
PLACE_UNITS = ("hdl32e", "vlp16", "os1_128", "hdl64e", "vlp32c", "os1_64")


def thinned_band(occupancy, baseline, config, drop: float = 0.35) -> bool:
    """Whether two rings or more lost `drop` of their judged returns or more, each losing
    half of that in at least half of its judged sectors (judged in a quarter of them or more)."""
    judged, lost, expected = judged_cells(occupancy, baseline, config)
    n_judged = judged.sum(axis=1)
    ring_lost = lost.sum(axis=1) / np.maximum(expected.sum(axis=1), 1e-9)
    cell_lost = lost >= 0.5 * drop * np.maximum(baseline, 1e-9)
    wide = np.where(n_judged > 0, (cell_lost & judged).sum(axis=1) / np.maximum(n_judged, 1), 0)
    band = (n_judged >= 0.25 * judged.shape[1]) & (ring_lost >= drop) & (wide >= 0.5)
    return int(np.count_nonzero(band)) >= 2


class Tally:
    """Counts of each mark per source of normal sweeps (:attr:`rows`)."""

    def __init__(self, predictor):
        self.predictor, self.config, self.rows = predictor, VerifierConfig(), {}
        self.partial_beside_sector = 0.0  # the model's largest p(partial) where a sector fired

    def count(self, source: str, references, clouds, drop: bool) -> None:
        """Counts the marks on each of `clouds` against a rig learnt from `references`."""
        references = [dataclasses.replace(c, ring=None) if drop else c for c in references]
        key = (source, "withheld" if drop else "field")
        row = self.rows.setdefault(key, dict.fromkeys(("sweeps", *MARKS), 0))
        try:
            rig = Rig.learn(references, self.predictor.data)
        except RigError as exc:
            print(f"  {source}: no rig, {len(clouds)} sweeps not judged ({exc})")
            row["sweeps"] += len(clouds)
            row["not judged"] += len(clouds)
            return
        for cloud in clouds:
            row["sweeps"] += 1
            try:
                sweep = self.predictor.measure(cloud.xyz, None if drop else cloud.ring, rig=rig)
            except RigError as exc:
                print(f"  {source}: a sweep does not fit its rig ({exc})")
                row["not judged"] += 1
                continue
            if not sweep.judged:  # check would say "not judged": no marks, no verdict
                row["not judged"] += 1
                continue
            marks = against_rig(sweep.cells, rig, self.config)
            probs = self.predictor.predict_measured(sweep)
            occupancy = sweep.cells.occupancy(rig.n_rings)
            found = {
                "dead": bool(marks["dead_rings"]),
                "whole": marks["whole_sweep"],
                "decides": marks["fault_class"] is not None,
                "sector": bool(marks["azimuth_deg"]),
                "band": thinned_band(occupancy, rig.baseline, self.config),
                "model": flags_fault(probs, C_THRESH),
            }
            found["sector+model"] = judge(probs, marks, C_THRESH)[1] == "model and rig"
            if marks["azimuth_deg"]:
                partial = float(probs[CLASSES.index("partial_occlusion")])
                self.partial_beside_sector = max(self.partial_beside_sector, partial)
            for mark, fired in found.items():
                row[mark] += int(fired)


def _real(tally: Tally, realdata: Path) -> None:
    kitti = [
        read_points(realdata / "kitti_hdl64e.bin"),
        read_points(realdata / "kitti_hdl64e_2.npz"),
    ]
    vlp = [
        PointCloud(f.xyz, ring=f.ring)
        for f in pcap_frames(str(realdata / "vlp16_veloview.pcap"), sensor="vlp16")
        if f.xyz is not None and f.error is None
    ]
    # The capture ends inside a turn: its last sweep is a few hundred points, not a sweep.
    vlp = [c for c in vlp if len(c) >= 0.5 * np.median([len(v) for v in vlp])]
    os1 = [
        PointCloud(f.xyz, ring=f.ring)
        for f in pcap_frames(str(realdata / "ouster_os1_128.pcap"))
        if f.xyz is not None and f.error is None
    ]
    for drop in (False, True):
        tally.count("KITTI pair", [kitti[1]], [kitti[0]], drop)
        tally.count("KITTI pair", [kitti[0]], [kitti[1]], drop)
        tally.count("VLP-16 pcap, rig of frame 0", vlp[:1], vlp[1:], drop)
        tally.count("VLP-16 pcap, rig of frames 0-9", vlp[:10], vlp[10:], drop)
        tally.count("OS1-128 pcap", os1[:1], os1[1:], drop)
        tally.count("OS1-128 pcap", os1[-1:], os1[:-1], drop)


def _simulated(tally: Tally) -> None:
    from jaxfault.monitor.frames import sim_frames
    from jaxfault.sim import PRESETS, simulate_sequence

    for sensor, place, seed in DRIVES:
        drive = sim_frames(60, seed=seed, scene=place, sensor=sensor, segment=60)
        frames = [PointCloud(f.xyz, ring=f.ring) for f in drive]
        for drop in (False, True):
            tally.count("simulated drives, rig of frame 0", frames[:1], frames[5::5], drop)
        print(f"  drive {sensor} {place}", flush=True)
    for sensor in PLACE_UNITS:
        sweeps = {}
        for k, place in enumerate(PLACES):
            seq = list(simulate_sequence(100 + k, 11, place, sensor=PRESETS[sensor]))
            sweeps[place] = (seq[0].cloud, seq[10].cloud)
        for drop in (False, True):
            for a, b in itertools.permutations(PLACES, 2):
                tally.count(
                    "simulated, rig learnt in another place", [sweeps[a][0]], [sweeps[b][1]], drop
                )
        print(f"  places {sensor}", flush=True)
    from jaxfault.sources import rig_blocks

    for sensor, seed in RIG_UNITS:
        rng = np.random.default_rng(seed)
        unit = dataclasses.replace(
            PRESETS[sensor], blocks=rig_blocks(PRESETS[sensor].elevations_deg, rng)
        )
        for place in ("urban", "rural"):
            frames = [f.cloud for f in simulate_sequence(seed, 56, place, sensor=unit)]
            for drop in (False, True):
                tally.count("simulated rigs hiding their own view, rig of frame 0", frames[:1],
                            frames[5::5], drop)  # fmt: skip
        print(f"  rig {sensor}: {len(unit.blocks)} static occlusion(s)", flush=True)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--model", default="pretrained/default")
    parser.add_argument("--realdata", default="../shared/realdata")
    args = parser.parse_args()
    start = time.monotonic()
    tally = Tally(load_predictor(args.model))
    _real(tally, Path(args.realdata))
    _simulated(tally)
    minutes = (time.monotonic() - start) / 60
    print(f"\n{args.model}: normal sweeps against a rig of another sweep ({platform.machine()}, "
          f"{os.cpu_count()} CPUs; {minutes:.1f} min)\n")  # fmt: skip
    print("| sweeps | ring field | n | " + " | ".join(MARKS) + " |")
    print("|---|---|---:|" + "---:|" * len(MARKS))
    total = dict.fromkeys(("sweeps", *MARKS), 0)
    for (source, field), row in tally.rows.items():
        print(
            f"| {source} | {field} | {row['sweeps']} | "
            + " | ".join(str(row[m]) for m in MARKS)
            + " |"
        )
        for k in total:
            total[k] += row[k]
    print(f"| all | both | {total['sweeps']} | " + " | ".join(str(total[m]) for m in MARKS) + " |")
    print(f"\nthe model's largest p(partial occlusion) on a sweep with a blocked sector: "
          f"{tally.partial_beside_sector:.3f}")  # fmt: skip


if __name__ == "__main__":
    main()
