"""Ring recovery on simulated units: every preset, level and in the mounts users have, in file
order and shuffled.

    python benchmarks/rings.py [--scans 2] [--presets hdl32e,vlp16,...]

For each preset and mount, `--scans` urban sweeps are simulated (returns only, in the firing
order a driver gives), their ring field withheld, and :func:`jaxfault.rings.recover_rings`
run on the points as they are and shuffled. Mounts: ``level`` (the driver's sensor frame);
``tilted 2``, ``tilted 15`` and ``tilted 30`` (a unit pitched by that much and rolled by a
third of it, its points in the vehicle frame: every cone tilted); ``upside down`` (rolled 180
degrees, vehicle frame); ``pitching`` (a vehicle pitching by up to 0.6 degree over the turn,
deskewed into one frame). A ring is right when it equals the simulator's, up to one shift of
the ids (or their reversal, for an upside-down unit seen from the vehicle). Prints one table:
the share of returns with the right ring, and the source of the rings.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from jaxfault.memory import keep_freed_memory
from jaxfault.rings import recover_rings, ring_accuracy
from jaxfault.sim import PRESETS, simulate_scan


def _turn(xyz, pitch_deg, roll_deg):
    p, r = np.radians(pitch_deg), np.radians(roll_deg)
    pitch = np.array([[np.cos(p), 0, np.sin(p)], [0, 1, 0], [-np.sin(p), 0, np.cos(p)]])
    roll = np.array([[1, 0, 0], [0, np.cos(r), -np.sin(r)], [0, np.sin(r), np.cos(r)]])
    return xyz @ (pitch @ roll).T


def _pitching(xyz):
    azimuth = np.arctan2(xyz[:, 1], xyz[:, 0])
    pitch = np.radians(0.6 * np.sin(azimuth))
    out = xyz.copy()
    out[:, 0] = np.cos(pitch) * xyz[:, 0] + np.sin(pitch) * xyz[:, 2]
    out[:, 2] = -np.sin(pitch) * xyz[:, 0] + np.cos(pitch) * xyz[:, 2]
    return out


MOUNTS = {
    "level": lambda xyz: xyz,
    "tilted 2": lambda xyz: _turn(xyz, 2.0, 0.7),
    "tilted 15": lambda xyz: _turn(xyz, 15.0, 5.0),
    "tilted 30": lambda xyz: _turn(xyz, 30.0, 10.0),
    "upside down": lambda xyz: _turn(xyz, 0.0, 180.0),
    "pitching": _pitching,
}


def _right(found, true):
    return max(ring_accuracy(found, true), ring_accuracy(-found, true))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scans", type=int, default=2)
    parser.add_argument("--presets", default=",".join(p for p in PRESETS if p != "hdl32e_20hz"))
    args = parser.parse_args()
    keep_freed_memory()  # as every jaxfault command does
    names = args.presets.split(",")
    print(f"# ring recovery on simulated units ({args.scans} urban sweeps each; share of "
          "returns with the right ring: file order / shuffled; source in file order)")  # fmt: skip
    print("| preset | " + " | ".join(MOUNTS) + " |")
    print("|---|" + "---|" * len(MOUNTS))
    totals = {m: [] for m in MOUNTS}
    start = time.perf_counter()
    for name in names:
        cells = []
        for mount, move in MOUNTS.items():
            ordered, shuffled, sources = [], [], set()
            for seed in range(args.scans):
                cloud = simulate_scan(seed, "urban", sensor=PRESETS[name])
                xyz = move(cloud.xyz.astype(np.float64))
                found = recover_rings(xyz)
                ordered.append(_right(found.ring, cloud.ring))
                sources.add(found.source)
                perm = np.random.default_rng(seed).permutation(len(xyz))
                shuffled.append(_right(recover_rings(xyz[perm]).ring, cloud.ring[perm]))
            totals[mount].append((np.mean(ordered), np.mean(shuffled)))
            cells.append(f"{np.mean(ordered):.3f} / {np.mean(shuffled):.3f} "
                         f"({', '.join(sorted(sources))})")  # fmt: skip
        print(f"| {name} | " + " | ".join(cells) + " |", flush=True)
    means = [f"{np.mean([t[0] for t in v]):.3f} / {np.mean([t[1] for t in v]):.3f}"
             for v in totals.values()]  # fmt: skip
    print("| **mean** | " + " | ".join(means) + " |")
    print(f"\n{time.perf_counter() - start:.0f} s")


if __name__ == "__main__":
    main()
