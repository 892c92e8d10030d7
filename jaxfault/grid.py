"""Firing-grid occupancy: which of the sensor's firing slots came back, per ring and sector.

A spinning lidar fires every laser at a fixed azimuth step; a fault shows as slots that should
hold a return and do not. Counting points cannot tell "fewer returns than this sensor gives"
from "a sensor that gives fewer returns" (16 beams against 128, 20 Hz against 10 Hz); counting
*slots* can. This module is the one definition of that grid in the package:

* ring ids come in: the one boundary that finds them (the ring field, a rig's layout, the
  point order, a catalogue table or geometry) is :func:`jaxfault.sweep.rings_of`;
* :func:`firing_step`: the sweep's own azimuth step, the mode of the azimuth gaps between
  consecutive returns of each ring (robust to missing returns: a single-slot gap stays the
  most common one until more than half the slots are empty);
* :func:`occupancy_grid`: per ring group and azimuth sector, the share of slots with a return,
  the share of the group's rings that are dead there, and the rate of short (1-2 slot) and
  medium (3-8 slot) gaps per return, as a fixed-shape ``(G, S, 4)`` array whatever the sensor.

All of it is host NumPy (the grid needs a sort per ring and a histogram mode, nothing a
network should learn); the same function serves the dataset builder, the predictor and the
stream.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from jaxfault.config import GridConfig
from jaxfault.geometry import SHARE_SAMPLE, STRIDES, ranges, spread_sample
from jaxfault.geometry import azimuth as azimuth_of
from jaxfault.rings import label_order

__all__ = [
    "CHANNELS",
    "GridConfig",
    "firing_step",
    "grid_features",
    "grid_from_cells",
    "returns_mask",
    "returns_per_firing",
    "occupancy_grid",
    "ring_cells",
    "RingCells",
]

CHANNELS = ("occupancy", "dead", "short_gaps", "medium_gaps")


def firing_step(azimuth: np.ndarray, ring: np.ndarray) -> float:
    """The sweep's azimuth firing step in radians (2 pi / firings per turn), or 0.0 when no
    ring holds enough returns to tell.

    Args:
      azimuth: (N,) radians; ring: (N,) int ring ids.
    """
    a, r = _by_ring(azimuth, ring)
    return _sorted_step(np.diff(a), r[1:] == r[:-1])


def _by_ring(azimuth: np.ndarray, ring: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Azimuth and ring sorted by ring, then azimuth: the stable order of a combined key
    (azimuths lie in [0, 2 pi) < 8, so equal keys share a ring). Found in two stable passes
    with the same result: a radix sort of the rings, then a sort of the key, which then meets
    each ring's returns as the few ascending runs of a turn (timsort merges runs: at 170,000
    returns, 2.5 ms against 11 for one sort)."""
    key = ring.astype(np.float64) * 8.0 + azimuth
    by_ring = label_order(ring)
    order = by_ring[np.argsort(key[by_ring], kind="stable")]
    return azimuth[order], ring[order]


def _sorted_step(diff: np.ndarray, same: np.ndarray) -> float:
    """The firing step from the consecutive azimuth differences `diff` of returns sorted by
    ring, then azimuth, and whether each pair shares a ring (`same`)."""
    gaps = diff[same]
    gaps = gaps[(gaps > 2 * np.pi / 40000) & (gaps < 2 * np.pi / 50)]
    if len(gaps) < 50:
        return 0.0
    gaps = spread_sample(gaps)  # the mode and median of a spread sample
    # Mode on a log scale (0.5 % bins), then the median of the gaps within 3 % of it.
    log_gaps = np.log(gaps)
    counts, edges = np.histogram(log_gaps, bins=int((log_gaps.max() - log_gaps.min()) / 0.005) + 1)
    centre = np.exp((edges[counts.argmax()] + edges[counts.argmax() + 1]) / 2.0)
    near = gaps[np.abs(gaps / centre - 1.0) < 0.03]
    return float(np.median(near)) if len(near) else float(centre)


@dataclasses.dataclass(frozen=True)
class Grid:
    """An occupancy grid and what it was measured against.

    Attributes:
      features: float32 (G, S, 4), channels :data:`CHANNELS`.
      firings: estimated firings per turn (0 when unknown).
      n_rings: rings found.
    """

    features: np.ndarray
    firings: int
    n_rings: int


def occupancy_grid(xyz: np.ndarray, ring: np.ndarray, config: GridConfig = GridConfig()) -> Grid:
    """The firing-grid occupancy of one sweep (returns only, already range-filtered).

    Args:
      xyz: (N, 3) returns in the sensor frame, metres.
      ring: (N,) each return's ring id (:func:`jaxfault.sweep.rings_of` finds them).
      config: grid shape.

    Returns:
      A :class:`Grid`; an empty or unmeasurable sweep gives an all-zero grid (no slot came
      back), ``firings`` 0.
    """
    return grid_from_cells(ring_cells(xyz, ring, config.sectors), config)


def grid_from_cells(cells: RingCells, config: GridConfig = GridConfig()) -> Grid:
    """:func:`occupancy_grid` from a sweep's :class:`RingCells` (measured once, shared by the
    model's input and the verifier's occupancy stage)."""
    g, s = config.ring_groups, config.sectors
    features = np.zeros((g, s, len(CHANNELS)), np.float32)
    if cells.counts.shape[1:] != (s,) and cells.n_rings:
        raise ValueError(f"cells have {cells.counts.shape[1]} sectors, the grid {s}")
    if cells.firings == 0:
        return Grid(features, 0, cells.n_rings)
    per_cell = cells.firings / s  # expected slots of one ring in one sector
    occupancy = np.minimum(cells.counts / per_cell, 1.0)
    # Gaps per return, not per slot: random thinning leaves about p_remove short gaps per
    # return wherever there are returns, while a sensor's normal no-returns (sky, range) come
    # in long runs. Per return, the rate does not depend on how much of the sweep is empty.
    returned = np.maximum(cells.counts, 1.0)
    n_rings = cells.n_rings
    group = (np.arange(n_rings) * g) // n_rings
    members = np.bincount(group, minlength=g).astype(np.float64)
    per_ring_channels = (
        occupancy,
        occupancy < 0.25,
        cells.short_gaps / returned,
        cells.medium_gaps / returned,
    )
    for channel, per_ring in enumerate(per_ring_channels):
        summed = np.zeros((g, s))
        np.add.at(summed, group, per_ring.astype(np.float64))
        features[..., channel] = summed / np.maximum(members, 1.0)[:, None]
    return Grid(features, cells.firings, n_rings)


@dataclasses.dataclass(frozen=True)
class RingCells:
    """Per ring and azimuth sector: returns and gap runs, and the firing grid they are
    measured on.

    Attributes:
      counts, short_gaps, medium_gaps, long_gaps: float (R, S): firings that returned (the
        cell's returns over the sweep's returns per firing), and runs of 1-2, 3-8 and more
        than 8 missing slots starting in the cell.
      firings: estimated firings per turn (0 when unknown); n_rings: R.
      returns_per_firing: the sweep's return mode, as :func:`returns_per_firing` estimates it
        (1 single return, 2 dual return).
    """

    counts: np.ndarray
    short_gaps: np.ndarray
    medium_gaps: np.ndarray
    long_gaps: np.ndarray
    firings: int
    n_rings: int
    returns_per_firing: int = 1

    def occupancy(self, n_rings: int | None = None) -> np.ndarray:
        """float64 (n_rings, S): the share of each cell's firing slots that returned, at most
        1 (rings beyond the sweep's own, up to `n_rings`, and a sweep whose firing step is
        unknown: 0). `n_rings` defaults to the sweep's ring count; fewer than the sweep's
        rings is a ValueError."""
        n_rings = self.n_rings if n_rings is None else n_rings
        if len(self.counts) > n_rings:
            raise ValueError(f"the cells hold {len(self.counts)} rings, more than {n_rings}")
        sectors = self.counts.shape[1] if self.counts.ndim == 2 else 0
        out = np.zeros((n_rings, sectors))
        if self.firings == 0:
            return out
        out[: len(self.counts)] = self.counts
        return np.minimum(out / (self.firings / sectors), 1.0)


def ring_cells(xyz, ring, sectors: int = 36) -> RingCells:
    """Returns and gap runs per ring and sector of one sweep (returns only; `ring` (N,) each
    return's ring id, as :func:`jaxfault.sweep.rings_of` finds them)."""
    xyz = np.asarray(xyz, np.float64).reshape(-1, 3)
    rings, n_rings = _ring_ids(ring, len(xyz))
    empty = np.zeros((n_rings, sectors))
    if n_rings == 0:
        return RingCells(empty, empty, empty, empty, 0, 0)
    azimuth = azimuth_of(xyz)
    a, r = _by_ring(azimuth, rings)
    gap, same = np.diff(a), r[1:] == r[:-1]  # shared by the step, the return mode, the gaps
    step = _sorted_step(gap, same)
    if step <= 0:
        return RingCells(empty, empty, empty, empty, 0, n_rings)
    sector = np.minimum((azimuth / (2 * np.pi) * sectors).astype(np.int64), sectors - 1)
    per_firing = _returns_per_firing(gap, same, step)
    counts = _per_cell(rings, sector, n_rings, sectors) / per_firing
    gaps = _gap_counts(a, r, gap, same, n_rings, step, sectors)
    return RingCells(counts, *gaps, int(round(2 * np.pi / step)), n_rings, per_firing)


def _ring_ids(ring, n: int) -> tuple[np.ndarray, int]:
    if ring is None:
        raise ValueError("ring ids are needed: find them with jaxfault.sweep.rings_of(xyz, ring)")
    ring = np.asarray(ring)
    if ring.shape != (n,) or not (n == 0 or np.issubdtype(ring.dtype, np.integer)):
        raise ValueError(
            f"ring must be ({n},) integers like the sweep, got {ring.dtype} {ring.shape}"
        )
    ring = ring.astype(np.int32)
    return ring, int(ring.max()) + 1 if n else 0


_MAX_RETURNS = 3  # triple-return units exist; more is not a return mode
_SAME_FIRING = 0.02  # returns of one ring closer than this many steps: one firing
_MODE_SHARE = 0.2  # share of firings that must hold k returns for a k-return mode


def returns_per_firing(xyz, ring) -> int:
    """The sweep's return mode: 1 for a single-return sensor, 2 for dual return (strongest and
    last, both reported for every firing), 3 for triple; 1 when it cannot be told.

    A dual-return unit reports two returns per firing, the same point twice where one surface
    took the whole beam. Removing a third of its returns at random (a dirty window) then
    empties only a ninth of its firings: judged per firing, the thinning is hidden, so the
    grid counts returns against firings times this mode.
    """
    return ring_cells(xyz, ring).returns_per_firing


def _returns_per_firing(gap, same, step) -> int:
    """The largest k (up to 3) such that at least a fifth of the firings with a return hold k
    or more returns; a firing is a run of returns of one ring at the same azimuth, within 2 %
    of a step (`gap`: azimuth steps between consecutive returns sorted by ring, then azimuth;
    `same`: whether they share a ring; the returns of one firing share its encoder angle).
    A random half of a dual-return sweep's returns removed still leaves a third of its
    firings with two; single-return units show under a tenth (lasers that fire twice a step,
    estimated rings that hold two lasers)."""
    new = np.concatenate([[True], ~same | (gap >= _SAME_FIRING * step)])
    sizes = np.diff(np.concatenate([np.flatnonzero(new), [len(new)]]))
    share = np.bincount(np.minimum(sizes, _MAX_RETURNS), minlength=_MAX_RETURNS + 1)[::-1]
    share = np.cumsum(share)[::-1] / len(sizes)  # share[k]: firings with k or more returns
    modes = [k for k in range(1, _MAX_RETURNS + 1) if share[k] >= _MODE_SHARE]
    return modes[-1]


def _per_cell(ring, sector, n_rings, sectors, weights=None) -> np.ndarray:
    """(R, S) sums of `weights` (or counts) per ring and sector."""
    flat = ring.astype(np.int64) * sectors + sector
    return np.bincount(flat, weights, minlength=n_rings * sectors).reshape(n_rings, sectors)


def _gap_counts(a, r, diff, same, n_rings, step, sectors):
    """(R, S) runs of 1-2, 3-8 and more than 8 missing slots per ring, at the sector of the
    run's start, from azimuths `a` and rings `r` sorted by ring, then azimuth (`diff`, `same`:
    their consecutive differences and whether they share a ring)."""
    start = a[:-1][same]
    gap = diff[same]
    ring_of = r[:-1][same]
    # The wrap-around gap of each ring: last return to the first one plus a turn.
    first = np.flatnonzero(np.concatenate([[True], ~same]))
    last = np.concatenate([first[1:] - 1, [len(a) - 1]])
    start = np.concatenate([start, a[last]])
    gap = np.concatenate([gap, a[first] + 2 * np.pi - a[last]])
    ring_of = np.concatenate([ring_of, r[first]])
    missing = np.rint(gap / step) - 1
    sector = np.minimum((start / (2 * np.pi) * sectors).astype(np.int64), sectors - 1)
    # The run's length class (0: none; 1: 1-2, 2: 3-8, 3: more slots; `missing` is whole),
    # then one count per class, ring and sector.
    kind = (missing >= 1).astype(np.int64) + (missing >= 3) + (missing >= 9)
    cells = n_rings * sectors
    flat = kind * cells + ring_of.astype(np.int64) * sectors + sector
    counts = np.bincount(flat, minlength=4 * cells).astype(np.float64)
    return tuple(counts[k * cells : (k + 1) * cells].reshape(n_rings, sectors) for k in (1, 2, 3))


def returns_mask(xyz, min_range: float) -> np.ndarray:
    """bool (N,): the points at least `min_range` from the sensor, the sweep's returns (nearer
    ones are no-return placeholders); what faults act on and the grid counts."""
    distance = ranges(np.asarray(xyz, np.float64).reshape(-1, 3))
    return np.isfinite(distance) & (distance >= min_range)


def grid_features(xyz, ring, config: GridConfig = GridConfig()) -> np.ndarray:
    """float32 (G, S, 4): :func:`occupancy_grid`'s features alone."""
    return occupancy_grid(xyz, ring, config).features


# --- the traced form --------------------------------------------------------------------------
#
# The same grid in jax.numpy, for a sweep padded to a fixed size with a mask, so that a
# compiled artifact can measure it itself. It runs in float64 (inside ``jax.enable_x64``,
# whatever the caller's setting) because the host form does: a return within a float32
# rounding of a sector's edge, or a gap within one of half a slot, would otherwise be counted
# in another cell. Every step mirrors the host form above.

MAX_RINGS = 256  # ring ids the traced grid counts (0 .. MAX_RINGS - 1)
_LOG_BINS = 1400  # > log(40000 / 50) / 0.005 + 1: every histogram bin of _sorted_step


def grid_features_jnp(xyz, keep, ring, config: GridConfig = GridConfig(), rig_tables=None):
    """float32 (G, S, 4): :func:`grid_features` of the returns ``xyz[keep]`` with rings
    ``ring[keep]``, in jax.numpy (traceable, any fixed N; rings outside 0 .. MAX_RINGS - 1
    are not counted). Equal to the host form up to float64 rounding.

    `rig_tables`: ``(mask bool[MAX_RINGS, S], gain float[MAX_RINGS], present
    bool[MAX_RINGS])`` of a rig (:meth:`jaxfault.rig.Rig.tables`): the grid is then the one
    relative to the rig (:meth:`jaxfault.rig.Rig.relative`), as the host's."""
    import jax
    import jax.numpy as jnp

    with jax.enable_x64(True):
        return _grid_jnp(jnp, jax.lax, xyz, keep, ring, config, rig_tables).astype(jnp.float32)


def _masked_median(jnp, values, live):
    """Per row of `values` (R, S), the median of the entries where `live` (np.median's: the
    mean of the two middle ones); 0 for a row without any."""
    k = jnp.sum(live, axis=1)
    ordered = jnp.sort(jnp.where(live, values, jnp.inf), axis=1)
    low = jnp.take_along_axis(ordered, jnp.maximum(k - 1, 0)[:, None] // 2, axis=1)[:, 0]
    high = jnp.take_along_axis(ordered, (k // 2)[:, None], axis=1)[:, 0]
    return jnp.where(k > 0, (low + high) / 2.0, 0.0)


def _grid_jnp(jnp, lax, xyz, keep, ring, config: GridConfig, rig_tables=None):
    s, g = config.sectors, config.ring_groups
    two_pi = 2 * np.pi
    xyz = jnp.asarray(xyz).astype(jnp.float64)
    ring = jnp.asarray(ring).astype(jnp.int64)
    keep = jnp.asarray(keep, bool) & (ring >= 0) & (ring < MAX_RINGS)
    n_rings = jnp.max(jnp.where(keep, ring, -1)) + 1
    azimuth = jnp.mod(jnp.arctan2(xyz[:, 1], xyz[:, 0]), two_pi)
    # Sorted by ring, then azimuth; the points that are not returns last (ring MAX_RINGS).
    r, a = lax.sort((jnp.where(keep, ring, MAX_RINGS), azimuth), num_keys=2, is_stable=True)
    ok = r < MAX_RINGS
    gap, same = jnp.diff(a), (r[1:] == r[:-1]) & ok[1:]

    # _sorted_step: the mode of the log gaps (numpy's histogram, bin for bin), then the median
    # of the gaps within 3 % of it.
    usable = same & (gap > two_pi / 40000) & (gap < two_pi / 50)
    n_usable = jnp.sum(usable)
    enough = n_usable >= 50
    # The host's spread sample: every k-th usable gap (geometry.sample_stride).
    stride = jnp.int64(STRIDES[-1])
    for prime in reversed(STRIDES):
        stride = jnp.where(n_usable <= 2 * SHARE_SAMPLE * prime, prime, stride)
    stride = jnp.where(n_usable <= 2 * SHARE_SAMPLE, 1, stride)
    usable = usable & ((jnp.cumsum(usable) - 1) % stride == 0)
    log_gap = jnp.log(jnp.where(usable, gap, 1.0))
    low = jnp.min(jnp.where(usable, log_gap, jnp.inf))
    high = jnp.max(jnp.where(usable, log_gap, -jnp.inf))
    bins = jnp.floor((high - low) / 0.005).astype(jnp.int64) + 1
    flat = high == low
    first, last = jnp.where(flat, low - 0.5, low), jnp.where(flat, high + 0.5, high)
    width = (last - first) / bins
    index = (((log_gap - first) / (last - first)) * bins).astype(jnp.int64)
    index = jnp.clip(index, 0, bins - 1)

    def edge(i):  # np.linspace(first, last, bins + 1)[i]
        return jnp.where(i >= bins, last, i * width + first)

    index = jnp.where(log_gap < edge(index), index - 1, index)
    index = jnp.where((log_gap >= edge(index + 1)) & (index != bins - 1), index + 1, index)
    counts = (
        jnp.zeros(_LOG_BINS, jnp.int64).at[jnp.where(usable, index, _LOG_BINS)].add(1, mode="drop")
    )
    mode = jnp.min(jnp.where(counts == jnp.max(counts), jnp.arange(_LOG_BINS), _LOG_BINS))
    centre = jnp.exp((edge(mode) + edge(mode + 1)) / 2.0)
    near = usable & (jnp.abs(gap / centre - 1.0) < 0.03)
    n_near = jnp.sum(near)
    ordered = jnp.sort(jnp.where(near, gap, jnp.inf))
    median = (ordered[jnp.maximum(n_near - 1, 0) // 2] + ordered[n_near // 2]) / 2.0
    step = jnp.where(n_near > 0, median, centre)
    step = jnp.where(enough, step, 0.0)
    measured = step > 0
    step = jnp.where(measured, step, 1.0)

    # _returns_per_firing: runs of returns of one ring within 2 % of a step.
    new = jnp.concatenate([jnp.ones(1, bool), ~same | (gap >= _SAME_FIRING * step)])
    run = jnp.cumsum(new) - 1
    size = jnp.zeros(r.shape, jnp.int64).at[run].add(ok.astype(jnp.int64))
    starts = new & ok
    n_runs = jnp.maximum(jnp.sum(starts), 1)
    held = jnp.minimum(size[run], _MAX_RETURNS)
    per_firing = 1
    for k in range(2, _MAX_RETURNS + 1):
        share = jnp.sum(starts & (held >= k)) / n_runs
        per_firing = jnp.where(share >= _MODE_SHARE, k, per_firing)

    def per_cell(ring_of, sector_of, weight):
        flat = jnp.where(weight > 0, ring_of * s + sector_of, MAX_RINGS * s)
        out = jnp.zeros(MAX_RINGS * s, jnp.float64).at[flat].add(weight, mode="drop")
        return out.reshape(MAX_RINGS, s)

    def sector_of(angle):
        return jnp.minimum((angle / two_pi * s).astype(jnp.int64), s - 1)

    cells = per_cell(r, sector_of(a), ok.astype(jnp.float64)) / per_firing
    # _gap_counts: runs of missing slots within a ring, and each ring's wrap-around gap.
    ends = ok & jnp.concatenate([~same, jnp.ones(1, bool)])  # the last return of its ring
    ring_first = jnp.full(MAX_RINGS + 1, jnp.inf).at[r].min(a)
    wrap = ring_first[r] + two_pi - a
    start = jnp.concatenate([a[:-1], a])
    length = jnp.concatenate([gap, wrap])
    counted = jnp.concatenate([same, ends])
    ring_of = jnp.concatenate([r[:-1], r])
    missing = jnp.rint(length / step) - 1
    short = per_cell(ring_of, sector_of(start), (counted & (missing >= 1) & (missing <= 2)) * 1.0)
    medium = per_cell(ring_of, sector_of(start), (counted & (missing >= 3) & (missing <= 8)) * 1.0)

    # grid_from_cells
    firings = jnp.round(two_pi / step)
    occupancy = jnp.minimum(cells / (firings / s), 1.0)
    returned = jnp.maximum(cells, 1.0)
    rates = (short / returned, medium / returned)
    rings = jnp.arange(MAX_RINGS)
    member = rings < n_rings
    rank = rings
    if rig_tables is not None:  # Rig.relative: the same steps on the padded rows
        mask, gain, present = (jnp.asarray(t) for t in rig_tables)
        occupancy = jnp.minimum(occupancy * gain[:, None], 1.0)
        live = ~mask
        fill = _masked_median(jnp, occupancy, live)
        occupancy = jnp.where(mask, jnp.maximum(occupancy, fill[:, None]), occupancy)
        rates = tuple(
            jnp.where(mask, _masked_median(jnp, rate, live)[:, None], rate) for rate in rates
        )
        member = present
        n_rings = jnp.sum(present)
        rank = jnp.cumsum(present) - 1  # the ring's row among the present ones
    group = jnp.where(member, (rank * g) // jnp.maximum(n_rings, 1), g)
    members = jnp.zeros(g + 1).at[group].add(1.0)[:g]
    channels = (occupancy, (occupancy < 0.25) * 1.0, *rates)
    features = (
        jnp.stack([jnp.zeros((g + 1, s)).at[group].add(c)[:g] for c in channels], axis=-1)
        / jnp.maximum(members, 1.0)[:, None, None]
    )
    return jnp.where(measured & (n_rings > 0), features, 0.0)
