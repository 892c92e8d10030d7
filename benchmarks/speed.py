"""The speed record: the figures a later change must not lose, measured in one run and appended
to ``benchmarks/speed.jsonl``.

    python benchmarks/speed.py [--sweeps 30] [--frames 20] [--no-record]

Run it before each stop, on a quiet machine (not in CI). It measures, in this process:

- the float32 matmul rate of a 2048 x 2048 matmul: the machine's own speed, which on a shared
  host varies by up to 1.7 x from one hour to the next;
- urban 10 Hz HDL-32E sweeps simulated per second, in one process (``benchmarks/sim.py``);
- the gcn3d forward pass at N = 12,000, batch 1 (``benchmarks/models.py``);
- ``jaxfault.graph.knn`` at N = 12,000, k = 16, against pykdtree in the same run
  (``benchmarks/knn.py``);
- ``Verifier.observe``, every stage on, median and 95th percentile, on simulated VLP-16,
  HDL-64E and raw VLS-128 sweeps (19,700 to 230,400 points), with the ring field and withheld
  (``benchmarks/latency.py``).

Each figure is printed beside the last record and their ratio, raw and with both runs scaled to
the same matmul rate; a figure more than 20 % worse after scaling is flagged ``SLOWER``. The
scaling is only a guide (the simulator and the verifier are not matmul-bound): a flag asks for
a rerun side by side with the previous commit, as benchmarks/README.md does.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import statistics
import subprocess
import time
from pathlib import Path

from jaxfault.memory import keep_freed_memory

RECORD = Path(__file__).with_name("speed.jsonl")
SLOWER = 1.2  # a scaled ratio beyond this is flagged
# name -> True where more is better
FIGURES = {
    "matmul_gflops": True,
    "sim_sweeps_per_s": True,
    "gcn3d_s": False,
    "knn_ms": False,
    "knn_ratio": False,
}
OBSERVE_SWEEPS = (("vlp16", False), ("hdl64e", False), ("vls128", True))


def measure(sweeps: int, frames: int, warmup: int) -> dict:
    """Every figure of the record, measured now."""
    import jax
    import numpy as np
    from flax import nnx
    from knn import load_cloud
    from latency import _run
    from models import load_input, matmul_rate, median_time
    from pykdtree.kdtree import KDTree
    from sim import _count

    from jaxfault import DEFAULT_MODEL
    from jaxfault.graph import knn
    from jaxfault.models import ModelConfig, create_model, make_predict, split_model
    from jaxfault.predict import load_predictor
    from jaxfault.sim import PRESETS, simulate_scan

    out = {"matmul_gflops": matmul_rate(7) / 1e9}

    _count((0, "urban", 10.0))  # ray directions and the ego body are cached
    rates = []
    for r in range(3):
        start = time.perf_counter()
        for seed in range(r * sweeps, (r + 1) * sweeps):
            _count((seed, "urban", 10.0))
        rates.append(sweeps / (time.perf_counter() - start))
    out["sim_sweeps_per_s"] = statistics.median(rates)

    points, valid = load_input(12_000)
    graphdef, params, rest = split_model(create_model(ModelConfig(name="gcn3d"), rngs=nnx.Rngs(0)))
    predict = make_predict(graphdef)
    predict(params, rest, points, valid).block_until_ready()
    out["gcn3d_s"] = median_time(lambda: predict(params, rest, points, valid), 5)

    cloud = load_cloud(12_000)
    fn = jax.jit(lambda p: knn(p, 16, method="tree"))
    device_points = jax.device_put(cloud)
    fn(device_points).block_until_ready()
    ours = median_time(lambda: fn(device_points).block_until_ready(), 7)
    theirs = median_time(lambda: KDTree(cloud).query(cloud, 17), 7)
    out["knn_ms"], out["knn_ratio"] = ours * 1e3, ours / theirs

    predictor = load_predictor(DEFAULT_MODEL)
    observe = {}
    for name, raw in OBSERVE_SWEEPS:
        sweep = simulate_scan(0, "urban", sensor=PRESETS[name], returns_only=not raw)
        label = f"{name}{' raw' if raw else ''} ({len(sweep.xyz):,} points)"
        for how, ring in (("field", sweep.ring), ("withheld", None)):
            totals, _ = _run(predictor, sweep, ring, frames, warmup)
            median, p95 = np.median(totals), np.percentile(totals, 95)
            observe[f"{label}, {how}"] = [float(median), float(p95)]
    out["observe_ms"] = observe
    return out


def compare(now: dict, last: dict | None) -> list[str]:
    """Lines of a table: each figure now, in the last record, the raw and the matmul-scaled
    ratio (> 1 = worse), and ``SLOWER`` where the scaled ratio exceeds :data:`SLOWER`."""
    scale = 1.0
    if last and last.get("matmul_gflops") and now.get("matmul_gflops"):
        scale = now["matmul_gflops"] / last["matmul_gflops"]  # > 1: this machine is quicker

    def row(name: str, value: float, before: float | None, more_is_better: bool) -> str:
        if before is None:
            return f"{name:<58} {value:>10.3f}"
        worse = before / value if more_is_better else value / before
        # A quicker machine now flatters every figure: undo that by the matmul rates' ratio.
        scaled = worse if name == "matmul_gflops" else worse * scale
        flag = "SLOWER" if name != "matmul_gflops" and scaled > SLOWER else ""
        return f"{name:<58} {value:>10.3f} {before:>10.3f} {worse:>6.2f} {scaled:>6.2f} {flag}"

    lines = [f"{'figure':<58} {'now':>10} {'last':>10} {'worse':>6} {'scaled':>6}"]
    for name, more_is_better in FIGURES.items():
        lines.append(row(name, now[name], (last or {}).get(name), more_is_better))
    before = (last or {}).get("observe_ms", {})
    for label, (median, p95) in now["observe_ms"].items():
        previous = before.get(label)
        lines.append(row(f"observe median ms: {label}", median, previous and previous[0], False))
        lines.append(row(f"observe p95 ms: {label}", p95, previous and previous[1], False))
    return lines


def _commit() -> str:
    try:
        return subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"],
            capture_output=True,
            text=True,
            check=True,
            cwd=Path(__file__).parent,
        ).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def last_record(path: Path, machine: str) -> dict | None:
    """The newest record of `machine` in `path`, or None."""
    if not path.exists():
        return None
    records = [json.loads(line) for line in path.read_text().splitlines() if line.strip()]
    records = [r for r in records if r.get("machine") == machine]
    return records[-1] if records else None


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(
        description=__doc__.splitlines()[0], formatter_class=argparse.ArgumentDefaultsHelpFormatter
    )
    parser.add_argument("--sweeps", type=int, default=30, help="simulated sweeps per batch")
    parser.add_argument("--frames", type=int, default=20, help="timed frames per sweep")
    parser.add_argument("--warmup", type=int, default=5, help="untimed frames first")
    parser.add_argument("--no-record", action="store_true", help="print, do not append")
    parser.add_argument("--record", default=str(RECORD), help="the record file")
    args = parser.parse_args(argv)
    keep_freed_memory()  # as every jaxfault command does

    import jax

    machine = f"{platform.machine()}, {os.cpu_count()} CPUs, {jax.default_backend()}"
    now = measure(args.sweeps, args.frames, args.warmup)
    last = last_record(Path(args.record), machine)
    print(f"{machine}, jax {jax.__version__}; commit {_commit()}")
    if last:
        print(f"last record: {last['date']}, commit {last['commit']}")
    print("\n".join(compare(now, last)))
    if not args.no_record:
        entry = {
            "date": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
            "commit": _commit(),
            "machine": machine,
            "jax": jax.__version__,
            **now,
        }
        with open(args.record, "a") as f:
            f.write(json.dumps(entry) + "\n")
        print(f"appended to {args.record}")


if __name__ == "__main__":
    main()
