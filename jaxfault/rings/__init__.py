"""Ring recovery: each return's laser (ring, 0 = lowest beam) for sweeps without a ring field.

A spinning lidar's rings are what the occupancy grid, the ring-failure fault and the verifier's
occupancy stage count on. Most files a user has (KITTI ``.bin``, dataset exports, filtered or
deskewed clouds) carry no trustworthy ring field, so :func:`recover_rings` recovers it, in this
order of trust:

1. **field**: the data's own ring field, used as it is.
2. **point order**, where the cloud is organised (the raw sweep as its driver wrote it):

   * ``blocks``: a fixed number of points per firing, no-returns kept as points at the origin
     (nuScenes, PCL's organised clouds); a slot's position in its block is its laser.
   * ``scanlines``: one laser's scan line after another, a new line where the azimuth has
     turned once (KITTI).
   * ``firings``: the lasers of each firing stored together in a fixed order, no-returns
     dropped (the Velodyne, Hesai, Ouster and RoboSense drivers); consecutive returns step
     through the sensor's firing order, which is learnt from the sweep.

3. **table**: the lasers found from elevation matched to a known sensor's published table
   (:data:`jaxfault.sensors.CATALOGUE`), which names the sensor and keeps ring ids fixed when
   its lowest or highest lasers die.
4. **geometry**: elevation clustering of the sweep alone, after removing a smooth elevation
   offset per azimuth sector (a tilted or pitching unit, motion and deskewing shift every
   laser's cone alike within a sector); peaks are found by their prominence over counting
   noise, so that 128-beam units with lasers 0.1 degree apart separate while a noisy cone does
   not split.

Every answer carries a ``confidence``: the share of the sweep's far returns that lie on their
ring's cone (within a third of the gap to the next one). Below :data:`MIN_CONFIDENCE` the rings
are not trusted, and the model and the stages do not judge by them.

For a stream, :class:`RingLayout` keeps what the first frames taught (the layout, the lasers'
elevations) so that ring ids do not change from sweep to sweep: see :class:`RingTracker`.

The package's modules: :mod:`~jaxfault.rings.base` (what a recovery gives),
:mod:`~jaxfault.rings.cones` (geometry), :mod:`~jaxfault.rings.order` (the point order),
:mod:`~jaxfault.rings.tables` (published tables), :mod:`~jaxfault.rings.tilt` (a unit tilted
in its frame), :mod:`~jaxfault.rings.follow` (later sweeps by a learnt layout); this one
chooses between them (:func:`recover_rings`).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from jaxfault.geometry import azimuth, ranges
from jaxfault.rings.base import (
    FAR,
    MIN_CONFIDENCE,
    NO_RETURN,
    OFFSET_SECTORS,
    RingLayout,
    Rings,
    elevation_deg,
    label_order,
    off_z_deg,
    ring_accuracy,
)
from jaxfault.rings.cones import SweepAngles, geometry_rings
from jaxfault.rings.follow import follow_layout, layout_frame, renumbered, with_layout
from jaxfault.rings.order import blocks, firings, scanlines
from jaxfault.rings.tables import field_table, match_table, table_rings
from jaxfault.rings.tilt import (
    band_axis,
    cone_axis,
    field_rotation,
    ring_tilt,
    rotation_to_z,
    sharpest_axis,
)

__all__ = [
    "MIN_CONFIDENCE",
    "NO_RETURN",
    "OFFSET_SECTORS",
    "RingLayout",
    "RingTracker",
    "Rings",
    "azimuth",
    "elevation_deg",
    "field_table",
    "follow_layout",
    "label_order",
    "off_z_deg",
    "ranges",
    "recover_rings",
    "ring_accuracy",
    "table_rings",
]


def recover_rings(
    xyz, ring=None, *, layout: RingLayout | None = None, levelled: bool = False
) -> Rings:
    """Each point's ring, from the field, the point order, a known table or geometry.

    Args:
      xyz: (N, 3) one raw sweep in the sensor frame, in the order its source stored it
        (no-returns may be kept as points at the origin: ``blocks`` layouts need them).
      ring: (N,) the data's ring field, if any: used as it is.
      layout: a :class:`RingLayout` from an earlier sweep of the same sensor (a stream): ring
        ids are then kept from it.
      levelled: the frame's z is known to be the spin axis (no search for a tilted unit,
        which runs when the rings found are less than 95 % sure, or a ring field's cones
        lean).

    Returns:
      A :class:`Rings`.
    """
    xyz = np.asarray(xyz, np.float64).reshape(-1, 3)
    n = len(xyz)
    if ring is not None:
        ring = np.asarray(ring)
        if ring.shape != (n,):
            raise ValueError(f"ring must be ({n},) like the sweep, got {ring.shape}")
        ring = ring.astype(np.int32)
        rotation = None if levelled else field_rotation(xyz, ring)
        return Rings(ring, int(ring.max()) + 1 if n else 0, "field", 1.0, rotation=rotation)
    if layout is not None:
        turned, sweep = layout_frame(xyz, layout)
        if sweep.n_returns < 32:
            return Rings(np.zeros(n, np.int32), 0, "none", 0.0)
        found = with_layout(sweep, layout)
        return (
            found if found is not None else renumbered(recover_rings(turned, levelled=True), layout)
        )
    sweep = SweepAngles(xyz)
    if sweep.n_returns < 32:
        return Rings(np.zeros(n, np.int32), 0, "none", 0.0)
    geometry = geometry_rings(sweep)
    # The apex height judged before the sectors' offsets suits units whose lasers sit at
    # several heights (an HDL-64E's two blocks); after them, a tilted frame. The surer wins.
    other = SweepAngles(xyz, apex_first=True)
    if other.origin_z != sweep.origin_z:
        alternative = geometry_rings(other)
        if alternative.confidence > geometry.confidence:
            sweep, geometry = other, alternative
    candidates = [geometry]
    for method in (blocks, scanlines, firings):
        found = method(sweep, geometry)
        if found is not None:
            candidates.append(found)
    # A layout found in the point order is checked by its own structure (a block that
    # repeats, a turn per line, one firing order): it wins unless geometry is far surer.
    ordered = [r for r in candidates[1:] if r.confidence >= geometry.confidence - 0.1]
    best = ordered[0] if ordered else geometry  # blocks, then scan lines, then firings
    table = match_table(sweep, best)
    best = table if table is not None else best
    # Rings found from the point order are sure of their ids whatever the mount, but ranked
    # by elevation in a tilted frame they come out of order: a tilt their cones show.
    ordered_ids = best.source in ("blocks", "scanlines", "firings")
    leaning = not levelled and ordered_ids and ring_tilt(sweep, best) >= 1.0
    if (best.confidence < 0.95 or leaning) and not levelled:
        tilted = _untilted(xyz)
        # A tilt of half a degree or more (the axis of the sharpest cones lies within 0.1
        # degree of a level unit's, and the sector offsets take up what is less) that lays
        # 87 % of the far returns on their cones: a frame also shifted off the unit (a lever
        # arm) has no sharp cones about any axis through its origin (0.81-0.86 turned; the
        # tilted shared sweeps 0.89-1.00).
        margin = -0.02 if leaning else 0.02
        if (
            tilted is not None
            and tilted[1] >= 0.5
            and tilted[0].confidence >= 0.87
            and tilted[0].confidence > best.confidence + margin
        ):
            return tilted[0]
        if leaning:  # ids ranked in a tilted frame whose axis was not found: out of order
            best = dataclasses.replace(best, confidence=min(best.confidence, 0.4))
    if best.layout is not None:
        best = dataclasses.replace(
            best, layout=dataclasses.replace(best.layout, origin_z=sweep.origin_z)
        )
    return best


def _untilted(xyz: np.ndarray) -> tuple[Rings, float] | None:
    """Rings of a unit whose spin axis is not the frame's z (a tilted or upside-down unit in
    a vehicle-frame cloud). The directions first give the axis as the band they form round it
    (:func:`band_axis`), sharpened on the cones of the far returns (:func:`sharpest_axis`);
    then, up to three times, the rings found in the turned cloud refine it
    (:func:`cone_axis`). Returns the surest rings found and the tilt (degrees) of the
    turn that gave them, or None."""
    r = ranges(xyz)
    returns = r >= NO_RETURN
    if np.count_nonzero(returns) < 1000:
        return None
    best, best_rotation, rotation = None, np.eye(3), np.eye(3)
    ring = None  # the first axis comes from the band the directions form, not from rings
    for _ in range(4):
        u = xyz[returns] @ rotation.T
        u /= np.linalg.norm(u, axis=1, keepdims=True)
        if ring is None:
            far = r[returns] > FAR
            if np.count_nonzero(far) < min(2000, 0.2 * len(u)):  # indoors: every return
                far[:] = True
            # A dome's directions fill a half sphere round its axis, not a band: their
            # mean points along it. The start whose cones come out sharper wins.
            starts = [band_axis(u), np.mean(u, axis=0)]
            if np.linalg.norm(starts[1]) < 0.3:
                starts.pop()
            sharpest = [sharpest_axis(u[far], a / np.linalg.norm(a)) for a in starts]
            axis = max(sharpest, key=lambda scored: scored[0])[1]
        else:
            axis = cone_axis(u, ring[returns])
        rotation = rotation_to_z(axis) @ rotation
        found = recover_rings(xyz @ rotation.T, levelled=True)
        ring = found.ring
        if best is None or found.confidence > best.confidence:
            best, best_rotation = found, rotation
        if off_z_deg(axis[2]) < 0.05:
            break
    tilt = off_z_deg(best_rotation[2, 2])
    layout = dataclasses.replace(best.layout, rotation=best_rotation) if best.layout else None
    return dataclasses.replace(best, layout=layout), tilt


class RingTracker:
    """Rings over a stream, numbered the same from sweep to sweep.

    The first sweeps (``learn`` of them, with trusted rings) teach the sensor's layout; the
    most confident of them is kept and every later sweep's rings are numbered by it. A ring
    field, where the stream has one, is used as it is.
    """

    def __init__(self, learn: int = 3):
        self.learn = learn
        self.layout: RingLayout | None = None
        self._seen: list[Rings] = []

    def __call__(self, xyz, ring=None) -> Rings:
        if ring is not None:
            return recover_rings(xyz, ring)
        if self.layout is not None:
            rings = recover_rings(xyz, layout=self.layout)
            if rings.layout is not None:
                return rings
            self.layout, self._seen = None, []  # another sensor: learn again
        rings = recover_rings(xyz)
        if rings.trusted and rings.layout is not None:
            self._seen.append(rings)
            if len(self._seen) >= self.learn:
                best = max(self._seen, key=lambda r: r.confidence)
                self.layout = best.layout
        return rings
