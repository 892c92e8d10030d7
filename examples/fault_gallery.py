"""Before/after bird's-eye views of each synthesised fault on one scan.

    python examples/fault_gallery.py [--scan ../shared/realdata/nuscenes_hdl32e.pcd.bin | --seed 0]
        [--fault-seed 1] [--out faults.png]

Four panels: the normal (range-filtered) scan, then channel failure (clusters), global occlusion
and partial occlusion, removed points drawn in red under the kept ones, with the drawn
parameters in each title.
"""

from __future__ import annotations

import argparse

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from jaxfault import CLASSES  # noqa: E402
from jaxfault.faults import apply_fault  # noqa: E402
from jaxfault.io import read_points  # noqa: E402
from jaxfault.preprocess import range_filter  # noqa: E402
from jaxfault.sim import simulate_scan  # noqa: E402


def _describe(params: dict) -> str:
    short = {k: v for k, v in params.items() if not isinstance(v, list)}
    return ", ".join(
        f"{k}={v:.2f}" if isinstance(v, float) else f"{k}={v}"
        for k, v in sorted(short.items())
        if k != "cluster_seed"
    )


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scan", help="a point-cloud file; default: a simulated urban sweep")
    parser.add_argument("--seed", type=int, default=0, help="simulator seed without --scan")
    parser.add_argument("--fault-seed", type=int, default=1)
    parser.add_argument("--extent", type=float, default=40.0)
    parser.add_argument("--out", default="faults.png")
    args = parser.parse_args()
    cloud = read_points(args.scan) if args.scan else simulate_scan(args.seed, "urban")
    cloud = cloud.select(np.asarray(range_filter(cloud.xyz)))
    fig, axes = plt.subplots(1, 4, figsize=(24, 6.5), constrained_layout=True)
    for class_id, ax in enumerate(axes):
        faulted, info = apply_fault(class_id, cloud, args.fault_seed)
        gone = cloud.xyz[info.removed]
        ax.scatter(gone[:, 0], gone[:, 1], s=0.2, c="tab:red")
        ax.scatter(faulted.xyz[:, 0], faulted.xyz[:, 1], s=0.2, c="tab:blue")
        ax.set_xlim(-args.extent, args.extent)
        ax.set_ylim(-args.extent, args.extent)
        ax.set_aspect("equal")
        ax.set_title(
            f"{CLASSES[class_id]}: {len(faulted):,} of {len(cloud):,} kept\n"
            f"{_describe(info.params)}",
            fontsize=9,
        )
    fig.savefig(args.out, dpi=100)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
