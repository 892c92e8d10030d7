"""A rig: one sensor as mounted on one vehicle, learnt from a few of its normal sweeps.

A single sweep of an unknown rig cannot tell the vehicle's own body from a blockage, nor a laser
that never fires on this unit from one that died. A :class:`Rig` holds what the rig's normal
sweeps show, so that a verdict is about the rig as it is mounted:

* the sensor (a catalogue key of :mod:`jaxfault.sensors` when its table matched);
* the ring layout (:class:`jaxfault.rings.RingLayout`: the lasers' cones, the point order,
  the tilt), which numbers the rings of later sweeps that come without a ring field;
* the mount: spin axis (tilt), upside down or not, height above the ground;
* the static mask: firing-grid cells (ring x azimuth sector) that do not return on any of the
  normal sweeps (the vehicle's body, a second unit, brackets; a laser that never fires);
* the baseline occupancy of each cell (the median share of its slots that return) with its
  spread over the sweeps, and each ring's typical level.

:meth:`Rig.relative` turns a sweep's measured cells into what the model reads against this
rig: a masked cell shows at least its ring's typical occupancy on this sweep (its emptiness is
the rig's, not evidence), a ring that returns sparsely on every normal sweep is scaled to a
dense ring's level, and a laser that never returns is left out of the grid. Every number the
transform shows comes from the sweep itself (its own unmasked cells), so a fault on the sweep
(thinning, dead rings, a blocked sector outside the mask) stays in the grid.

``Rig.learn(clouds)`` learns one; ``save(path)`` / ``Rig.load(path)`` keep it as versioned
JSON; ``python -m jaxfault.rig learn`` is the command.
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Sequence

import numpy as np

from jaxfault.config import DataConfig
from jaxfault.grid import RingCells, returns_mask, ring_cells
from jaxfault.io import PointCloud
from jaxfault.rig.errors import RigError
from jaxfault.rig.layout import check_field, field_layout, rings_for_learning
from jaxfault.rig.mount import Mount, measure_mount
from jaxfault.rings import RingLayout, Rings, follow_layout, recover_rings
from jaxfault.sensors import CATALOGUE, by_name

__all__ = ["FORMAT", "VERSION", "Mount", "Rig", "RigError", "field_layout"]

FORMAT = "jaxfault-rig"
VERSION = 1
# A cell is in the static mask when less than this share of its slots return on every normal
# sweep the rig was learnt from: nothing comes back there on this rig.
MASK_OCCUPANCY = 0.05
# A dense ring returns about this share of its slots on a normal sweep (the simulated units'
# normal, which the model learnt); a ring of the rig that returns less on its normal sweeps is
# scaled up to it (a sparse 128-beam unit's weak lasers, an open scene's upper rings).
DENSE_LEVEL = 0.8


@dataclasses.dataclass(frozen=True)
class Rig:
    """One sensor as mounted on one vehicle (module docstring).

    Attributes:
      sensor: catalogue key of the matched sensor, or None (then only what was measured).
      n_rings: ring ids of the rig, 0 .. n_rings - 1 (the ring field's ids where the normal
        sweeps had one, else the recovered ones).
      sectors: azimuth sectors of the cells (the model's grid).
      firings: firings per turn measured on the normal sweeps.
      layout: the ring layout that numbers ring-less sweeps with the rig's ids (None where it
        could not be learnt).
      mount: :class:`Mount`.
      mask: bool (R, S), cells that returned on none of the normal sweeps.
      baseline: float (R, S), median share of each cell's slots that return.
      spread: float (R, S), the standard deviation of that share over the sweeps (0 for one).
      level: float (R,), each ring's median share over its unmasked cells (0: never returns).
      sweeps: how many normal sweeps it was learnt from.
      ring_field: whether they carried a ring field.
    """

    sensor: str | None
    n_rings: int
    sectors: int
    firings: int
    layout: RingLayout | None
    mount: Mount
    mask: np.ndarray
    baseline: np.ndarray
    spread: np.ndarray
    level: np.ndarray
    sweeps: int
    ring_field: bool

    # --- learning -------------------------------------------------------------------------

    @classmethod
    def learn(
        cls,
        clouds: Sequence[PointCloud],
        data: DataConfig | None = None,
        *,
        drop_ring: bool = False,
        sensor: str | None = None,
        skipped: list[tuple[int, str]] | None = None,
    ) -> Rig:
        """Learns a rig from one or more normal sweeps of it.

        Args:
          clouds: raw sweeps (their ring field used unless `drop_ring`).
          data: the model's data config (the grid's sectors, the no-return range; default
            :class:`jaxfault.config.DataConfig`'s).
          drop_ring: learn as if the sweeps had no ring field.
          sensor: the catalogue key, where the user knows it (else the matched table's).
          skipped: where given, a sweep without returns or whose rings cannot be recovered (a
            capture's last partial turn, say) is left out and ``(its index, why)`` appended
            here, as long as another sweep remains; without it such a sweep is an error.

        Raises:
          RigError: no sweep (or none left), a sweep without returns, rings that cannot be
            recovered, sweeps of different sensors, or an unknown `sensor`.
        """
        data = DataConfig() if data is None else data
        if not clouds:
            raise RigError("a rig is learnt from at least one normal sweep; none given")
        if sensor is not None and sensor not in CATALOGUE:
            raise RigError(f"unknown sensor {sensor!r}; known: {', '.join(CATALOGUE)}")
        sectors = data.grid.sectors
        measured, used, layout, matched, n_rings = [], [], None, None, 0

        def leave_out(i: int, reason: str) -> None:
            if skipped is None:
                raise RigError(reason)
            skipped.append((i, reason))

        for i, cloud in enumerate(clouds):
            xyz = np.asarray(cloud.xyz, np.float64)
            keep = returns_mask(xyz, data.grid_min_range)
            if np.count_nonzero(keep) < 32:
                leave_out(i, f"sweep {i} holds {np.count_nonzero(keep)} returns: no rig in it")
                continue
            field = None if drop_ring else cloud.ring
            rings = rings_for_learning(xyz, field, layout)
            if not rings.trusted:
                leave_out(i, f"sweep {i}: its rings cannot be recovered ({rings.describe()})")
                continue
            if field is not None:
                if layout is None:
                    layout = field_layout(xyz, keep, rings)
            elif layout is None:
                layout = rings.layout
            matched = matched or rings.sensor or (layout.sensor if layout is not None else None)
            n_rings = max(n_rings, rings.n_rings)
            levelled = rings.level(xyz)  # a unit tilted in the sweep's frame: in its own
            measured.append(
                ring_cells(np.compress(keep, levelled, axis=0), rings.ring[keep], sectors)
            )
            used.append(cloud)
        if not measured:  # every sweep left out (else the first one raised)
            raise RigError(f"no sweep to learn from: {skipped[-1][1]}")
        key = sensor or _catalogue_key(matched, max(c.n_rings for c in measured))
        if key is not None:
            # The unit's lasers, also those that saw nothing on the reference (an open scene's
            # upper rings): a later sweep where they return is still this rig's.
            n_rings = max(n_rings, CATALOGUE[key].n_lasers)
        return cls.from_cells(
            measured,
            n_rings=n_rings,
            layout=layout,
            mount=measure_mount(used[0].xyz, layout, data.grid_min_range),
            sensor=key,
            ring_field=not drop_ring and all(c.ring is not None for c in used),
        )

    @classmethod
    def from_cells(
        cls,
        measured: Sequence[RingCells],
        *,
        n_rings: int | None = None,
        layout: RingLayout | None,
        mount: Mount | None = None,
        sensor: str | None = None,
        ring_field: bool = False,
    ) -> Rig:
        """The rig of normal sweeps already measured (their :class:`RingCells`, ring ids as
        `layout`'s or the field's): what a stream learns from its first frames. `n_rings` is
        the rings' own count (:attr:`jaxfault.rings.Rings.n_rings`: a table's lasers, a
        layout's cones), which a top laser that saw only sky does not lower; by default the
        highest ring id that returned, plus one.

        Raises:
          RigError: no sweep, a sweep whose firing step cannot be measured, or sweeps of
            different rates.
        """
        if not measured:
            raise RigError("a rig is learnt from at least one normal sweep; none given")
        for i, cells in enumerate(measured):
            if cells.firings == 0 or cells.n_rings == 0:
                raise RigError(f"sweep {i}: its firing step cannot be measured")
        sectors = measured[0].counts.shape[1]
        if any(c.counts.shape[1] != sectors for c in measured):
            raise RigError("the sweeps' cells have different sectors")
        n_rings = max([c.n_rings for c in measured] + [n_rings or 0])
        occupancy = np.stack([_occupancy(c, n_rings) for c in measured])
        firings = [c.firings for c in measured]
        if max(firings) > 1.2 * min(firings):
            raise RigError(f"the sweeps are of different sensors or rates (firings {firings})")
        mask = np.all(occupancy < MASK_OCCUPANCY, axis=0)
        baseline = np.median(occupancy, axis=0)
        level = np.array(
            [np.median(baseline[r, ~mask[r]]) if (~mask[r]).any() else 0.0 for r in range(n_rings)]
        )
        return cls(
            sensor=sensor,
            n_rings=n_rings,
            sectors=sectors,
            firings=int(np.median(firings)),
            layout=layout,
            mount=Mount() if mount is None else mount,
            mask=mask,
            baseline=baseline.astype(np.float32),
            spread=occupancy.std(axis=0).astype(np.float32),
            level=level.astype(np.float32),
            sweeps=len(measured),
            ring_field=ring_field,
        )

    # --- use ------------------------------------------------------------------------------

    @property
    def absent(self) -> np.ndarray:
        """bool (R,): rings with no return on any normal sweep (lasers that never fire)."""
        return self.mask.all(axis=1)

    def rings(self, xyz, ring=None) -> Rings:
        """A sweep's rings with this rig's ids.

        Args:
          xyz: (N, 3) one raw sweep in the sensor frame, metres, in its source's order.
          ring: (N,) its ring field, if any: used as it is, once checked to number the lasers
            as the rig does (else RigError).

        Returns:
          The field's :class:`Rings`, else the sweep numbered by the learnt layout, else (a
          rig without one, learnt without a ring field) rings recovered from the sweep alone.

        Raises:
          RigError: the field numbers the lasers otherwise than the rig; the sweep has no
            field and the rig's ids are a field's that no layout can reproduce; the sweep's
            lasers are not the rig's (another sensor).
        """
        if ring is not None:
            found = recover_rings(xyz, ring)
            check_field(xyz, found, self.layout)
            return found
        if self.layout is None:
            if self.ring_field:
                raise RigError(
                    "this rig's ring ids are a ring field's that its layout cannot reproduce "
                    "(ids not in elevation order): learn it with --drop-ring for ring-less sweeps"
                )
            return recover_rings(xyz)
        found = recover_rings(xyz, layout=self.layout)
        if found.layout is self.layout or found.n_rings == 0:
            return found
        # The sweep's own cones disagree with the layout's. A catalogue match of another model
        # is another sensor; as many trusted rings, in elevation order, are the rig's (a
        # two-block unit's scan lines bend with the scene); else (a fault: dead lasers,
        # removed structures, thinning that splits a near-range unit's cones) each return
        # takes the layout's nearest cone, so that the ids stay the rig's and the fault is
        # judged, not refused. (A count of cones, or how many returns lie on the layout's, is
        # no test of the sensor here: thinning a dome unit's sweep shifts both.)
        mine = CATALOGUE[self.sensor].name if self.sensor in CATALOGUE else None
        followed = None
        if found.n_rings != self.n_rings or not found.trusted:
            followed = follow_layout(xyz, self.layout)
        if found.sensor is not None and mine is not None and found.sensor != mine:
            raise RigError(
                f"the sweep's lasers are not the rig's ({found.describe()}): another sensor?"
            )
        return found if followed is None else followed

    def check(self, cells: RingCells) -> None:
        """RigError unless `cells` can be judged against this rig (ring ids and sectors)."""
        if cells.counts.shape[1] != self.sectors:
            raise RigError(
                f"the rig has {self.sectors} sectors, the model's grid {cells.counts.shape[1]}"
            )
        if cells.n_rings > self.n_rings:
            raise RigError(
                f"the sweep has {cells.n_rings} rings, the rig {self.n_rings}: another sensor"
            )

    def relative(self, cells: RingCells) -> RingCells:
        """A sweep's cells as the model reads them against this rig (module docstring).

        Args:
          cells: the sweep's :class:`RingCells`, ring ids as the rig's.

        Returns:
          :class:`RingCells` of the rig's present rings (absent lasers left out), with masked
          cells at least the ring's typical occupancy and gap rates on this sweep, and sparse
          rings scaled to :data:`DENSE_LEVEL`.

        Raises:
          RigError: the sweep does not fit the rig (:meth:`check`).
        """
        self.check(cells)
        if cells.firings == 0:
            return cells
        per_cell = cells.firings / self.sectors
        occupancy = _occupancy(cells, self.n_rings)
        returned = np.maximum(_pad(cells.counts, self.n_rings), 1.0)
        rates = [_pad(g, self.n_rings) / returned for g in (cells.short_gaps, cells.medium_gaps)]
        occupancy = np.minimum(occupancy * _gain(self.level)[:, None], 1.0)
        present = ~self.absent
        # The sweep's own typical value of each ring over its unmasked cells, never the rig's:
        # a thinned or dead ring stays thinned or dead in its masked cells too.
        masked = self.mask & present[:, None]
        if masked.any():
            fill = _live_median(occupancy, masked)
            occupancy = np.where(masked, np.maximum(occupancy, fill[:, None]), occupancy)
            rates = [np.where(masked, _live_median(rate, masked)[:, None], rate) for rate in rates]
        counts = occupancy[present] * per_cell
        kept = np.maximum(counts, 1.0)
        return RingCells(
            counts,
            rates[0][present] * kept,
            rates[1][present] * kept,
            _pad(cells.long_gaps, self.n_rings)[present],
            cells.firings,
            int(np.count_nonzero(present)),
            cells.returns_per_firing,
        )

    def tables(self, rows: int = 256) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(mask bool[rows, S], gain float64[rows], present bool[rows])``: what
        :meth:`relative` applies, padded to `rows` ring ids (the traced grid's
        :data:`jaxfault.grid.MAX_RINGS`), for :func:`jaxfault.grid.grid_features_jnp` and the
        exported artifact."""
        if self.n_rings > rows:
            raise RigError(f"the rig has {self.n_rings} rings, the traced grid counts {rows}")
        mask = np.zeros((rows, self.sectors), bool)
        gain = np.ones(rows)
        present = np.zeros(rows, bool)
        mask[: self.n_rings] = self.mask & ~self.absent[:, None]
        gain[: self.n_rings] = _gain(self.level)
        present[: self.n_rings] = ~self.absent
        return mask, gain, present

    # --- people ---------------------------------------------------------------------------

    def summary(self) -> dict:
        """What the rig holds, for a report (JSON-ready)."""
        sensor = CATALOGUE[self.sensor] if self.sensor in CATALOGUE else None
        return {
            "sensor": self.sensor,
            "sensor_name": sensor.name if sensor else None,
            "lasers": sensor.n_lasers if sensor else None,
            "rings": self.n_rings,
            "absent_rings": [int(r) for r in np.flatnonzero(self.absent)],
            "ring_layout": None if self.layout is None else self.layout.source,
            "firings": self.firings,
            "masked_share": round(float(self.mask.mean()), 4),
            "mount": {
                "tilt_deg": round(self.mount.tilt_deg, 2),
                "upside_down": self.mount.upside_down,
                "height_m": None if self.mount.height is None else round(self.mount.height, 2),
            },
            "sweeps": self.sweeps,
            "ring_field": self.ring_field,
        }

    def describe(self) -> str:
        """A few lines for people: sensor, rings, mount, masked share of cells."""
        s = self.summary()
        name = f"{s['sensor_name']} ({s['sensor']})" if s["sensor"] else "no catalogue match"
        lasers = f" of {s['lasers']} lasers" if s["lasers"] else ""
        absent = f", never returning: {s['absent_rings']}" if s["absent_rings"] else ""
        mount = s["mount"]
        height = "unknown" if mount["height_m"] is None else f"{mount['height_m']:.2f} m"
        return "\n".join([
            f"sensor: {name}",
            f"rings: {s['rings']}{lasers}, layout {s['ring_layout'] or 'none'}"
            f"{' (ring field)' if s['ring_field'] else ''}{absent}",
            f"mount: tilt {mount['tilt_deg']:.1f} deg, "
            f"{'upside down' if mount['upside_down'] else 'upright'}, height {height}",
            f"static mask: {100 * s['masked_share']:.1f} % of {self.n_rings} x {self.sectors} "
            f"cells, learnt from {s['sweeps']} sweep{'s' * (s['sweeps'] != 1)}",
        ])  # fmt: skip

    # --- files (jaxfault.rig.store) -----------------------------------------------------

    def to_json(self) -> dict:
        """The rig as a JSON-ready dict (format :data:`FORMAT`, version :data:`VERSION`)."""
        from jaxfault.rig.store import to_json

        return to_json(self)

    @classmethod
    def from_json(cls, doc: dict) -> Rig:
        """The rig of :meth:`to_json`'s dict. Raises RigError for another format, a newer
        version or a corrupt document."""
        from jaxfault.rig.store import from_json

        return from_json(doc)

    def save(self, path: str | os.PathLike) -> None:
        """Writes the rig as JSON (atomically: a half-written file never replaces a rig)."""
        from jaxfault.rig.store import save

        save(self, path)

    @classmethod
    def load(cls, path: str | os.PathLike, *, sensor: str | None = None) -> Rig:
        """Reads a rig file; with `sensor`, RigError unless the rig is of that sensor.

        Raises:
          RigError: a missing, unreadable or corrupt file, another format, a newer version,
            or a rig of another sensor than `sensor`.
        """
        from jaxfault.rig.store import load

        return load(path, sensor=sensor)


def _live_median(values: np.ndarray, masked: np.ndarray) -> np.ndarray:
    """(R,) each row's median over its unmasked entries (0 for a row with none)."""
    live = ~masked
    k = live.sum(axis=1)
    ordered = np.sort(np.where(live, values, np.inf), axis=1)
    rows = np.arange(len(values))
    low = ordered[rows, np.maximum(k - 1, 0) // 2]
    high = ordered[rows, np.minimum(k // 2, values.shape[1] - 1)]
    return np.where(k > 0, (low + high) / 2.0, 0.0)


def _gain(level: np.ndarray) -> np.ndarray:
    """Each ring's scale: sparse rings (level below :data:`DENSE_LEVEL`) up to it, others 1."""
    return np.maximum(1.0, DENSE_LEVEL / np.maximum(np.asarray(level, np.float64), 1e-3))


def _catalogue_key(name: str | None, n_rings: int) -> str | None:
    """The catalogue key of the sensor ring recovery matched (by its model name, the entry
    with as many lasers where several share the name)."""
    if name is None:
        return None
    entries = [s for s in CATALOGUE.values() if s.name == name]
    same = [s for s in entries if s.n_lasers == n_rings]
    entry = (same or entries or [by_name(name)])[0]
    return None if entry is None else entry.key


def _occupancy(cells: RingCells, n_rings: int) -> np.ndarray:
    """(n_rings, S) share of each cell's slots that return (rings the sweep lacks: 0)."""
    return cells.occupancy(n_rings)


def _pad(values: np.ndarray, n_rings: int) -> np.ndarray:
    out = np.zeros((n_rings, values.shape[1]), np.float64)
    out[: len(values)] = values
    return out
