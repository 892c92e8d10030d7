"""Occupancy realism: the firing-grid statistics of real sweeps beside simulated units'.

    python benchmarks/realism.py [--realdata ../shared/realdata] [--seeds 8]

For every real sweep of ../shared/realdata/ (its returns, as the occupancy grid counts them) and
for simulated sweeps (the clean HDL-32E preset, and domain-randomised units of every preset as
``configs/default.py`` draws them), prints the per-ring sector occupancy (5th percentile and
median over live rings), the runs of missing slots per 1,000 returns and the dead rings between
live ones (``jaxfault.sim.realism.occupancy_statistics``). Simulated rows are medians over
--seeds sweeps.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from jaxfault.config import DataConfig
from jaxfault.grid import returns_mask
from jaxfault.io import is_scan_file, read_points
from jaxfault.memory import keep_freed_memory
from jaxfault.sim import FAMILIES, PRESETS, simulate_scan
from jaxfault.sim.realism import occupancy_statistics
from jaxfault.sources import SourceConfig, load_scan

KEYS = ("occupancy_p5", "occupancy_median", "short_runs", "medium_runs", "long_runs",
        "dead_between")  # fmt: skip


def _stats(cloud) -> dict:
    # What the occupancy grid counts: every return at least grid_min_range out.
    keep = returns_mask(cloud.xyz, DataConfig().grid_min_range)
    return occupancy_statistics(cloud.xyz[keep], None if cloud.ring is None else cloud.ring[keep])


def _row(name: str, stats: list[dict]) -> str:
    cells = [name]
    for key in KEYS:
        values = [s[key] for s in stats if key in s]
        cells.append(f"{np.median(values):.2f}" if values else "-")
    return "| " + " | ".join(cells) + " |"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--realdata", default=str(Path(__file__).parents[2] / "shared/realdata"))
    parser.add_argument("--seeds", type=int, default=8)
    args = parser.parse_args()
    keep_freed_memory()  # as every jaxfault command does
    print("| sweep | occupancy p5 | occupancy median | 1-2 slot runs | 3-8 slot runs | "
          "> 8 slot runs | dead rings between live |")  # fmt: skip
    print("|---|---:|---:|---:|---:|---:|---:|")
    root = Path(args.realdata)
    for path in sorted(p for p in root.iterdir() if is_scan_file(p)):
        print(_row(f"real {path.name}", [_stats(read_points(path))]))
    clean = [_stats(simulate_scan(s, FAMILIES[s % len(FAMILIES)])) for s in range(args.seeds)]
    print(_row("sim HDL-32E preset, clean", clean))
    for name in PRESETS:
        source = SourceConfig(sensors=(name,), randomize=True)
        ids = [f"sim/{FAMILIES[s % len(FAMILIES)]}/{s:06d}" for s in range(args.seeds)]
        print(_row(f"sim {name}, randomised units", [_stats(load_scan(source, i)) for i in ids]))


if __name__ == "__main__":
    main()
