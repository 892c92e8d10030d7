"""Statistics of a sweep that a fault detector is sensitive to, for simulated-versus-real checks.

All take a :class:`~jaxfault.io.PointCloud` with a ``ring`` field in the nuScenes convention
(one point per firing, no-returns near the origin) or returns only; a *return* is a point at
least `min_range` from the origin.
"""

from __future__ import annotations

import numpy as np

from jaxfault.io import PointCloud

__all__ = ["RANGE_BINS", "sweep_statistics"]

RANGE_BINS = np.arange(0.0, 30.01, 2.5)  # metres, for the histogram of returns within 30 m


def sweep_statistics(cloud: PointCloud, n_rings: int = 32, min_range: float = 1.0) -> dict:
    """Per-sweep statistics.

    Returns a dict of numpy arrays / floats:
      ``returns_per_ring`` (n_rings,): returns of each ring.
      ``no_return_fraction``: 1 - returns / points (meaningful with one point per firing).
      ``returns``: total returns.
      ``ground_radius`` (n_rings,): median horizontal radius of each ring's returns between
        2.5 m and 30 m that lie within 0.4 m of the ring's lowest decile of z (the ground),
        NaN where a ring has fewer than 20 such returns.
      ``elevation_deg`` (n_rings,): median elevation of each ring's returns beyond 15 m, NaN
        where a ring has fewer than 20.
      ``range_histogram`` (len(RANGE_BINS) - 1,): normalised histogram of return ranges < 30 m.
    """
    if cloud.ring is None:
        raise ValueError("sweep statistics need a ring field")
    xyz = cloud.xyz.astype(np.float64)
    rng = np.linalg.norm(xyz, axis=1)
    horizontal = np.hypot(xyz[:, 0], xyz[:, 1])
    elevation = np.degrees(np.arctan2(xyz[:, 2], horizontal))
    ret = rng >= min_range
    ring = cloud.ring
    per_ring = np.bincount(ring[ret], minlength=n_rings)[:n_rings]
    ground = np.full(n_rings, np.nan)
    elev = np.full(n_rings, np.nan)
    for k in range(n_rings):
        sel = ret & (ring == k)
        near = sel & (rng > 2.5) & (horizontal < 30)
        if near.sum() >= 20:
            z = xyz[near, 2]
            flat = z <= np.quantile(z, 0.1) + 0.4
            if flat.sum() >= 20:
                ground[k] = np.median(horizontal[near][flat])
        far = sel & (rng > 15)
        if far.sum() >= 20:
            elev[k] = np.median(elevation[far])
    hist, _ = np.histogram(rng[ret & (rng < 30)], bins=RANGE_BINS)
    return {
        "returns_per_ring": per_ring,
        "no_return_fraction": 1.0 - ret.sum() / max(len(cloud), 1),
        "returns": int(ret.sum()),
        "ground_radius": ground,
        "elevation_deg": elev,
        "range_histogram": hist / max(hist.sum(), 1),
    }
