"""The fleet audit's speed: frames per second per worker, one worker against two on both
engines, Ray's overhead, and what a fleet's 2,000 hours would cost.

    python benchmarks/audit.py [--recordings 8] [--frames 40] [--repeats 3]
        [--model pretrained/default] [--pcap ../shared/realdata/vlp16_veloview.pcap]
        [--drives DIR]

Every figure is measured through the user's door: ``python -m jaxfault.audit`` in a fresh
process (``--no-report --no-progress``), as a user runs it, and read from its
``summary.json``:

* **wall**: the command from start to end (Python and JAX start-up, the model loaded and
  compiled in each worker, Ray's start where it is used);
* **span**: from the first recording's start to the last one's end, in the workers' own clocks
  (start-up excluded, everything between recordings included: Ray's scheduling, the parts
  coming back); the throughput is the batch's frames over its span;
* **steady**: the same without each worker's first recording (whose first frames compile
  what the model's warm-up does not);
* **per worker**: frames over the time a worker spent in each recording (``elapsed_s``),
  summed: a worker's own rate.

The batch: `recordings` simulated drives of `frames` sweeps each (HDL-32E, urban scenes,
seeds 1, 2, ...; written once as folders of ``.npz`` sweeps, under `drives` if given, so the
simulator is not timed). Configurations: local and Ray, one worker and two, each held to one
core's threads (``--one-core``: XLA without its Eigen pool and one intra-op thread, one
OpenMP / OpenBLAS / MKL thread), and one local worker with all threads. Then the shared
VLP-16 capture (``--sensor vlp16``), one worker with all threads and one held to one core.
Each configuration runs `repeats` times; medians are printed. Targets (issue 34): two Ray
workers at least 1.6x one; Ray's per-frame time at most 10 % above local's, one worker each.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
FLEET_HOURS = 2_000
FLEET_HZ = 10.0


def write_drives(root: Path, recordings: int, frames: int) -> list[str]:
    """`recordings` simulated drives of `frames` sweeps as folders of .npz sweeps (made once:
    a folder already complete is kept)."""
    from jaxfault.io import PointCloud, write_points
    from jaxfault.monitor.frames import sim_frames

    folders = []
    for seed in range(1, recordings + 1):
        folder = root / f"drive_{seed:02d}_{frames}"
        if len(list(folder.glob("*.npz"))) != frames:
            folder.mkdir(parents=True, exist_ok=True)
            for frame in sim_frames(frames, seed=seed):
                cloud = PointCloud(frame.xyz, ring=frame.ring)
                write_points(folder / f"{frame.index:04d}.npz", cloud)
        folders.append(str(folder))
    return folders


def audit(logs, *, engine, workers, one_core, model, sensor=None) -> dict:
    """One audit in a fresh process: its wall time, span, frames and per-worker rate."""
    with tempfile.TemporaryDirectory(prefix="jaxfault-audit-bench-") as out:
        command = [sys.executable, "-m", "jaxfault.audit", *logs, "--out", out,
                   "--engine", engine, "--workers", str(workers), "--model", model,
                   "--no-report", "--no-progress"]  # fmt: skip
        command += ["--one-core"] if one_core else []
        command += ["--sensor", sensor] if sensor else []
        start = time.perf_counter()
        done = subprocess.run(command, cwd=REPO, capture_output=True, text=True)
        wall = time.perf_counter() - start
        if done.returncode != 0:
            raise RuntimeError(f"{' '.join(command)} failed:\n{done.stderr[-3000:]}")
        summary = json.loads((Path(out) / "summary.json").read_text())
    rows = summary["recordings"]
    frames = sum(r["frames"] for r in rows)
    span = max(r["finished_at"] for r in rows) - min(r["started_at"] for r in rows)
    busy = sum(r["elapsed_s"] for r in rows)
    # Steady: without each worker's first recording (its first frames compile what the
    # model's warm-up does not: the sampling, the cells), over the span of the rest.
    firsts = {}
    for row in sorted(rows, key=lambda r: r["started_at"]):
        firsts.setdefault(row["worker"], row["recording"])
    rest = [r for r in rows if r["recording"] not in firsts.values()] or rows
    steady = sum(r["frames"] for r in rest) / (
        max(r["finished_at"] for r in rest) - min(r["started_at"] for r in rest)
    )
    return {"wall": wall, "span": span, "frames": frames, "per_worker": frames / busy,
            "steady": steady}  # fmt: skip


def measure(name, logs, repeats, **options) -> dict:
    """`repeats` audits of one configuration: the medians, printed as a line (None, with the
    reason, when a run failed: say, a Ray node that timed out starting on a loaded machine)."""
    try:
        runs = [audit(logs, **options) for _ in range(repeats)]
    except RuntimeError as exc:
        print(f"{name:<34} failed: {str(exc).strip().splitlines()[-1][:200]}", flush=True)
        return None
    median = {key: statistics.median(r[key] for r in runs) for key in runs[0]}
    median["throughput"] = statistics.median(r["frames"] / r["span"] for r in runs)
    median["ms_per_frame"] = statistics.median(1e3 * r["span"] / r["frames"] for r in runs)
    spread = [round(r["frames"] / r["span"], 2) for r in runs]
    print(
        f"{name:<34} {median['frames']:>6.0f} {median['wall']:>8.1f} {median['span']:>8.1f} "
        f"{median['throughput']:>10.2f} {median['steady']:>8.2f} {median['per_worker']:>10.2f}"
        f"   {spread} (load {os.getloadavg()[0]:.1f})",
        flush=True,
    )
    return median


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--recordings", type=int, default=8)
    parser.add_argument("--frames", type=int, default=40, help="sweeps per simulated drive")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--model", default=str(REPO / "pretrained" / "default"))
    parser.add_argument("--pcap", default=str(REPO.parent / "shared/realdata/vlp16_veloview.pcap"))
    parser.add_argument("--drives", help="folder for the simulated drives (kept for reruns)")
    parser.add_argument("--engines", default="local,ray")
    args = parser.parse_args(argv)
    try:
        import ray

        ray_version = ray.__version__
    except ImportError:
        ray_version = None
    engines = [e for e in args.engines.split(",") if e != "ray" or ray_version]
    print(f"machine: {platform.machine()}, {os.cpu_count()} CPUs, Python "
          f"{platform.python_version()}, Ray {ray_version or 'not installed'}; load average "
          f"{os.getloadavg()[0]:.2f} at the start")  # fmt: skip
    with tempfile.TemporaryDirectory(prefix="jaxfault-drives-") as scratch:
        root = Path(args.drives or scratch)
        start = time.perf_counter()
        logs = write_drives(root, args.recordings, args.frames)
        print(f"batch: {args.recordings} simulated HDL-32E drives x {args.frames} sweeps "
              f"(written in {time.perf_counter() - start:.0f} s); model {args.model}; medians of "
              f"{args.repeats} runs\n")  # fmt: skip
        head = f"{'configuration':<34} {'frames':>6} {'wall s':>8} {'span s':>8} {'frames/s':>10}"
        print(f"{head} {'steady':>8} {'per worker':>10}   frames/s of each run")
        results = {}
        common = {"model": args.model}
        results["local1_all"] = measure(
            "local, 1 worker, all threads", logs, args.repeats, engine="local", workers=1,
            one_core=False, **common,
        )  # fmt: skip
        for engine in engines:
            for workers in (1, 2):
                results[f"{engine}{workers}"] = measure(
                    f"{engine}, {workers} worker{'s' * (workers > 1)}, one core each", logs,
                    args.repeats, engine=engine, workers=workers, one_core=True, **common,
                )  # fmt: skip
        pcap = {}
        if Path(args.pcap).is_file():
            print(f"\nthe shared VLP-16 capture ({Path(args.pcap).name}, --sensor vlp16):")
            for one_core in (False, True):
                pcap[one_core] = measure(
                    f"local, 1 worker, {'one core' if one_core else 'all threads'}", [args.pcap],
                    args.repeats, engine="local", workers=1, one_core=one_core,
                    sensor="vlp16", **common,
                )  # fmt: skip
        else:
            print(f"\n{args.pcap} not found: the capture is not measured")

    print()
    results = {k: v for k, v in results.items() if v is not None}
    pcap = {k: v for k, v in pcap.items() if v is not None}
    for engine in engines:
        if f"{engine}1" not in results or f"{engine}2" not in results:
            continue
        one, two = results[f"{engine}1"], results[f"{engine}2"]
        print(f"{engine}: two workers run {two['throughput'] / one['throughput']:.2f}x one "
              f"over the span ({two['steady'] / one['steady']:.2f}x steady, without each "
              f"worker's first recording; {one['wall'] / two['wall']:.2f}x in wall time, "
              "start-up included)")  # fmt: skip
    if "ray1" in results and "local1" in results:
        overhead = results["ray1"]["ms_per_frame"] / results["local1"]["ms_per_frame"] - 1
        print(f"Ray's per-frame time against local, one worker each held to one core: "
              f"{100 * overhead:+.1f} % ({results['ray1']['ms_per_frame']:.1f} against "
              f"{results['local1']['ms_per_frame']:.1f} ms a frame)")  # fmt: skip
    one_core = results["local1"]["per_worker"]
    print(f"simulated HDL-32E drives, per worker: {one_core:.2f} frames/s held to one core, "
          f"{results['local1_all']['per_worker']:.2f} frames/s with all threads")  # fmt: skip
    if len(pcap) == 2:
        print(f"the VLP-16 capture, per worker: {pcap[True]['per_worker']:.2f} frames/s held to "
              f"one core, {pcap[False]['per_worker']:.2f} frames/s with all threads")  # fmt: skip

    frames = FLEET_HOURS * 3600 * FLEET_HZ
    best = "ray2" if "ray2" in results else "local2"
    if best not in results or "local1" not in results:
        return
    machine_rate = results[best]["throughput"]
    print(f"\n{FLEET_HOURS:,} hours at {FLEET_HZ:g} Hz = {frames:,.0f} frames; one worker held "
          f"to one core does {one_core:.2f} frames/s: {frames / one_core / 3600:,.0f} "
          "core-hours")  # fmt: skip
    print(f"on machines like this one ({os.cpu_count()} cores, two one-core workers: "
          f"{machine_rate:.2f} frames/s, {best}):")  # fmt: skip
    for machines in (1, 10, 100, 1000):
        hours = frames / (machine_rate * machines) / 3600
        print(f"  {machines:>5} machine{'s' * (machines > 1)}: {hours:>10,.1f} h"
              f" ({hours / 24:,.1f} days)")  # fmt: skip


if __name__ == "__main__":
    main()
