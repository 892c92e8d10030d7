"""Fault synthesis speed: scans/s of each generator and of the full per-scan build, per core.

    python benchmarks/faults.py [--scans 20] [--n-input 12000]

Inputs are range-filtered simulated 10 Hz sweeps (urban, highway, rural in turn). Generators are
timed after a warm-up call (jit compilation excluded). "full build" is what one builder worker
does per source scan: simulate, range-filter, make all four examples (normal + three faults,
channel failure by clusters) and sample each to --n-input points; it runs in one process, so it
is the per-core rate. Median over --repeats passes.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import time

import numpy as np

from jaxfault.data import DataConfig, make_examples
from jaxfault.faults import (
    ChannelFailureConfig,
    channel_failure,
    global_occlusion,
    partial_occlusion,
)
from jaxfault.memory import keep_freed_memory
from jaxfault.preprocess import range_filter
from jaxfault.sim import FAMILIES, simulate_scan
from jaxfault.sources import SourceConfig, load_scan


def rate(fn, items, repeats):
    fn(items[0])
    rates = []
    for _ in range(repeats):
        start = time.perf_counter()
        for item in items:
            fn(item)
        rates.append(len(items) / (time.perf_counter() - start))
    return statistics.median(rates)


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scans", type=int, default=20)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--n-input", type=int, default=12_000)
    args = parser.parse_args()
    keep_freed_memory()  # as every jaxfault command does
    clouds = []
    for i in range(args.scans):
        cloud = simulate_scan(i, FAMILIES[i % 3])
        clouds.append(cloud.select(np.asarray(range_filter(cloud.xyz))))
    print(
        f"machine: {platform.machine()}, {os.cpu_count()} CPUs; {args.scans} scans, "
        f"{np.mean([len(c) for c in clouds]):.0f} points in the box on average; "
        f"median of {args.repeats}"
    )
    rings = ChannelFailureConfig(method="rings")
    rows = [
        ("channel_failure (clusters)", lambda c: channel_failure(c, 1)),
        ("channel_failure (rings)", lambda c: channel_failure(c, 1, rings)),
        ("global_occlusion", lambda c: global_occlusion(c, 1)),
        ("partial_occlusion", lambda c: partial_occlusion(c, 1)),
    ]
    print(f"{'stage':>34} {'scans/s':>9}")
    for name, fn in rows:
        print(f"{name:>34} {rate(fn, clouds, args.repeats):>9.1f}")
    config = DataConfig(n_input=args.n_input)
    source = SourceConfig()
    ids = [f"sim/{FAMILIES[i % 3]}/{i:06d}" for i in range(args.scans)]
    full = rate(lambda s: make_examples(s, load_scan(source, s), config), ids, args.repeats)
    print(f"{'full build per core (N=' + str(args.n_input) + ')':>34} {full:>9.2f}")
    print(
        f"7,000 source scans at this rate on {os.cpu_count()} worker(s): "
        f"{7000 / full / (os.cpu_count() or 1) / 60:.1f} min"
    )


if __name__ == "__main__":
    main()
