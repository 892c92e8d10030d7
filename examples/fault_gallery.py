"""Before/after bird's-eye views of each synthesised fault on one scan.

    python examples/fault_gallery.py [--scan ../shared/realdata/nuscenes_hdl32e.pcd.bin | --seed 0]
        [--fault-seed 1] [--out out/faults.png]

Four panels: the normal (range-filtered) scan, then channel failure (clusters), global occlusion
and partial occlusion, seen from above in the x-forward, y-left frame (a nuScenes sweep, x right
and y forward, is turned into it), kept points in grey and removed points in red on top, with
the drawn parameters in each title.
"""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from jaxfault import CLASSES  # noqa: E402
from jaxfault.faults import apply_fault  # noqa: E402
from jaxfault.io import infer_format, read_points  # noqa: E402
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
    parser = argparse.ArgumentParser(
        description=__doc__.splitlines()[0], formatter_class=argparse.ArgumentDefaultsHelpFormatter
    )
    parser.add_argument("--scan", help="a point-cloud file; default: a simulated urban sweep")
    parser.add_argument("--seed", type=int, default=0, help="simulator seed without --scan")
    parser.add_argument("--fault-seed", type=int, default=1, help="seed of the fault draws")
    parser.add_argument("--extent", type=float, default=40.0, help="half width of the view, m")
    parser.add_argument("--out", default="out/faults.png", help="figure to write")
    args = parser.parse_args()
    cloud = read_points(args.scan) if args.scan else simulate_scan(args.seed, "urban")
    if args.scan and infer_format(args.scan) == "nuscenes":
        # nuScenes LIDAR_TOP: x right, y forward. Turn into x forward, y left.
        x, y, z = cloud.xyz.T
        cloud = dataclasses.replace(cloud, xyz=np.stack([y, -x, z], axis=1))
    cloud = cloud.select(np.asarray(range_filter(cloud.xyz)))
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    fig, axes = plt.subplots(1, 4, figsize=(24, 6.5), constrained_layout=True)
    for class_id, ax in enumerate(axes):
        faulted, info = apply_fault(class_id, cloud, args.fault_seed)
        gone = cloud.xyz[info.removed]
        ax.scatter(faulted.xyz[:, 0], faulted.xyz[:, 1], s=0.3, c="0.55", label="kept")
        ax.scatter(gone[:, 0], gone[:, 1], s=0.6, c="tab:red", label="removed")  # on top
        ax.set_xlim(-args.extent, args.extent)
        ax.set_ylim(-args.extent, args.extent)
        ax.set_aspect("equal")
        ax.set_xlabel("x forward (m)")
        ax.set_ylabel("y left (m)")
        ax.legend(loc="upper right", markerscale=12, fontsize=8)
        ax.set_title(
            f"{CLASSES[class_id]}: {len(faulted):,} of {len(cloud):,} kept\n"
            f"{_describe(info.params)}",
            fontsize=9,
        )
    fig.savefig(args.out, dpi=100)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
