"""Where a sweep lost returns against a baseline of the same unit's normal sweeps.

:func:`analyse_occupancy` compares a sweep's occupancy per ring and azimuth sector with a
baseline (the verifier's last clean frames, or a rig's normal sweeps) and names dead rings, a
whole sweep thinned and blocked sectors; :func:`judged_cells` says which cells it judges. Pure
NumPy over (rings, sectors) arrays: the verifier's occupancy stage
(:mod:`jaxfault.monitor.stages`) and a single sweep against its rig
(:mod:`jaxfault.rig.against`) both build on it.
"""

from __future__ import annotations

import numpy as np

__all__ = ["analyse_occupancy", "judged_cells"]


def analyse_occupancy(
    occupancy: np.ndarray,
    baseline: np.ndarray,
    config,
    previous: np.ndarray | None = None,
    *,
    silent_rings: bool = True,
) -> dict:
    """Where returns went missing: a frame's occupancy against its baseline (and the last
    clean frame, `previous`, default the baseline), all (R, S) with ring 0 the lowest beam.
    `config` holds the ``occupancy_*`` thresholds (a :class:`jaxfault.config.VerifierConfig`).

    Cells (ring x sector) are judged only where the baseline is reliable (occupancy at least
    ``config.occupancy_reliable``), and only up to the highest ring that still returns in
    that sector (all of them where nothing returns). Normal driving empties a sector from the
    top down: when a building ends or a truck drives off, the upper beams leave for open sky,
    while the lower ones keep hitting the ground, and a passing vehicle returns itself. A fault
    takes returns from below live beams (a smear, a sector blocked within some radius) or the
    whole column, or leaves a dead laser between live ones. In order:

    1. *Dead rings*: a ring reliable in at least an eighth of the sectors (the ego body hides
       the lowest beams' front and back) that lost at least ``occupancy_ring_drop`` of its
       reliable returns and, where it went dark, lies below a live ring in most sectors (a
       dead laser between live ones); or a ring that fell silent all round at once: no more
       than 0.5 % of its baseline's returns anywhere, where the last clean frame still had
       half of them or more. Open sky empties the upper rings too, but as a truck or the
       buildings pass, over several frames; a laser dies between two sweeps. That second rule
       holds only where the baseline is the sweeps just before: ``silent_rings=False`` leaves
       it out (a rig's normal sweeps, taken elsewhere).
    2. *Whole sweep*: over the other rings, at least ``occupancy_whole_drop`` of the judged
       returns lost, spread over at least 75 % of the sectors (each losing half that share or
       more).
    3. *Sectors* (unless the whole sweep thins): a sector that lost at least
       ``occupancy_sector_drop`` of its judged returns; adjacent flagged sectors merge into
       azimuth ranges (degrees, counter-clockwise from +x, start to end).

    Returns:
      ``{"flag": bool, "lost": share of the judged returns lost, "dead_rings": [...],
      "sectors": [...], "azimuth_deg": [[start, end], ...], "whole_sweep": bool,
      "ring_spread": how unevenly the rings lost their judged returns (:func:`_ring_spread`),
      "fault_class": str | None, "location": dict | None}``.
    """
    n_rings, n_sectors = occupancy.shape
    reliable = baseline >= config.occupancy_reliable
    judged, lost, expected = judged_cells(occupancy, baseline, config)

    # 1. Dead rings.
    dead = _dead_rings(occupancy, baseline, reliable, previous, config, silent_rings)

    # 2-3. The other rings.
    rows = ~dead
    r_lost, r_expected = lost[rows], expected[rows]
    sector_expected = r_expected.sum(axis=0)
    counted = (judged[rows].sum(axis=0) >= 2) & (sector_expected > 0)
    sector_lost = np.where(counted, r_lost.sum(axis=0) / np.maximum(sector_expected, 1e-9), 0.0)
    total = float(r_lost.sum() / max(float(r_expected.sum()), 1e-9))
    thin = sector_lost[counted] >= 0.5 * config.occupancy_whole_drop
    spread = float(np.mean(thin)) if thin.size else 0.0
    whole = bool(total >= config.occupancy_whole_drop and spread >= 0.75)
    sectors = [] if whole else np.flatnonzero(sector_lost >= config.occupancy_sector_drop).tolist()
    ranges = _azimuth_ranges(sectors, n_sectors)
    dead_rings = np.flatnonzero(dead).tolist()

    location, fault_class = {}, None
    if dead_rings:
        location, fault_class = {"kind": "rings", "rings": dead_rings}, "channel_failure"
    if whole:
        location["kind"] = "whole_sweep"
        fault_class = fault_class or "global_occlusion"
    elif ranges:
        location.setdefault("kind", "sectors")
        location["azimuth_deg"] = ranges
        fault_class = fault_class or "partial_occlusion"
    return {
        "flag": bool(dead_rings or whole or ranges),
        "lost": total,
        "dead_rings": dead_rings,
        "sectors": sectors,
        "azimuth_deg": ranges,
        "whole_sweep": whole,
        "ring_spread": _ring_spread(judged, lost, expected),
        "fault_class": fault_class,
        "location": location or None,
    }


def judged_cells(occupancy: np.ndarray, baseline: np.ndarray, config):
    """``(judged bool (R, S), lost (R, S), expected (R, S))``: the cells
    :func:`analyse_occupancy` judges (reliable in the baseline, and below the highest ring that
    still returns in their sector, or any ring where nothing returns there), the share of each
    cell's slots that returned in the baseline and not now, and the baseline's share (both 0
    outside the judged cells)."""
    n_rings = occupancy.shape[0]
    returning = occupancy >= 0.3
    ring_ids = np.arange(n_rings)[:, None]
    top = np.max(np.where(returning, ring_ids, -1), axis=0)  # highest live ring per sector
    below_top = (ring_ids < top[None, :]) | (top[None, :] < 0)
    judged = (baseline >= config.occupancy_reliable) & below_top
    lost = np.where(judged, np.maximum(baseline - occupancy, 0.0), 0.0)
    return judged, lost, np.where(judged, baseline, 0.0)


def _ring_spread(judged, lost, expected) -> float | None:
    """The 90th less the 10th percentile of the rings' shares of judged returns lost, over the
    rings judged in a quarter of the sectors or more; None where fewer than three are."""
    counted = judged.sum(axis=1) >= 0.25 * judged.shape[1]
    if np.count_nonzero(counted) < 3:
        return None
    shares = lost[counted].sum(axis=1) / np.maximum(expected[counted].sum(axis=1), 1e-9)
    return float(np.quantile(shares, 0.9) - np.quantile(shares, 0.1))


def _dead_rings(occupancy, baseline, reliable, previous, config, silent_rings) -> np.ndarray:
    """bool (R,): rings that went dark as a dead laser does (see :func:`analyse_occupancy`).

    Candidates are rings that lost at least ``occupancy_ring_drop`` of their reliable returns
    (reliable in an eighth of the sectors or more), and rings that fell silent all round
    between two sweeps. A silent one is dead: real returns fade as what gave them moves out
    of view, they do not all stop between two sweeps. An emptied one is dead when, in most of
    the cells where it went dark (and the other ring returned before), the nearest other ring
    below it still returns (none below: the lowest beams always see the ground or the car),
    and so does the nearest other ring above it. Beams do go dark between live ones
    without a fault, where the returns came from a vehicle that has passed and the beams
    below and above now look over a barrier or under tree crowns; then the ring below has
    gone dark with it.
    """
    n_rings, n_sectors = occupancy.shape
    lost = np.where(reliable, np.maximum(baseline - occupancy, 0.0), 0.0).sum(axis=1)
    ring_lost = lost / np.maximum(np.where(reliable, baseline, 0.0).sum(axis=1), 1e-9)
    emptied = (ring_lost >= config.occupancy_ring_drop) & (reliable.sum(axis=1) >= n_sectors / 8)
    expected = baseline.sum(axis=1)  # in full sectors
    last = baseline if previous is None else previous
    silent = (occupancy.sum(axis=1) <= 0.005 * expected) & (expected >= 2.0)
    silent &= last.sum(axis=1) >= 0.5 * expected  # it was still returning in the last sweep
    silent &= silent_rings
    candidate = emptied | silent
    returned = baseline >= 0.3
    live = occupancy >= np.maximum(0.5 * baseline, 0.15)
    others = np.flatnonzero(~candidate)

    def holds(r, neighbours, dark):
        """Whether the nearest of `neighbours` that returned in at least 3 of r's dark cells
        still returns in most of them (None: no such ring)."""
        for q in neighbours:
            shared = dark & returned[q]
            if shared.sum() >= 3:
                return bool(np.mean(live[q][shared]) >= 0.5)
        return None

    dead = np.zeros(n_rings, bool)
    for r in np.flatnonzero(candidate):
        dark = returned[r] & (occupancy[r] < 0.5 * baseline[r])
        if not dark.any():
            continue
        below = holds(r, others[others < r][::-1], dark)
        above = holds(r, others[others > r], dark)
        dead[r] = bool(silent[r]) or (below is not False and bool(above))
    return dead


def _azimuth_ranges(sectors: list[int], n_sectors: int) -> list[list[float]]:
    """Runs of adjacent sectors (wrapping at 360) as ``[start_deg, end_deg]``."""
    if not sectors:
        return []
    if len(sectors) == n_sectors:
        return [[0.0, 360.0]]
    chosen = set(sectors)
    width = 360.0 / n_sectors
    starts = [s for s in sectors if (s - 1) % n_sectors not in chosen]
    ranges = []
    for s in sorted(starts):
        end = s
        while (end + 1) % n_sectors in chosen:
            end = (end + 1) % n_sectors
        ranges.append([s * width, ((end + 1) * width) % 360.0 or 360.0])
    return ranges
