"""The rig's ring layout: the field's ids carried to ring-less sweeps, and checked on fields.

A rig learnt from sweeps with a ring field numbers its cells by the field's ids. For a later
sweep without the field, :func:`field_layout` gives the layout (the field's rings' cones) that
numbers it the same; for a later sweep with a field, :func:`check_field` refuses one that
numbers the lasers otherwise (top first, laser ids) or belongs to another sensor.
"""

from __future__ import annotations

import numpy as np

from jaxfault.rig.errors import RigError
from jaxfault.rings import RingLayout, Rings, elevation_deg, recover_rings
from jaxfault.rings.base import local_gaps

__all__ = ["check_field", "field_layout", "rings_for_learning"]

_CHECKED = 16384  # returns sampled (evenly, in the source's order) to check a ring field


def check_field(xyz, rings: Rings, layout: RingLayout | None) -> None:
    """RigError unless a sweep's field rings (`xyz` (N, 3) metres) lie, in order, on the
    rig's `layout` cones: more than a fifth of the field's rings off their cone (by more than
    a third of the local gap, at least 0.2 degree) is another numbering (top first, laser ids)
    or another sensor."""
    if layout is None or rings.n_rings == 0:
        return
    centres = np.asarray(layout.centres, np.float64)
    # A fixed sample of the returns is plenty for a per-ring mean, and keeps the check a
    # fraction of a millisecond on a 200,000-point sweep (every point: 15 ms).
    step = max(1, len(rings.ring) // _CHECKED)
    xyz = np.asarray(np.asarray(xyz)[::step], np.float64)  # the sample, not the sweep, cast
    ring_ids = rings.ring[::step]
    if layout.rotation is not None:
        xyz = xyz @ np.asarray(layout.rotation).T
    if layout.origin_z:  # the cones' apex, where the layout measured one
        xyz = xyz - np.array([0.0, 0.0, layout.origin_z])
    far = np.hypot(xyz[:, 0], xyz[:, 1]) > 3.0
    ring = ring_ids[far]
    inside = ring < len(centres)
    if np.count_nonzero(inside) < 32:
        return
    elevation = elevation_deg(xyz[far][inside])
    ring = ring[inside]
    counts = np.bincount(ring, minlength=len(centres))  # rings with 20 sampled returns count
    mean = np.bincount(ring, elevation, minlength=len(centres)) / np.maximum(counts, 1)
    seen = (counts >= 20) & ~np.isnan(centres)
    alive = np.sort(centres[~np.isnan(centres)])
    if np.count_nonzero(seen) < 4 or len(alive) < 2:
        return
    local = np.interp(centres[seen], alive, local_gaps(alive))
    off = np.abs(mean[seen] - centres[seen]) > np.maximum(local / 3.0, 0.2)
    if np.mean(off) > 0.2:
        raise RigError(
            f"the sweep's ring field numbers the lasers otherwise than the rig "
            f"({np.count_nonzero(off)} of {np.count_nonzero(seen)} rings off the rig's "
            "cones): another sensor, or a rig learnt with --drop-ring for a field's ids?"
        )


def rings_for_learning(xyz, field, layout) -> Rings:
    """A reference sweep's rings: its field, else numbered by the layout the first sweep
    taught, else recovered."""
    if field is not None:
        return recover_rings(xyz, field)
    return recover_rings(xyz) if layout is None else recover_rings(xyz, layout=layout)


def field_layout(xyz: np.ndarray, keep: np.ndarray, rings: Rings) -> RingLayout | None:
    """A layout with the ring field's ids, for later sweeps of the rig that come without the
    field: the cones are the field's rings' median elevations (after the tilt the field's
    cones show, else the one ring recovery finds on the sweep alone, and the cones' apex that
    recovery finds); None where the field's ids do not ascend with elevation.

    Args:
      xyz: (N, 3) the sweep, metres; keep: bool (N,) its returns; rings: its field's Rings.
    """
    alone = recover_rings(xyz)
    # The tilt the field's cones show (the one the reference's cells were measured after),
    # else the one recovery finds alone.
    rotation = rings.rotation
    if rotation is None and alone.layout is not None:
        rotation = alone.layout.rotation
    origin_z = None if alone.layout is None else alone.layout.origin_z
    turned = xyz if rotation is None else xyz @ np.asarray(rotation).T
    if origin_z:  # the cones' apex, as a later sweep numbered by the layout measures them
        turned = turned - np.array([0.0, 0.0, origin_z])
    far = keep & (np.hypot(turned[:, 0], turned[:, 1]) > 3.0)
    if np.count_nonzero(far) < 32:
        return None
    elevation = elevation_deg(turned[far])
    ring = rings.ring[far]
    centres = np.full(rings.n_rings, np.nan)
    for r in np.unique(ring):
        centres[r] = np.median(elevation[ring == r])
    alive = centres[~np.isnan(centres)]
    # A layout's cones ascend with their ids (ring 0 the lowest); a field that numbers its
    # lasers otherwise (top first, laser ids) gives none.
    if len(alive) < 4 or np.any(np.diff(alive) <= 0):
        return None
    return RingLayout("table", centres, sensor=rings.sensor or alone.sensor, rotation=rotation,
                      origin_z=origin_z)  # fmt: skip
