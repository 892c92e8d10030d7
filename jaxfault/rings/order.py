"""Rings from the point order of an organised cloud (the raw sweep as its driver wrote it):

* :func:`blocks`: a fixed number of points per firing, no-returns kept as points at the
  origin (nuScenes, PCL's organised clouds); a slot's position in its block is its laser.
* :func:`scanlines`: one laser's scan line after another, a new line where the azimuth has
  turned once (KITTI).
* :func:`firings`: the lasers of each firing stored together in a fixed order, no-returns
  dropped (the Velodyne, Hesai, Ouster and RoboSense drivers); consecutive returns step
  through the sensor's firing order, which is learnt from the sweep.

Each takes the sweep's angles and its rings from geometry, and gives None where the order is
not there.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from jaxfault.geometry import spread_sample
from jaxfault.rings.base import MAX_LASERS, RingLayout, Rings, local_gaps
from jaxfault.rings.cones import (
    SweepAngles,
    elevation_offsets,
    fit_confidence,
    medians,
    offset_at,
    with_dead,
)


def _ring_centres(sweep: SweepAngles, ring: np.ndarray, n_rings: int) -> np.ndarray:
    return medians(sweep.elevation[sweep.far], ring[sweep.far], n_rings)


def _ordered_rings(
    sweep: SweepAngles, label: np.ndarray, n_labels: int, source: str, period: int = 0
) -> Rings:
    """Rings from order labels (slot or line ids): ids ranked by their cone's elevation;
    labels without returns (dead lasers) are ranked by the geometry's gaps, else last. With
    a `period` (points per firing block), label ``k`` is slot ``k`` of the block and the
    layout keeps each slot's ring."""
    med = _ring_centres(sweep, label, n_labels)
    alive = ~np.isnan(med)
    rank = np.full(n_labels, -1, np.int64)
    order = np.argsort(np.where(alive, med, np.inf), kind="stable")
    seen = np.sort(med[alive])
    full = with_dead(seen)  # dead lasers leave a wider gap between their neighbours' cones
    rank[order[: len(seen)]] = np.searchsorted(full, seen)
    rank[order[len(seen) :]] = len(full) + np.arange(n_labels - len(seen))
    n_labels = len(full) + n_labels - len(seen)
    ring = rank[label].astype(np.int32)
    centres = np.r_[full, np.full(n_labels - len(full), np.nan)]
    conf = fit_confidence(sweep, ring, centres)
    slot_ring = rank[:period] if period else None
    out_layout = RingLayout(source, centres, period=period, slot_ring=slot_ring)
    return Rings(ring, n_labels, source, conf, None, out_layout)


def repeat_share(sweep: SweepAngles, period: int) -> float:
    """The share of returns whose elevation repeats (within 0.2 degrees) `period` points
    later; 0.0 where too few pairs of returns are `period` apart."""
    ok = sweep.returns & (sweep.h > 1.0)
    both = np.flatnonzero(ok[:-period] & ok[period:])
    if len(both) < 0.3 * sweep.n:
        return 0.0
    both = spread_sample(both)
    return float(
        np.mean(np.abs(sweep.elevation_at(both) - sweep.elevation_at(both + period)) < 0.2)
    )


def blocks(sweep: SweepAngles, geometry: Rings) -> Rings | None:
    """A fixed number of points per firing (no-returns kept): the elevation of a slot repeats
    one block later."""
    if sweep.n_returns == sweep.n:
        return None  # nothing kept for no-returns: blocks cannot be told from firings
    best = None
    for period in range(8, min(MAX_LASERS, sweep.n // 8) + 1):
        if sweep.n % period:
            continue
        share = repeat_share(sweep, period)
        if share > 0.8 and (best is None or share > best[1] + 0.02):
            best = (period, share)
    if best is None:
        return None
    period, share = best
    slot = (np.arange(sweep.n) % period).astype(np.int64)
    found = _ordered_rings(sweep, slot, period, "blocks", period=period)
    # The repeat itself is the evidence (a deskewed cloud bends cones, not the block order).
    return dataclasses.replace(found, confidence=max(found.confidence, share))


def scanlines(sweep: SweepAngles, geometry: Rings) -> Rings | None:
    """One laser's line after another: the azimuth, unwrapped along the points, turns once per
    line."""
    idx = np.flatnonzero(sweep.returns)
    a = sweep.azimuth[idx]
    step = np.diff(a)
    step = (step + np.pi) % (2 * np.pi) - np.pi
    forward = np.count_nonzero(step > 0) > len(step) / 2
    if not forward:
        step = -step
    if np.mean(np.abs(step) < 0.05) < 0.95 or np.mean(step < 0) > 0.05:
        return None  # consecutive returns are not neighbours along one line, turning one way
    turns = float(np.sum(np.maximum(step, 0.0))) / (2 * np.pi)
    lines = int(round(turns))
    if not 4 <= lines <= MAX_LASERS or abs(turns - lines) > 0.3:
        return None
    # A new line starts where the azimuth, measured from just before the first return's and
    # in the direction of the spin, wraps round.
    relative = np.mod((a - a[0]) * (1 if forward else -1) + np.radians(1.0), 2 * np.pi)
    new = np.concatenate([[False], np.diff(relative) < -np.pi])
    line = np.cumsum(new)
    if line[-1] + 1 != lines:
        return None
    label = np.zeros(sweep.n, np.int64)
    label[idx] = line
    # Points between returns (no-returns) take the line of the return before them.
    if len(idx) < sweep.n:
        label = line[np.clip(np.searchsorted(idx, np.arange(sweep.n), side="right") - 1, 0,
                             len(idx) - 1)]  # fmt: skip
    return _ordered_rings(sweep, label, lines, "scanlines")


def firings(sweep: SweepAngles, geometry: Rings) -> Rings | None:
    """The lasers of each firing stored together in a fixed firing order (no-returns dropped):
    the firing order is learnt as the most common successor of each geometric ring among far
    returns; each return then takes the ring of its slot, found between the slots of the
    trusted returns before and after it."""
    n_rings = geometry.n_rings
    if n_rings < 4 or geometry.layout is None:
        return None
    idx = np.flatnonzero(sweep.returns)
    g = geometry.ring[idx].astype(np.int64)
    centres = geometry.layout.centres
    offset = elevation_offsets(sweep)
    corrected = (sweep.elevation - offset_at(sweep, offset))[idx]
    local = local_gaps(centres)
    sure = (np.abs(corrected - centres[g]) <= local[g] / 4.0) & sweep.far[idx]
    # Dual returns: the same laser twice in a row is one slot.
    changes = np.concatenate([[True], g[1:] != g[:-1]])
    s_idx = np.flatnonzero(sure & changes)
    if len(s_idx) < 10 * n_rings:
        return None
    a, b = g[s_idx[:-1]], g[s_idx[1:]]
    adjacent = (s_idx[1:] - s_idx[:-1]) <= 2
    counts = np.zeros((n_rings, n_rings))
    np.add.at(counts, (a[adjacent], b[adjacent]), 1.0)
    successor = counts.argmax(axis=1)
    seen = counts.sum(axis=1)
    strength = counts.max(axis=1) / np.maximum(seen, 1.0)
    alive = seen > 0
    if not alive.any() or np.mean(strength[alive] > 0.5) < 0.9:
        return None  # consecutive returns do not follow one firing order
    # Follow the successor from the busiest ring: a cycle through every live ring once.
    start = int(np.argmax(seen))
    cycle, r = [], start
    for _ in range(n_rings + 1):
        cycle.append(r)
        r = int(successor[r])
        if r == start:
            break
    if r != start or len(set(cycle)) != len(cycle) or len(cycle) < 0.9 * np.count_nonzero(alive):
        return None
    period = len(cycle)
    slot_of = np.full(n_rings, -1, np.int64)
    slot_of[np.array(cycle)] = np.arange(period)
    slot_ring = np.array(cycle, np.int64)
    # Trusted returns fix their slot; a return between two of them takes the slot (between
    # theirs, cyclically) whose cone is nearest to its elevation, where they leave at most two
    # slots between them (further apart, many cones compete and the geometry is as good).
    slot = np.where(sure, slot_of[g], -1)
    known = np.flatnonzero(slot >= 0)
    if len(known) < 3:
        return None

    def between(points, before, after):
        lo, hi = slot[before], slot[after]
        span = (hi - lo) % period  # lo .. hi inclusive: dual returns repeat a slot
        width = 4
        candidates = (lo[:, None] + np.arange(width)[None, :]) % period
        allowed = np.arange(width)[None, :] <= span[:, None]
        dist = np.abs(centres[slot_ring[candidates]] - corrected[points, None])
        choice = candidates[np.arange(len(points)), np.where(allowed, dist, np.inf).argmin(1)]
        return slot_ring[choice], span <= 3

    # The firing order must predict the trusted returns themselves from their neighbours.
    predicted, tight = between(known[1:-1], known[:-2], known[2:])
    if not tight.any() or np.mean(predicted[tight] == g[known[1:-1]][tight]) < 0.99:
        return None
    ring_out = g.copy()
    unsure = np.flatnonzero((slot < 0) & (np.abs(corrected - centres[g]) > local[g] / 3.0))
    if len(unsure):
        at = np.searchsorted(known, unsure)
        before = known[np.clip(at - 1, 0, len(known) - 1)]
        after = known[np.clip(at, 0, len(known) - 1)]
        choice, tight = between(unsure, before, after)
        tight &= (at > 0) & (at < len(known))
        ring_out[unsure[tight]] = choice[tight]
    ring = geometry.ring.copy()
    ring[idx] = ring_out
    conf = fit_confidence(sweep, ring, centres)
    layout = RingLayout(
        "firings", centres, period=period, slot_ring=slot_ring, sector_offsets=offset
    )
    return Rings(ring.astype(np.int32), n_rings, "firings", conf, None, layout)
