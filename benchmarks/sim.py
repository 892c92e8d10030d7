"""Simulator speed: sweeps per second and points per sweep, per scene family.

    python benchmarks/sim.py [--sweeps 40] [--rate 10] [--workers 1,2]

Each figure is the median over --repeats batches of --sweeps consecutive seeds (scene generation
included); with several workers the sweeps are spread over a process pool, as the dataset
builder does.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import time
from concurrent.futures import ProcessPoolExecutor

from jaxfault.memory import keep_freed_memory
from jaxfault.sim import FAMILIES, sensor_preset, simulate_scan


def _count(args) -> int:
    seed, family, rate = args
    return len(simulate_scan(seed, family, sensor=sensor_preset(rate)))


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sweeps", type=int, default=40)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--rate", type=float, default=10)
    parser.add_argument("--workers", default="1,2")
    parser.add_argument("--families", default=",".join(FAMILIES))
    parser.add_argument(
        "--plain-malloc",
        action="store_true",
        help="measure without jaxfault.keep_freed_memory (freed memory back to the kernel)",
    )
    args = parser.parse_args()
    if not args.plain_malloc:
        keep_freed_memory()  # as every jaxfault command does
    print(
        f"machine: {platform.machine()}, {os.cpu_count()} CPUs; {args.rate:g} Hz sweeps; "
        f"median of {args.repeats} batches of {args.sweeps}"
    )
    print(f"{'family':>8} {'workers':>7} {'sweeps/s':>9} {'points/sweep':>13}")
    for workers in (int(w) for w in args.workers.split(",")):
        init = None if args.plain_malloc else keep_freed_memory  # whatever the start method
        pool = ProcessPoolExecutor(workers, initializer=init) if workers > 1 else None
        for family in args.families.split(","):
            rates, points = [], []
            jobs = [(s, family, args.rate) for s in range(args.sweeps)]
            _count(jobs[0])  # warm caches (ray directions, ego body)
            if pool:
                list(pool.map(_count, jobs[:workers]))
            for r in range(args.repeats):
                batch = [(s + r * args.sweeps, family, args.rate) for s in range(args.sweeps)]
                start = time.perf_counter()
                counts = list(pool.map(_count, batch) if pool else map(_count, batch))
                rates.append(args.sweeps / (time.perf_counter() - start))
                points.extend(counts)
            print(
                f"{family:>8} {workers:>7} {statistics.median(rates):>9.1f} "
                f"{statistics.mean(points):>13.0f}"
            )
        if pool:
            pool.shutdown()


if __name__ == "__main__":
    main()
