"""Later sweeps numbered by a learnt :class:`RingLayout` (a stream's first sweeps, a rig):
by the layout's firing blocks, scan lines or cones (:func:`with_layout`; the cones alone:
:func:`follow_cones`), or rings found afresh take the layout's ids (:func:`renumbered`)."""

from __future__ import annotations

import dataclasses

import numpy as np

from jaxfault.rings.base import OFFSET_SECTORS, RingLayout, Rings, local_gaps
from jaxfault.rings.cones import SweepAngles, elevation_offsets, fit_confidence, nearest, offset_at
from jaxfault.rings.order import repeat_share, scanlines


def follow_cones(sweep: SweepAngles, layout: RingLayout) -> Rings | None:
    """Rings of a later sweep from the learnt cones alone: each return takes the nearest live
    cone of `layout` after this sweep's sector offsets (a pitching car moves them), or after
    the layout's own where those bring more returns onto the cones (the sweep's offsets are
    found by aligning its sectors with each other, and a fault that removes returns can shift
    that alignment by a gap of a dense unit's lasers); the confidence is the share of far
    returns within a third of the local gap of theirs."""
    centres = np.asarray(layout.centres, np.float64)
    alive = ~np.isnan(centres)
    if np.count_nonzero(alive) < 4:
        return None
    live = centres[alive]
    local = local_gaps(live)
    far = sweep.far
    best = None
    for offsets in (elevation_offsets(sweep), layout.sector_offsets):
        if offsets is None or len(offsets) != OFFSET_SECTORS:
            continue
        corrected = sweep.elevation - offset_at(sweep, np.asarray(offsets, np.float64))
        closest = nearest(corrected, live)
        on_cone = np.abs(corrected[far] - live[closest[far]]) <= local[closest[far]] / 3.0
        conf = float(np.mean(on_cone)) if on_cone.size else 0.0
        if best is None or conf > best[0]:
            best = (conf, closest)
        if conf >= _FOLLOW_CONFIDENCE:  # the sweep's own offsets hold: the usual case
            break
    conf, closest = best
    ring = np.flatnonzero(alive)[closest].astype(np.int32)
    return Rings(ring, layout.n_rings, layout.source, conf, layout.sensor, layout)


# A later sweep follows the learnt cones when at least this share of its far returns lies on
# them; else its rings are recovered afresh and matched to the learnt ones.
_FOLLOW_CONFIDENCE = 0.95


def layout_frame(xyz, layout: RingLayout) -> tuple[np.ndarray, SweepAngles]:
    """`xyz` ((N, 3) metres, float64) turned by the layout's rotation, and its angles measured
    about the layout's cone apex (a later sweep of the same mount need not search it)."""
    xyz = np.asarray(xyz, np.float64).reshape(-1, 3)
    if layout.rotation is not None:
        xyz = xyz @ np.asarray(layout.rotation).T
    return xyz, SweepAngles(xyz, origin_z=layout.origin_z)


def with_layout(sweep: SweepAngles, layout: RingLayout) -> Rings | None:
    """Rings of a later sweep (its angles in the layout's frame, :func:`layout_frame`) with
    the ids of `layout`, from the layout's firing blocks, scan lines or cones; None where
    none holds (the caller then recovers the rings afresh and :func:`renumbered` gives them
    the layout's ids)."""
    if layout.source == "blocks" and sweep.n % layout.period == 0:
        ring = np.asarray(layout.slot_ring)[np.arange(sweep.n) % layout.period]
        found = Rings(ring.astype(np.int32), layout.n_rings, "blocks", 1.0, layout.sensor, layout)
        # As when the layout was found: the repeat itself is the evidence.
        conf = fit_confidence(sweep, found.ring, np.asarray(layout.centres))
        return dataclasses.replace(found, confidence=max(conf, repeat_share(sweep, layout.period)))
    if layout.source == "scanlines":  # the lines again (cones bent by parallax: no follow)
        lines = scanlines(sweep, None)
        if lines is not None and lines.trusted:
            kept = renumbered(lines, layout)
            if kept.layout is not None:
                return kept
    elif layout.source != "blocks":
        followed = follow_cones(sweep, layout)
        if followed is not None and followed.confidence >= _FOLLOW_CONFIDENCE:
            return followed
    return None


def renumbered(fresh: Rings, layout: RingLayout) -> Rings:
    """`fresh` (rings found in a later sweep on their own) with the ids of `layout`: each
    fresh cone takes the nearest learnt one; without a layout to say so (more than a fifth of
    the cones off the learnt ones: another sensor), ``layout`` None."""
    if fresh.layout is None:
        return fresh
    # Map the fresh rings' cones onto the learnt ones, nearest first.
    known = np.asarray(layout.centres, np.float64)
    alive = ~np.isnan(known)
    if not alive.any():
        return fresh
    ids = np.flatnonzero(alive)
    cones = fresh.layout.centres
    ok = ~np.isnan(cones)
    closest = nearest(cones[ok], known[alive])
    local = local_gaps(known[alive]) if alive.sum() > 1 else np.ones(1)
    off = np.abs(cones[ok] - known[alive][closest]) > local[closest] / 3.0
    if np.mean(off) > 0.2:
        return dataclasses.replace(fresh, layout=None)  # not the sensor the layout came from
    remap = np.zeros(len(cones), np.int64)
    remap[ok] = ids[closest]
    ring = remap[np.clip(fresh.ring, 0, len(cones) - 1)].astype(np.int32)
    return Rings(ring, layout.n_rings, fresh.source, fresh.confidence,
                 layout.sensor or fresh.sensor, layout)  # fmt: skip


def follow_layout(xyz, layout: RingLayout) -> Rings | None:
    """Each return of a sweep ((N, 3) metres) numbered by the nearest live cone of `layout`
    (after the layout's turn and this sweep's sector offsets, or the layout's:
    :func:`follow_cones`), whatever its confidence: the ids stay the layout's when a fault
    (dead lasers, removed structures) makes the sweep's own cones disagree with it. None for a
    layout with fewer than four live cones or a sweep without returns."""
    _, sweep = layout_frame(xyz, layout)
    if sweep.n_returns < 32:
        return None
    return follow_cones(sweep, layout)
