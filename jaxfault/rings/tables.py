"""Published elevation tables (:data:`jaxfault.sensors.CATALOGUE`): the cones a sweep shows
matched to a sensor's table, which names the sensor and keeps ring ids fixed when its lowest
or highest lasers die, and a ring-less sweep numbered by a table its caller names."""

from __future__ import annotations

import dataclasses

import numpy as np

from jaxfault.rings.base import OFFSET_SECTORS, Rings, elevation_deg, local_gaps
from jaxfault.rings.cones import SweepAngles, cone_confidence, medians, nearest
from jaxfault.sensors import CATALOGUE


def table_for(seen: np.ndarray):
    """The preset whose elevation table `seen` (live cones' elevations, degrees) fits: every
    cone but one within a third of the table's local gap of one table laser (that one within
    0.6 of it; a tenth on average), one to one, and at least a quarter of the table's lasers
    seen. Returns
    (catalogue key, each cone's table index, the sorted table) or None."""
    if len(seen) < 4:
        return None
    best = None
    for name, entry in CATALOGUE.items():
        table = np.sort(np.asarray(entry.elevations_deg, np.float64))
        if len(table) < len(seen) or len(seen) < 0.25 * len(table):
            continue
        local = local_gaps(table)
        match = nearest(seen, table)
        if len(np.unique(match)) != len(match):
            continue
        err = np.abs(seen - table[match]) / local[match]
        # Every cone within a third of the table's local gap but one (within 0.6: a laser
        # seen only near the unit, its cone bent by parallax), and on average within a tenth:
        # a dense table (128 lasers) must not "match" a sparse unit's cones by chance.
        off = np.count_nonzero(err > 1.0 / 3.0)
        if off <= 1 and np.all(err <= 0.6) and np.mean(err) <= 0.1:
            score = float(np.mean(err))
            if best is None or score < best[0] or (score == best[0] and len(table) < len(best[3])):
                best = (score, name, match, table)
    return None if best is None else best[1:]


def field_table(xyz, ring) -> tuple[str | None, int | None]:
    """The published table that a ring field's rings fit (each ring's median elevation over
    its far returns), for a report: (the sensor's name, its number of lasers) or
    (None, None). The field's ids are kept as they are: a report names the lasers the sensor
    has beside the ones seen."""
    xyz = np.asarray(xyz, np.float64).reshape(-1, 3)
    ring = np.asarray(ring).astype(np.int64).reshape(-1)
    dist = np.linalg.norm(xyz, axis=1)
    far = dist > 5.0  # beyond a unit's own laser offsets (a few cm of parallax)
    if np.count_nonzero(far) < 0.2 * np.count_nonzero(dist > 0):
        far = dist > 0
    ids, label = np.unique(ring[far], return_inverse=True)
    if len(ids) < 4:
        return None, None
    found = table_for(medians(elevation_deg(xyz[far]), label, len(ids)))
    if found is None:
        return None, None
    key, _, table = found
    return CATALOGUE[key].name, len(table)


def match_table(sweep: SweepAngles, found: Rings) -> Rings | None:
    """The found cones that hold returns matched to a preset's elevation table
    (:func:`table_for`; a cone interpolated for a dead laser is the table's to place). Returns
    rings numbered by the table (which names the sensor)."""
    if found.layout is None:
        return None
    centres = found.layout.centres
    seen = np.bincount(np.clip(found.ring[sweep.returns], 0, None), minlength=len(centres))
    alive = ~np.isnan(centres) & (seen[: len(centres)] > 0)
    best = table_for(centres[alive])
    if best is None:
        return None
    name, match, table = best
    n_table = len(table)
    remap = np.zeros(len(centres), np.int64)
    remap[np.flatnonzero(alive)] = match
    if (~alive).any():  # dead lasers of the found layout: nearest free table entry
        remap[~alive] = -1
    ring = found.ring.astype(np.int64)
    dead = remap[np.clip(ring, 0, len(centres) - 1)] < 0
    new = np.where(dead, nearest(sweep.elevation, table), remap[np.clip(ring, 0, None)])
    layout = dataclasses.replace(found.layout, centres=table, sensor=CATALOGUE[name].name)
    if layout.slot_ring is not None:
        slot = np.asarray(layout.slot_ring)
        layout = dataclasses.replace(layout, slot_ring=np.where(remap[slot] >= 0, remap[slot], 0))
    source = found.source if found.source != "geometry" else "table"
    conf = cone_confidence(sweep, new.astype(np.int32), table, np.zeros(OFFSET_SECTORS))
    conf = max(conf, found.confidence)
    return Rings(new.astype(np.int32), n_table, source, conf, CATALOGUE[name].name, layout)


def table_rings(xyz, elevations_deg, sensor: str | None = None) -> Rings:
    """Rings of a ring-less sweep numbered by a sensor's elevation table (degrees, any order):
    each return takes the nearest table laser, so ring ids stay fixed when the lowest or
    highest lasers die. The confidence is the share of far returns within a third of the
    table's local gap of their laser; the source ``table``, never ``field``."""
    table = np.sort(np.asarray(elevations_deg, np.float64))
    if table.ndim != 1 or len(table) == 0:
        raise ValueError("the elevation table must be a non-empty list of degrees")
    # The table's elevations are the lasers' own: the cone apex at the origin, no search.
    sweep = SweepAngles(np.asarray(xyz, np.float64).reshape(-1, 3), origin_z=0.0)
    ring = nearest(sweep.elevation, table).astype(np.int32)
    if len(table) == 1 or sweep.n_returns < 32:
        return Rings(ring, len(table), "table", float(len(table) == 1), sensor)
    local = local_gaps(table)
    far = sweep.far
    on_cone = np.abs(sweep.elevation[far] - table[ring[far]]) <= local[ring[far]] / 3.0
    conf = float(np.mean(on_cone)) if on_cone.size else 0.0
    return Rings(ring, len(table), "table", conf, sensor)
