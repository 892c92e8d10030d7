"""kNN speed: jaxfault.graph.knn against pykdtree on real lidar geometry.

    python benchmarks/knn.py [--repeats 7] [--k 16] [--methods tree,blocked]

Clouds are tiled copies of the real nuScenes HDL-32E sweep (range-filtered, jittered by 1 mm so
that tiles do not coincide) cut to N in {2,048; 12,000; 30,000}, batch 1. Prints the median
time of jitted jaxfault kNN (after compilation), of ``pykdtree.kdtree.KDTree(p).query(p, k + 1)``
measured in the same run, their ratio, and the process's peak RSS after each method. The
``blocked`` method is O(N^2) work; it is skipped above --blocked-max points.
"""

from __future__ import annotations

import argparse
import os
import platform
import resource
import statistics
import time
from pathlib import Path

import jax
import numpy as np
from pykdtree.kdtree import KDTree

from jaxfault.graph import knn
from jaxfault.io import read_points
from jaxfault.memory import keep_freed_memory
from jaxfault.preprocess import range_filter

REALDATA = Path(__file__).resolve().parents[2] / "shared" / "realdata"


def load_cloud(n: int) -> np.ndarray:
    path = Path(os.environ.get("JAXFAULT_REALDATA", REALDATA)) / "nuscenes_hdl32e.pcd.bin"
    cloud = read_points(path)
    base = cloud.xyz[np.asarray(range_filter(cloud.xyz))]
    rng = np.random.default_rng(0)
    tiles = -(-n // len(base))
    tiled = np.concatenate([base + rng.normal(0, 1e-3, base.shape) for _ in range(tiles)])
    return tiled[rng.permutation(len(tiled))[:n]].astype(np.float32)


def median_time(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def peak_rss_mib() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--k", type=int, default=16)
    parser.add_argument("--sizes", default="2048,12000,30000")
    parser.add_argument("--methods", default="tree,blocked")
    parser.add_argument("--blocked-max", type=int, default=12_000)
    args = parser.parse_args()
    keep_freed_memory()  # as every jaxfault command does
    print(
        f"machine: {platform.machine()}, {os.cpu_count()} CPUs, jax {jax.__version__} "
        f"backend {jax.default_backend()}, k={args.k}, median of {args.repeats}"
    )
    print(
        f"{'N':>7} {'method':>8} {'jaxfault s':>11} {'pykdtree s':>11} {'ratio':>6} "
        f"{'peak RSS MiB':>13}"
    )
    for n in (int(s) for s in args.sizes.split(",")):
        points = load_cloud(n)
        kd = median_time(lambda p=points: KDTree(p).query(p, args.k + 1), args.repeats)
        device_points = jax.device_put(points)
        for method in args.methods.split(","):
            if method == "blocked" and n > args.blocked_max:
                continue
            fn = jax.jit(lambda p, m=method: knn(p, args.k, method=m))
            fn(device_points).block_until_ready()
            t = median_time(lambda f=fn, p=device_points: f(p).block_until_ready(), args.repeats)
            print(
                f"{n:>7} {method:>8} {t:>11.4f} {kd:>11.4f} {t / kd:>6.2f} {peak_rss_mib():>13.0f}"
            )


if __name__ == "__main__":
    main()
