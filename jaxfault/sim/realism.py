"""Statistics of a sweep that a fault detector is sensitive to, for simulated-versus-real checks.

All take a :class:`~jaxfault.io.PointCloud` with a ``ring`` field in the nuScenes convention
(one point per firing, no-returns near the origin) or returns only; a *return* is a point at
least `min_range` from the origin.
"""

from __future__ import annotations

import numpy as np

from jaxfault.io import PointCloud

__all__ = ["RANGE_BINS", "occupancy_statistics", "sweep_statistics"]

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


def occupancy_statistics(xyz, ring=None, sectors: int = 36) -> dict:
    """Firing-grid occupancy statistics of one sweep (returns only, range-filtered), for
    comparing simulated units with real ones.

    Returns a dict of floats:
      ``firings``, ``rings``: the estimated firing grid.
      ``occupancy_p5``, ``occupancy_median``: 5th percentile and median of the per-ring,
        per-sector occupancy (returns / firing slots) over the live rings (those with at
        least 5 % of their slots returned over the turn).
      ``short_runs``, ``medium_runs``, ``long_runs``: runs of 1-2, 3-8 and more than 8 missing
        slots per 1,000 returns.
      ``dead_between``: rings with under 5 % of their slots returned that lie between live
        rings.
    """
    from jaxfault.grid import ring_cells
    from jaxfault.sweep import rings_of

    cells = ring_cells(xyz, rings_of(xyz, ring).ring, sectors)
    if cells.firings == 0:
        return {"firings": 0, "rings": cells.n_rings}
    occupancy = np.minimum(cells.counts / (cells.firings / sectors), 1.0)
    live = occupancy.mean(axis=1) >= 0.05
    returns = max(cells.counts.sum(), 1.0)
    index = np.flatnonzero(live)
    dead = ~live
    between = dead.copy()
    if index.size:
        between[: index[0]] = False
        between[index[-1] + 1 :] = False
    else:
        between[:] = False
    live_cells = occupancy[live].ravel()
    return {
        "firings": cells.firings,
        "rings": cells.n_rings,
        "occupancy_p5": float(np.percentile(live_cells, 5)) if live_cells.size else 0.0,
        "occupancy_median": float(np.median(live_cells)) if live_cells.size else 0.0,
        "short_runs": 1e3 * cells.short_gaps.sum() / returns,
        "medium_runs": 1e3 * cells.medium_gaps.sum() / returns,
        "long_runs": 1e3 * cells.long_gaps.sum() / returns,
        "dead_between": int(between.sum()),
    }
