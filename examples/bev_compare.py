"""Side-by-side bird's-eye views of a simulated and a real HDL-32E sweep.

    python examples/bev_compare.py [--real ../shared/realdata/nuscenes_hdl32e.pcd.bin]
        [--seed 0] [--scene urban] [--out out/bev_compare.png]

Points are coloured by height; no-returns (within 1 m) are left out. The nuScenes sweep is
rotated into the simulator's frame (x forward, y left) so the two read the same way.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from jaxfault.io import read_points  # noqa: E402
from jaxfault.sim import FAMILIES, HDL32E_20HZ, simulate_scan  # noqa: E402

DEFAULT_REAL = Path(__file__).resolve().parents[2] / "shared" / "realdata"


def main():
    parser = argparse.ArgumentParser(
        description=__doc__.splitlines()[0], formatter_class=argparse.ArgumentDefaultsHelpFormatter
    )
    parser.add_argument(
        "--real",
        default=str(DEFAULT_REAL / "nuscenes_hdl32e.pcd.bin"),
        help="the real sweep (a .pcd.bin is rotated into the simulator's frame)",
    )
    parser.add_argument("--seed", type=int, default=0, help="the simulated scan's seed")
    parser.add_argument(
        "--scene", default="urban", choices=FAMILIES, help="the simulated scene family"
    )
    parser.add_argument("--extent", type=float, default=40.0, help="half width of the view, m")
    parser.add_argument("--out", default="out/bev_compare.png", help="figure to write")
    args = parser.parse_args()

    simulated = simulate_scan(args.seed, args.scene, sensor=HDL32E_20HZ).xyz
    real = read_points(args.real).xyz
    if args.real.endswith(".pcd.bin"):  # nuScenes: x right, y forward -> x forward, y left
        real = np.stack([real[:, 1], -real[:, 0], real[:, 2]], axis=1)

    fig, axes = plt.subplots(1, 2, figsize=(14, 7), constrained_layout=True)
    for ax, xyz, title in (
        (axes[0], simulated, f"simulated ({args.scene}, seed {args.seed})"),
        (axes[1], real, f"real ({Path(args.real).name})"),
    ):
        xyz = xyz[np.linalg.norm(xyz, axis=1) >= 1.0]
        ax.scatter(xyz[:, 0], xyz[:, 1], c=np.clip(xyz[:, 2], -2.5, 3), s=0.2, cmap="viridis")
        ax.set_xlim(-args.extent, args.extent)
        ax.set_ylim(-args.extent, args.extent)
        ax.set_aspect("equal")
        ax.set_title(f"{title}: {len(xyz):,} returns")
        ax.set_xlabel("x forward (m)")
        ax.set_ylabel("y left (m)")
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=110)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
