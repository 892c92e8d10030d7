"""Forward latency of every model at batch 1, with parameter counts and FLOPs.

    python benchmarks/models.py [--sizes 12000,2048] [--models hybrid,gcn3d,...] [--repeats 5]

Inputs are the real nuScenes sweep, range-filtered and distance-sampled to N points (tiled
when N exceeds the sweep). Each figure is the median of --repeats jitted forward passes after
compilation (kNN included). FLOPs are XLA's cost analysis of the compiled forward pass (the
KD-tree kNN runs on the host and is not counted). For the hybrid the script also measures the
machine's float32 matmul rate and prints the time the attention FLOPs alone would take at that
rate (2 x 2 x N x M x D per layer: scores and weighted values), the floor to compare with.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from flax import nnx

from jaxfault.io import read_points
from jaxfault.memory import keep_freed_memory
from jaxfault.models import (
    MODELS,
    ModelConfig,
    create_model,
    make_predict,
    param_count,
    split_model,
)
from jaxfault.preprocess import distance_sample, range_filter

REALDATA = Path(__file__).resolve().parents[2] / "shared" / "realdata"


def load_input(n: int):
    path = Path(os.environ.get("JAXFAULT_REALDATA", REALDATA)) / "nuscenes_hdl32e.pcd.bin"
    xyz = read_points(path).xyz
    xyz = xyz[np.asarray(range_filter(xyz))]
    reps = -(-n // len(xyz))
    rng = np.random.default_rng(0)
    xyz = np.concatenate([xyz + rng.normal(0, 0.01, xyz.shape) for _ in range(reps)])
    points, valid = distance_sample(xyz.astype(np.float32), None, n)
    return points[None], valid[None]


def median_time(fn, repeats):
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        jax.block_until_ready(fn())
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def matmul_rate(repeats: int) -> float:
    """float32 FLOP/s of a 2048 x 2048 matmul on this machine."""
    a = jax.random.normal(jax.random.key(0), (2048, 2048))
    f = jax.jit(lambda x: x @ x)
    f(a).block_until_ready()
    return 2 * 2048**3 / median_time(lambda: f(a), repeats)


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", default="12000,2048")
    parser.add_argument("--models", default=",".join(MODELS))
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--token-set", default="all", choices=("all", "pooled"))
    args = parser.parse_args()
    keep_freed_memory()  # as every jaxfault command does
    rate = matmul_rate(args.repeats)
    print(
        f"machine: {platform.machine()}, {os.cpu_count()} CPUs, jax {jax.__version__} "
        f"{jax.default_backend()}; float32 matmul {rate / 1e9:.1f} GFLOP/s; "
        f"median of {args.repeats}"
    )
    print(f"{'model':>10} {'N':>6} {'params':>10} {'GFLOP':>8} {'latency s':>10} {'note':>s}")
    for n in (int(s) for s in args.sizes.split(",")):
        points, valid = load_input(n)
        for name in args.models.split(","):
            config = ModelConfig(name=name, token_set=args.token_set)
            model = create_model(config, rngs=nnx.Rngs(0))
            graphdef, params, rest = split_model(model)
            predict = make_predict(graphdef)
            compiled = predict.lower(params, rest, points, valid).compile()
            cost = compiled.cost_analysis()
            cost = cost[0] if isinstance(cost, list) else cost
            flops = float(cost.get("flops", float("nan"))) if cost else float("nan")
            predict(params, rest, points, valid).block_until_ready()
            t = median_time(
                lambda p=predict, a=params, r=rest, x=points, v=valid: p(a, r, x, v), args.repeats
            )
            note = ""
            if name == "hybrid":
                m = n if config.token_set == "all" else n // config.token_stride
                att = config.num_layers * 4 * n * m * config.dim
                note = (
                    f"attention {att / 1e9:.1f} GFLOP = {att / rate:.3f} s at the matmul "
                    f"rate; latency / that = {t / (att / rate):.2f}"
                )
            print(
                f"{name:>10} {n:>6} {param_count(model):>10,} {flops / 1e9:>8.1f} {t:>10.3f} {note}"
            )
            del compiled
            jnp.zeros(()).block_until_ready()


if __name__ == "__main__":
    main()
