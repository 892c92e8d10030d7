"""The exported artifact against the host path, on every shared real sweep.

    python benchmarks/artifact.py [--model pretrained/default] [--repeats 7] [--bucket 65536]

For each sweep, with its ring field where it has one (rings recovered on the host where not,
once, outside the timing: both paths take the same rings): the median time of

* ``host``: ``Predictor.predict_sweep(xyz, ring)``, the package's path (NumPy measurement of
  the sweep, jitted network);
* ``artifact``: ``detect.call(xyz, valid, ring)`` of the ``jax.export`` artifact, everything
  traced (the grid in float64), the sweep padded to a multiple of ``--bucket`` points so that
  it compiles once per size (compilation is not timed);

and the largest difference of their probabilities. Prints one Markdown table.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import tempfile
import time
from pathlib import Path

import jax
import numpy as np

from jaxfault.export import export_predictor
from jaxfault.io import is_scan_file, read_points
from jaxfault.memory import keep_freed_memory
from jaxfault.predict import DEFAULT_MODEL, load_predictor
from jaxfault.rings import recover_rings

REALDATA = Path(__file__).resolve().parents[2] / "shared" / "realdata"


def _median_ms(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        jax.block_until_ready(fn())
        times.append((time.perf_counter() - start) * 1e3)
    return statistics.median(times)


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(
        description=__doc__.splitlines()[0], formatter_class=argparse.ArgumentDefaultsHelpFormatter
    )
    parser.add_argument("--model", default=str(DEFAULT_MODEL), help="model folder")
    parser.add_argument("--repeats", type=int, default=7, help="timed runs per sweep and path")
    parser.add_argument("--bucket", type=int, default=65536, help="artifact padding multiple")
    parser.add_argument(
        "--realdata", default=os.environ.get("JAXFAULT_REALDATA", str(REALDATA)), help="sweeps"
    )
    args = parser.parse_args(argv)
    keep_freed_memory()  # as every jaxfault command does
    predictor = load_predictor(args.model)
    with tempfile.TemporaryDirectory() as tmp:
        artifact = export_predictor(predictor, tmp, platforms=("cpu",))
        detect = jax.export.deserialize(artifact.read_bytes())
    machine = platform.processor() or platform.machine()
    print(f"{machine}, {os.cpu_count()} CPUs, jax {jax.__version__}")
    print("| sweep | points | ring | host ms | artifact ms | artifact / host | max abs diff |")
    print("| --- | ---: | --- | ---: | ---: | ---: | ---: |")
    ratios = []
    for path in sorted(p for p in Path(args.realdata).iterdir() if is_scan_file(p)):
        cloud = read_points(path)
        n = len(cloud.xyz)
        ring = recover_rings(cloud.xyz, cloud.ring).ring
        size = -(-n // args.bucket) * args.bucket
        xyz = np.zeros((size, 3), np.float32)
        xyz[:n] = cloud.xyz
        padded_ring = np.zeros(size, np.int32)
        padded_ring[:n] = ring
        valid = np.arange(size) < n

        def host(cloud=cloud, ring=ring):
            return predictor.predict_sweep(cloud.xyz, ring)[0]

        def traced(xyz=xyz, valid=valid, ring=padded_ring):
            return detect.call(xyz, valid, ring)

        reference, outside = host(), np.asarray(traced())  # compile both first
        host_ms = _median_ms(host, args.repeats)
        artifact_ms = _median_ms(traced, args.repeats)
        ratios.append(artifact_ms / host_ms)
        how = "field" if cloud.ring is not None else "recovered"
        diff = float(np.max(np.abs(outside - reference)))
        print(
            f"| {path.name} | {n:,} | {how} | {host_ms:.1f} | {artifact_ms:.1f} | "
            f"{artifact_ms / host_ms:.2f} | {diff:.1e} |"
        )
    print(f"\nmedian artifact / host: {statistics.median(ratios):.2f}")


if __name__ == "__main__":
    main()
