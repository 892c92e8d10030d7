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
"""

from __future__ import annotations

import dataclasses
import functools

import numpy as np
from scipy.signal import find_peaks

from jaxfault.geometry import azimuth, ranges, spread_sample
from jaxfault.sensors import CATALOGUE

__all__ = [
    "MIN_CONFIDENCE",
    "OFFSET_SECTORS",
    "RingLayout",
    "RingTracker",
    "Rings",
    "azimuth",
    "elevation_deg",
    "ranges",
    "recover_rings",
    "ring_accuracy",
]

MIN_CONFIDENCE = 0.8  # below this share of far returns on their cone, rings are not trusted
NO_RETURN = 0.05  # points nearer the origin than this (m) are no-return placeholders
_FAR = 3.0  # horizontal distance (m) beyond which a cone is sharp (parallax, deskew small)
_BIN = 0.01  # elevation histogram bin, degrees
OFFSET_SECTORS = 36  # azimuth sectors of a sweep's elevation offsets (RingLayout.sector_offsets)
_MAX_LASERS = 256


def label_order(labels: np.ndarray) -> np.ndarray:
    """The stable order of integer labels (ring or line ids): numpy's radix sort where they
    fit 16 bits (a few passes over the array), else its stable sort."""
    small = len(labels) and -(2**15) <= labels.min() and labels.max() < 2**15
    return np.argsort(labels.astype(np.int16) if small else labels, kind="stable")


def elevation_deg(xyz) -> np.ndarray:
    """(N,) elevation of each point above the sensor's horizontal plane, degrees."""
    xyz = np.asarray(xyz, np.float64).reshape(-1, 3)
    return np.degrees(np.arctan2(xyz[:, 2], np.hypot(xyz[:, 0], xyz[:, 1])))


@dataclasses.dataclass(frozen=True)
class RingLayout:
    """What a sweep taught about its sensor's rings; pass it back to keep later sweeps' ring
    ids the same.

    Attributes:
      source: ``blocks``, ``scanlines``, ``firings``, ``table`` or ``geometry``.
      centres: (R,) elevation of each ring's cone, degrees, ascending (NaN for a ring seen
        dead); ring ids index it.
      period: points per block (``blocks``) or lasers per firing (``firings``), else 0.
      slot_ring: (period,) ring of each slot of a block or of the firing order.
      sensor: the matched sensor preset's name, or None.
      rotation: (3, 3) the turn that brings a tilted unit's spin axis onto z, or None.
      origin_z: the height of the lasers' cone apex in the (turned) frame, metres, where the
        sweep measured it (a later sweep of the same mount need not search it again).
      sector_offsets: (S,) the elevation offset of each azimuth sector on the sweep that
        taught the cones (degrees; what is left of the mount's tilt and the lasers' own
        offsets), where the cones were found from elevations: a later sweep of the same
        mount whose own offsets do not bring its returns onto the cones is tried with these.
    """

    source: str
    centres: np.ndarray
    period: int = 0
    slot_ring: np.ndarray | None = None
    sensor: str | None = None
    rotation: np.ndarray | None = None
    origin_z: float | None = None
    sector_offsets: np.ndarray | None = None

    @property
    def n_rings(self) -> int:
        return len(self.centres)


@dataclasses.dataclass(frozen=True)
class Rings:
    """Recovered rings of one sweep.

    Attributes:
      ring: int32 (N,) ring of every point (no-returns included: their ids mean nothing).
      n_rings: ring ids are in [0, n_rings); ids without returns are dead lasers.
      source: ``field``, ``blocks``, ``scanlines``, ``firings``, ``table``, ``geometry`` or
        ``none`` (no returns to learn from).
      confidence: share of far returns on their ring's cone, in [0, 1] (1 for a ring field).
      sensor: the matched preset's name, or None.
      layout: what a later sweep of the same sensor can reuse (None for a field).
      rotation: (3, 3) the turn that brings the spin axis of a unit tilted in the sweep's
        frame onto z, where a ring field showed it (the layout's otherwise), or None.
    """

    ring: np.ndarray
    n_rings: int
    source: str
    confidence: float
    sensor: str | None = None
    layout: RingLayout | None = None
    rotation: np.ndarray | None = None

    @property
    def trusted(self) -> bool:
        return self.confidence >= MIN_CONFIDENCE

    def level(self, xyz) -> np.ndarray:
        """`xyz` (N, 3, metres, the frame these rings were found in) in the unit's own frame:
        turned by :attr:`turn` where the rings were found in a tilted frame (a vehicle-frame
        cloud), else `xyz` itself. The model's points and the firing grid are measured
        there, as a driver's sensor frame has them (in a tilted frame every cone's azimuths
        bunch on one side). Floating point in, the same dtype out."""
        xyz = np.asarray(xyz)
        if self.turn is None:
            return xyz
        dtype = np.result_type(xyz.dtype, np.float32)
        return (xyz @ np.asarray(self.turn, np.float64).T).astype(dtype)

    @property
    def turn(self) -> np.ndarray | None:
        """(3, 3) the rotation :meth:`level` applies (the field's, else the layout's), or None
        for a unit level in its sweep's frame."""
        if self.rotation is not None:
            return self.rotation
        return None if self.layout is None else self.layout.rotation

    def to_dict(self) -> dict:
        """The summary a stream line or a report carries."""
        return {"source": self.source, "n_rings": self.n_rings,
                "confidence": round(float(self.confidence), 4), "sensor": self.sensor,
                "trusted": self.trusted}  # fmt: skip

    def describe(self) -> str:
        """One line for people: where the rings came from, how sure, which sensor."""
        text = f"{self.n_rings} rings from {self.source}, confidence {self.confidence:.2f}"
        if self.sensor:
            text += f", sensor {self.sensor}"
        if not self.trusted:
            text += " (not trusted)"
        return text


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
        rotation = None if levelled else _field_rotation(xyz, ring)
        return Rings(ring, int(ring.max()) + 1 if n else 0, "field", 1.0, rotation=rotation)
    if layout is not None:
        return _with_layout(xyz, layout)
    sweep = _Sweep(xyz)
    if sweep.n_returns < 32:
        return Rings(np.zeros(n, np.int32), 0, "none", 0.0)
    geometry = _geometry(sweep)
    # The apex height judged before the sectors' offsets suits units whose lasers sit at
    # several heights (an HDL-64E's two blocks); after them, a tilted frame. The surer wins.
    other = _Sweep(xyz, apex_first=True)
    if other.origin_z != sweep.origin_z:
        alternative = _geometry(other)
        if alternative.confidence > geometry.confidence:
            sweep, geometry = other, alternative
    candidates = [geometry]
    for method in (_blocks, _scanlines, _firings):
        found = method(sweep, geometry)
        if found is not None:
            candidates.append(found)
    # A layout found in the point order is checked by its own structure (a block that
    # repeats, a turn per line, one firing order): it wins unless geometry is far surer.
    ordered = [r for r in candidates[1:] if r.confidence >= geometry.confidence - 0.1]
    best = ordered[0] if ordered else geometry  # blocks, then scan lines, then firings
    table = _match_table(sweep, best)
    best = table if table is not None else best
    # Rings found from the point order are sure of their ids whatever the mount, but ranked
    # by elevation in a tilted frame they come out of order: a tilt their cones show.
    ordered_ids = best.source in ("blocks", "scanlines", "firings")
    leaning = not levelled and ordered_ids and _ring_tilt(sweep, best) >= 1.0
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


def _field_rotation(xyz: np.ndarray, ring: np.ndarray) -> np.ndarray | None:
    """The turn onto z of the spin axis that a ring field shows (:func:`_cone_axis` on the far
    returns), where it leans by 0.5 degree or more (a unit tilted in a vehicle-frame cloud;
    0.00-0.30 degree on level sweeps), else None."""
    r = ranges(xyz)
    far = spread_sample(np.flatnonzero(r > _FAR))
    if len(far) < 1000 or ring[far].min() < 0:
        return None
    axis = _cone_axis(xyz[far] / r[far, None], ring[far])
    if np.degrees(np.arccos(np.clip(axis[2], -1.0, 1.0))) < 0.5:
        return None
    return _rotation_to_z(axis)


def _untilted(xyz: np.ndarray) -> tuple[Rings, float] | None:
    """Rings of a unit whose spin axis is not the frame's z (a tilted or upside-down unit in
    a vehicle-frame cloud). The directions first give the axis as the band they form round it
    (:func:`_band_axis`), sharpened on the cones of the far returns (:func:`_sharpest_axis`);
    then, up to three times, the rings found in the turned cloud refine it
    (:func:`_cone_axis`). Returns the surest rings found and the tilt (degrees) of the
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
            far = r[returns] > _FAR
            if np.count_nonzero(far) < min(2000, 0.2 * len(u)):  # indoors: every return
                far[:] = True
            # A dome's directions fill a half sphere round its axis, not a band: their
            # mean points along it. The start whose cones come out sharper wins.
            starts = [_band_axis(u), np.mean(u, axis=0)]
            if np.linalg.norm(starts[1]) < 0.3:
                starts.pop()
            sharpest = [_sharpest_axis(u[far], a / np.linalg.norm(a)) for a in starts]
            axis = max(sharpest, key=lambda scored: scored[0])[1]
        else:
            axis = _cone_axis(u, ring[returns])
        rotation = _rotation_to_z(axis) @ rotation
        found = recover_rings(xyz @ rotation.T, levelled=True)
        ring = found.ring
        if best is None or found.confidence > best.confidence:
            best, best_rotation = found, rotation
        if np.degrees(np.arccos(np.clip(axis[2], -1.0, 1.0))) < 0.05:
            break
    tilt = float(np.degrees(np.arccos(np.clip(best_rotation[2, 2], -1.0, 1.0))))
    layout = dataclasses.replace(best.layout, rotation=best_rotation) if best.layout else None
    return dataclasses.replace(best, layout=layout), tilt


def _ring_tilt(sweep: _Sweep, found: Rings) -> float:
    """How far (degrees) the cones of `found`'s rings lean: the amplitude of the one sinusoid
    in azimuth that every ring's far-return elevations share (least squares, each ring about
    its own mean). About 0 on a level unit; the tilt on a unit tilted in its frame."""
    pick = spread_sample(np.flatnonzero(sweep.far))
    if len(pick) < 100:
        return 0.0
    ring = found.ring[pick].astype(np.int64)
    n = int(ring.max()) + 1
    counts = np.maximum(np.bincount(ring, minlength=n), 1)
    a = sweep.azimuth[pick]
    columns = np.stack([np.cos(a), np.sin(a), sweep.elevation_at(pick)], axis=1)
    means = np.stack([np.bincount(ring, c, n) for c in columns.T], axis=1) / counts[:, None]
    centred = columns - means[ring]
    fit, *_ = np.linalg.lstsq(centred[:, :2], centred[:, 2], rcond=None)
    return float(np.hypot(*fit))


def _band_axis(u: np.ndarray) -> np.ndarray:
    """The spin axis from return directions `u` (N, 3) alone: a spinning lidar's directions
    form a band round its axis, so the axis is the direction of least variance (each azimuth
    sector weighted alike, so that an open side does not tilt the band)."""
    azimuth = np.arctan2(u[:, 1], u[:, 0])
    sector = ((azimuth + np.pi) / (2 * np.pi) * 36).astype(np.int64) % 36
    weight = 1.0 / np.bincount(sector, minlength=36)[sector]
    mean = (weight[:, None] * u).sum(0) / weight.sum()
    centred = u - mean
    _, vectors = np.linalg.eigh((weight[:, None] * centred).T @ centred)
    return vectors[:, 0] * (1.0 if vectors[2, 0] >= 0 else -1.0)


def _sharpest_axis(u: np.ndarray, axis: np.ndarray) -> tuple[float, np.ndarray]:
    """The spin axis near `axis` about which the directions `u` (N, 3) of far returns fall on
    the sharpest cones: the one whose elevation histogram (0.02 degree bins) has the largest
    sum of squares, searched on grids of tilts round `axis`, from 6 degrees in 1 degree steps
    down to 0.04 in 0.01. Returns that sum and the axis. The band the directions form leans
    by a few degrees towards what the scene holds (sky on the side the unit tilts up, ground
    on the other), which merges cones under a degree apart; the cones themselves are what a
    spinning lidar draws."""
    if len(u) > 20000:  # a subsample that does not depend on the point order
        u = u[np.lexsort((u[:, 1], u[:, 0], u[:, 2]))[:: len(u) // 20000 + 1]]

    def sharpness(candidate: np.ndarray) -> float:
        el = np.degrees(np.arcsin(np.clip(u @ candidate, -1.0, 1.0)))
        counts = np.bincount(((el + 91.0) / 0.02).astype(np.int64))
        return float(np.dot(counts, counts))

    for span, step in ((6.0, 1.0), (1.0, 0.2), (0.2, 0.04), (0.04, 0.01)):
        side = np.cross(axis, [1.0, 0.0, 0.0] if abs(axis[0]) < 0.9 else [0.0, 1.0, 0.0])
        side /= np.linalg.norm(side)
        other = np.cross(axis, side)
        turns = np.radians(np.arange(-span, span + 1e-9, step))
        grid = axis + turns[:, None, None] * side + turns[None, :, None] * other
        grid = grid.reshape(-1, 3) / np.linalg.norm(grid.reshape(-1, 3), axis=1, keepdims=True)
        scores = [sharpness(c) for c in grid]
        axis = grid[int(np.argmax(scores))]
    return max(scores), axis * (1.0 if axis[2] >= 0 else -1.0)


def _cone_axis(u: np.ndarray, ring: np.ndarray) -> np.ndarray:
    """The spin axis from return directions and their rings: the direction along which the
    returns of one ring vary least (pooled within-ring scatter, smallest eigenvalue)."""
    r = ring.astype(np.int64)
    n = int(r.max()) + 1
    counts = np.bincount(r, minlength=n).astype(np.float64)
    means = np.stack([np.bincount(r, u[:, j], n) for j in range(3)], 1)
    centred = u - (means / np.maximum(counts, 1.0)[:, None])[r]
    _, vectors = np.linalg.eigh(centred.T @ centred)
    return vectors[:, 0] * (1.0 if vectors[2, 0] >= 0 else -1.0)


def _rotation_to_z(axis: np.ndarray) -> np.ndarray:
    """The rotation taking unit vector `axis` (upper hemisphere) onto +z (Rodrigues)."""
    z = np.array([0.0, 0.0, 1.0])
    v = np.cross(axis, z)
    sin, cos = np.linalg.norm(v), float(np.dot(axis, z))
    if sin < 1e-12:
        return np.eye(3)
    k = v / sin
    cross = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + sin * cross + (1 - cos) * cross @ cross


def ring_accuracy(recovered, true) -> float:
    """Share of points whose recovered ring is right, up to one constant shift of the ids
    (a sensor whose lowest laser saw nothing numbers its rings from the next one)."""
    recovered, true = np.asarray(recovered, np.int64), np.asarray(true, np.int64)
    if len(true) == 0:
        return 1.0
    _, counts = np.unique(recovered - true, return_counts=True)
    return float(counts.max() / len(true))


class _Sweep:
    """A raw sweep's per-point angles, computed once (azimuths when first asked for: a sweep
    followed by its firing blocks never needs them)."""

    def __init__(self, xyz: np.ndarray, apex_first: bool = False, origin_z: float | None = None):
        self.xyz = xyz
        self.n = len(xyz)
        self.returns = ranges(xyz) >= NO_RETURN
        self.n_returns = int(np.count_nonzero(self.returns))
        self.h = np.hypot(xyz[:, 0], xyz[:, 1])
        far = self.returns & (self.h > _FAR)
        if np.count_nonzero(far) < min(2000, 0.2 * self.n_returns):  # indoors: every return
            far = self.returns
        self.far = far
        self.offsets: np.ndarray | None = None
        if origin_z is not None:  # known from an earlier sweep of the same mount
            self.origin_z = float(origin_z)  # the elevations when first asked for
            return
        # The cone apex's height, judged on elevations already freed of the sectors' offsets
        # (a tilt smears the cones too, and a shifted apex must not be asked to undo it).
        self.origin_z = 0.0
        self.elevation = self._elevation()
        offsets = np.zeros(OFFSET_SECTORS) if apex_first else _sector_offsets(self)
        self.origin_z = _origin_height(
            xyz[self.returns], self.h[self.returns], _offset_at(self, offsets)[self.returns]
        )
        if self.origin_z:
            self.elevation = self._elevation()
            self.offsets = None

    def _elevation(self, idx=slice(None)) -> np.ndarray:
        """Degrees above the plane through the cone apex (``origin_z`` above the origin), of
        the points `idx`."""
        z = self.xyz[idx, 2] - self.origin_z if self.origin_z else self.xyz[idx, 2]
        return np.degrees(np.arctan2(z, np.maximum(self.h[idx], 1e-9)))

    @functools.cached_property
    def elevation(self) -> np.ndarray:
        return self._elevation()

    def elevation_at(self, idx: np.ndarray) -> np.ndarray:
        """The elevations of the points `idx` (indices), without computing the others'."""
        known = self.__dict__.get("elevation")
        return known[idx] if known is not None else self._elevation(idx)

    @functools.cached_property
    def azimuth(self) -> np.ndarray:
        return azimuth(self.xyz)

    @functools.cached_property
    def sector(self) -> np.ndarray:
        return np.minimum(
            (self.azimuth / (2 * np.pi) * OFFSET_SECTORS).astype(np.int64), OFFSET_SECTORS - 1
        )


# --------------------------------------------------------------------------- geometry


def _origin_height(xyz: np.ndarray, h: np.ndarray, offset: np.ndarray) -> float:
    """Height (m) of the lasers' cone apex above the frame's origin: frames often sit a few
    centimetres off the optical centre (Ouster's sensor frame is 36 mm above its lidar
    frame), which bends near returns off their cone. The offset, within +-0.1 m in 5 mm
    steps, that makes the elevation histogram of returns 1-20 m out sharpest."""
    pick = (h > 1.0) & (h < 20.0)
    if np.count_nonzero(pick) < 200:
        return 0.0
    z, hh, off = xyz[pick, 2], h[pick], offset[pick]
    if len(z) > 8000:  # a subsample that does not depend on the point order
        order = np.lexsort((z, hh))[:: len(z) // 8000 + 1]
        z, hh, off = z[order], hh[order], off[order]

    def sharpness(dz: float) -> float:
        el = np.degrees(np.arctan2(z - dz, hh)) - off
        counts = np.bincount(((el + 91.0) / 0.02).astype(np.int64))
        return float(np.dot(counts, counts))

    def best_of(candidates) -> tuple[float, float]:
        best, best_score = 0.0, -np.inf
        for dz in candidates:  # the smallest offset among near-equal scores
            score = sharpness(float(dz))
            if score > best_score * (1.0 + 1e-3) or (abs(dz) < abs(best) and score >= best_score):
                best, best_score = float(dz), max(score, best_score)
        return best, best_score

    coarse, _ = best_of(np.arange(-0.1, 0.1001, 0.02))
    fine, _ = best_of(np.clip(np.arange(coarse - 0.015, coarse + 0.0151, 0.005), -0.1, 0.1))
    return fine


def _geometry(sweep: _Sweep) -> Rings:
    offset = _sector_offsets(sweep)
    corrected = sweep.elevation - _offset_at(sweep, offset)
    centres = _cone_peaks(corrected[sweep.far])
    if sweep.far.sum() < sweep.n_returns:
        # Lasers that see only what is near (the floor round a unit on a bench, a ceiling)
        # leave no far cone: near peaks beyond the far ones' span count too.
        near = _cone_peaks(corrected[sweep.returns])
        if len(centres) >= 2:
            centres = _extend(centres, near)
        elif len(near) > len(centres):
            centres = near
    if len(centres) == 0:
        return Rings(np.zeros(sweep.n, np.int32), 0, "none", 0.0)
    picked = corrected[sweep.returns]
    for _ in range(2):  # refine: centre = mean of the returns within a third of the gap
        centres = np.sort(_cone_means(picked, centres))
    centres = _with_dead(centres)
    ring = _parallax(sweep, corrected, centres, _nearest(corrected, centres))
    layout = RingLayout("geometry", centres, sector_offsets=offset)
    confidence = _confidence(sweep, ring, centres, offset)
    if len(centres) > 128:  # no spinning lidar has more lasers: cones split by parallax
        confidence *= 128 / len(centres)
    if len(centres) < 4:  # a cloud whose cones were not found, not a unit with 1-3 lasers
        confidence = 0.0
    return Rings(ring, len(centres), "geometry", confidence, None, layout)


def _parallax(sweep: _Sweep, corrected, centres, ring) -> np.ndarray:
    """Rings refined for parallax: a laser whose origin sits off the frame's bends its cone as
    ``a + b / h`` (h the horizontal distance). Twice: fit (a, b) per ring on the returns 1 m
    out and beyond, then move each return to the ring, among its own and the two either
    side, that predicts its elevation best. Kept only where the fit explains more returns."""
    n = len(centres)
    if n < 3:
        return ring
    pick = sweep.returns & (sweep.h > 1.0)
    x, y = 1.0 / np.maximum(sweep.h, 1e-3), corrected
    before = _fit_share(ring, pick, x, y, n)
    best, best_share = ring, before[0]
    current = ring
    for _ in range(2):
        a, b = _fit_share(current, pick, x, y, n)[1:]
        options = np.clip(current[:, None] + np.arange(-2, 3)[None, :], 0, n - 1)
        predicted = a[options] + b[options] * np.minimum(x, 1.0)[:, None]
        error = np.where(np.isnan(predicted), np.inf, np.abs(predicted - y[:, None]))
        current = options[np.arange(len(y)), error.argmin(axis=1)].astype(np.int32)
        share = _fit_share(current, pick, x, y, n)[0]
        if share > best_share:
            best, best_share = current, share
    return best


def _fit_share(ring, pick, x, y, n):
    """(share of `pick` returns within a third of the local gap of their ring's a + b x fit,
    a (n,), b (n,)); rings without returns get NaN."""
    r = ring[pick].astype(np.int64)
    xs, ys = x[pick], y[pick]
    s1 = np.bincount(r, minlength=n).astype(np.float64)
    sx, sy = np.bincount(r, xs, n), np.bincount(r, ys, n)
    sxx, sxy = np.bincount(r, xs * xs, n), np.bincount(r, xs * ys, n)
    det = s1 * sxx - sx**2
    ok = (s1 >= 10) & (det > 1e-9 * np.maximum(s1, 1) ** 2)
    b = np.where(ok, (s1 * sxy - sx * sy) / np.where(ok, det, 1.0), 0.0)
    a = np.where(s1 > 0, (sy - b * sx) / np.maximum(s1, 1), np.nan)
    alive = np.flatnonzero(s1 > 0)
    if len(alive) < 2:
        return 0.0, a, b
    order = alive[np.argsort(a[alive])]
    gaps = np.diff(a[order])
    local = np.full(n, np.inf)
    local[order] = np.minimum(np.r_[gaps[0], gaps], np.r_[gaps, gaps[-1]])
    residual = ys - (a[r] + b[r] * xs)
    return float(np.mean(np.abs(residual) <= local[r] / 3.0)), a, b


def _extend(centres: np.ndarray, near: np.ndarray) -> np.ndarray:
    """The far cones extended by the near-return peaks beyond their span, outwards from each
    end, each at least 0.8 of the end's far gap from the last one kept (near returns bend a
    cone by parallax into several peaks; lasers do not crowd together past the far ones)."""
    out = list(centres)
    for side in (-1, 1):
        edge = centres[0] if side < 0 else centres[-1]
        gap = centres[1] - centres[0] if side < 0 else centres[-1] - centres[-2]
        beyond = np.sort(near[(near - edge) * side > 0.5 * gap] * side) * side
        last = edge
        for peak in beyond:
            if abs(peak - last) >= 0.8 * gap:
                out.append(float(peak))
                last = peak
    return np.sort(np.asarray(out))


def _offset_at(sweep: _Sweep, offset: np.ndarray) -> np.ndarray:
    """(N,) the sectors' elevation offsets at each point's azimuth, interpolated linearly
    between sector centres (a step per sector would leave a tilt's residual of up to half a
    sector's change, enough to merge an HDL-64E's lasers 0.09 degree apart)."""
    if not np.any(offset):
        return np.zeros(sweep.n)
    centres = (np.arange(OFFSET_SECTORS) + 0.5) * (2 * np.pi / OFFSET_SECTORS)
    return np.interp(sweep.azimuth, centres, offset, period=2 * np.pi)


def _sector_offsets(sweep: _Sweep) -> np.ndarray:
    """(S,) elevation offset of each azimuth sector, degrees: each sector's far-return
    elevation histogram is aligned with the previous one's (within 0.16 degree), walking round
    the turn from the densest; the walk's closing error is spread over it (cached)."""
    if sweep.offsets is not None:
        return sweep.offsets
    el, sector = sweep.elevation[sweep.far], sweep.sector[sweep.far]
    sweep.offsets = np.zeros(OFFSET_SECTORS)
    if len(el) < 100:
        return sweep.offsets
    low = float(el.min()) - 1.0
    bins = max(1, int((float(el.max()) + 1.0 - low) / 0.02))
    idx = np.clip(((el - low) / 0.02).astype(np.int64), 0, bins - 1)
    hist = np.bincount(sector * bins + idx, minlength=OFFSET_SECTORS * bins).reshape(
        OFFSET_SECTORS, bins
    )
    counts = hist.sum(axis=1)
    kernel = np.exp(-0.5 * (np.arange(-4, 5) / 2.0) ** 2)
    start = int(np.argmax(counts))
    walk = [(start + k) % OFFSET_SECTORS for k in range(OFFSET_SECTORS)]
    valid = [s for s in walk if counts[s] >= 30]
    if len(valid) < 4:
        return sweep.offsets
    hist = np.stack([np.convolve(h, kernel, mode="same") for h in hist.astype(np.float64)])
    pairs = np.array(valid + [start])
    prev, cur = hist[pairs[:-1]], hist[pairs[1:]]
    max_shift = 8  # bins of 0.02 degree
    scores = []
    for d in range(-max_shift, max_shift + 1):  # cur shifted down by d bins against prev
        if d >= 0:
            scores.append(np.sum(prev[:, : bins - d] * cur[:, d:], axis=1))
        else:
            scores.append(np.sum(prev[:, -d:] * cur[:, : bins + d], axis=1))
    relative = np.argmax(np.stack(scores, axis=1), axis=1) - max_shift
    total = np.cumsum(relative)
    closing = total[-1]  # back at the start: should be 0
    value = dict(zip(valid, np.r_[0, total[:-1]], strict=True))
    shift, last = np.zeros(OFFSET_SECTORS), 0.0
    for k, s in enumerate(walk):  # sectors with too few returns keep the previous one's
        last = value.get(s, last)
        shift[s] = last - closing * k / OFFSET_SECTORS
    offsets = shift * 0.02
    sweep.offsets = offsets - np.median(offsets)
    return sweep.offsets


def _cone_peaks(sample: np.ndarray) -> np.ndarray:
    """Elevations (degrees, ascending) of the lasers' cones in `sample`.

    A cone's width is not known in advance (a calibrated table gives sharp cones, parallax
    and deskewing wide ones): the histogram is smoothed at growing scales, and the finest
    scale whose peaks could be a sensor's lasers (at most 256, no two closer than 0.3 times
    the median gap) gives the cones."""
    if len(sample) == 0:
        return np.zeros(0)
    low, high = float(sample.min()) - 1.0, float(sample.max()) + 1.0
    bins = max(3, int((high - low) / _BIN))
    counts, edges = np.histogram(sample, bins=bins, range=(low, high))
    centres = np.zeros(0)
    for sigma in (2.0, 5.0, 15.0, 40.0):  # bins of 0.01 degree
        centres = _peaks_at(counts, edges, sigma)
        gaps = np.diff(centres)
        close = int(np.sum(gaps < 0.3 * np.median(gaps))) if len(gaps) >= 2 else 0
        # Sharp cones may show one close pair of a real table (the HDL-64E's 0.09 degree).
        if len(centres) <= _MAX_LASERS and close <= (1 if sigma == 2.0 else 0):
            break
    return centres


def _peaks_at(counts, edges, sigma: float) -> np.ndarray:
    half = int(3 * sigma)
    kernel = np.exp(-0.5 * (np.arange(-half, half + 1) / sigma) ** 2)
    kernel /= kernel.sum()
    smooth = np.convolve(counts, kernel, mode="same")
    # A peak must rise 4 sigma of Poisson noise (of the smoothed count) and a quarter of its
    # height above the deeper of the valleys to its neighbours.
    noise = np.sqrt(np.maximum(smooth, 1.0) * float(np.sum(kernel**2)))
    peaks, props = find_peaks(smooth, prominence=1e-9)
    keep = (props["prominences"] >= 4.0 * noise[peaks]) & (
        props["prominences"] >= 0.25 * smooth[peaks]
    )
    peaks = peaks[keep]
    if len(peaks) == 0:
        return np.zeros(0)
    heights = smooth[peaks]
    # A laser's cone holds at least a twentieth of a typical laser's returns.
    peaks = peaks[heights >= 0.05 * np.percentile(heights, 90)]
    return (edges[peaks] + edges[peaks + 1]) / 2.0


def _with_dead(centres: np.ndarray) -> np.ndarray:
    """Centres with interpolated entries inserted for dead lasers: a gap between peaks wider
    than 1.8 times each of the two gaps on either side of it holds round(gap / the widest of
    them) - 1 lasers (two on each side, so that a table whose gaps alternate, as the
    HDL-64E's do between 0.17 and 0.37 degree, shows no dead laser)."""
    if len(centres) < 4:
        return centres
    spacing = np.diff(centres)
    out = [centres[0]]
    for i in range(len(spacing)):
        if 0 < i < len(spacing) - 1:
            window = np.r_[spacing[max(0, i - 2) : i], spacing[i + 1 : i + 3]]
            reference = float(window.max())
            if spacing[i] > 1.8 * reference:
                missing = int(round(spacing[i] / reference)) - 1
                out.extend(centres[i] + spacing[i] * np.arange(1, missing + 1) / (missing + 1))
        out.append(centres[i + 1])
    return np.asarray(out)


def _nearest(values: np.ndarray, centres: np.ndarray) -> np.ndarray:
    """int32 index of the nearest of ascending `centres` for each value."""
    if len(centres) == 1:
        return np.zeros(len(values), np.int32)
    upper = np.clip(np.searchsorted(centres, values), 1, len(centres) - 1)
    nearer_upper = centres[upper] - values < values - centres[upper - 1]
    return np.where(nearer_upper, upper, upper - 1).astype(np.int32)


def _cone_means(values: np.ndarray, centres: np.ndarray) -> np.ndarray:
    """Each centre moved to the mean of the values within a third of its local gap."""
    if len(centres) < 2:
        return centres
    ring = _nearest(values, centres)
    gaps = np.diff(centres)
    local = np.minimum(np.r_[gaps[0], gaps], np.r_[gaps, gaps[-1]])
    near = np.abs(values - centres[ring]) <= local[ring] / 3.0
    n = np.bincount(ring[near], minlength=len(centres))
    total = np.bincount(ring[near], values[near], minlength=len(centres))
    return np.where(n > 0, total / np.maximum(n, 1), centres)


def _medians(values: np.ndarray, label: np.ndarray, n: int) -> np.ndarray:
    """(n,) the lower median of `values` per label 0 .. n - 1 (NaN for a label without any):
    the returns grouped by label with a stable radix sort, then each group's middle value
    selected (``np.partition``), the value a full sort would put there."""
    out = np.full(n, np.nan)
    if len(values) == 0:
        return out
    order = label_order(label)
    v, lab = values[order], label[order]
    starts = np.searchsorted(lab, np.arange(n))
    ends = np.searchsorted(lab, np.arange(n), side="right")
    for i in np.flatnonzero(ends > starts):
        group = v[starts[i] : ends[i]]
        k = (len(group) - 1) // 2
        out[i] = np.partition(group, k)[k]
    return out


def _confidence(sweep: _Sweep, ring: np.ndarray, centres: np.ndarray, offset) -> float:
    """Share of far returns within a third of the local ring gap of their ring's centre."""
    if len(centres) == 0:
        return 0.0
    far = sweep.far
    corrected = (sweep.elevation - _offset_at(sweep, offset))[far]
    r = np.clip(ring[far], 0, len(centres) - 1)
    if len(centres) == 1:
        return 1.0
    gaps = np.diff(centres)
    local = np.minimum(np.r_[gaps[0], gaps], np.r_[gaps, gaps[-1]])
    ok = np.abs(corrected - centres[r]) <= local[r] / 3.0
    return float(np.mean(ok)) if len(ok) else 0.0


def _ring_centres(sweep: _Sweep, ring: np.ndarray, n_rings: int) -> np.ndarray:
    return _medians(sweep.elevation[sweep.far], ring[sweep.far], n_rings)


def _ordered_rings(sweep: _Sweep, label: np.ndarray, n_labels: int, source: str, **layout):
    """Rings from order labels (slot or line ids): ids ranked by their cone's elevation;
    labels without returns (dead lasers) are ranked by the geometry's gaps, else last."""
    med = _ring_centres(sweep, label, n_labels)
    alive = ~np.isnan(med)
    rank = np.full(n_labels, -1, np.int64)
    order = np.argsort(np.where(alive, med, np.inf), kind="stable")
    seen = np.sort(med[alive])
    full = _with_dead(seen)  # dead lasers leave a wider gap between their neighbours' cones
    rank[order[: len(seen)]] = np.searchsorted(full, seen)
    rank[order[len(seen) :]] = len(full) + np.arange(n_labels - len(seen))
    n_labels = len(full) + n_labels - len(seen)
    ring = rank[label].astype(np.int32)
    centres = np.r_[full, np.full(n_labels - len(full), np.nan)]
    conf = _confidence_labels(sweep, ring, centres)
    slot_ring = rank[layout.pop("slots")] if "slots" in layout else None
    out_layout = RingLayout(source, centres, slot_ring=slot_ring, **layout)
    return Rings(ring, n_labels, source, conf, None, out_layout)


def _confidence_labels(sweep, ring, centres) -> float:
    """:func:`_confidence` for rings found from the point order, where a laser's cone may be
    bent by parallax: each ring's elevation is fitted as ``a + b / h`` (a laser whose origin
    sits off the frame's, as the HDL-64E's do), and a return is on its cone when it lies
    within a third of the local gap of that fit."""
    pick = np.flatnonzero(sweep.returns & (sweep.h > 1.0))
    n = max(int(ring[pick].max()) + 1 if len(pick) else 0, len(centres))
    if not len(pick) or n < 2:
        return 0.0
    pick = spread_sample(pick)
    x = 1.0 / np.maximum(sweep.h[pick], 1e-3)
    return _fit_share(ring[pick], slice(None), x, sweep.elevation_at(pick), n)[0]


# --------------------------------------------------------------------------- point order


def _repeat_share(sweep: _Sweep, period: int) -> float:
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


def _blocks(sweep: _Sweep, geometry: Rings) -> Rings | None:
    """A fixed number of points per firing (no-returns kept): the elevation of a slot repeats
    one block later."""
    if sweep.n_returns == sweep.n:
        return None  # nothing kept for no-returns: blocks cannot be told from firings
    best = None
    for period in range(8, min(_MAX_LASERS, sweep.n // 8) + 1):
        if sweep.n % period:
            continue
        share = _repeat_share(sweep, period)
        if share > 0.8 and (best is None or share > best[1] + 0.02):
            best = (period, share)
    if best is None:
        return None
    period, share = best
    slot = (np.arange(sweep.n) % period).astype(np.int64)
    found = _ordered_rings(sweep, slot, period, "blocks", period=period, slots=np.arange(period))
    # The repeat itself is the evidence (a deskewed cloud bends cones, not the block order).
    return dataclasses.replace(found, confidence=max(found.confidence, share))


def _scanlines(sweep: _Sweep, geometry: Rings) -> Rings | None:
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
    if not 4 <= lines <= _MAX_LASERS or abs(turns - lines) > 0.3:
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


def _firings(sweep: _Sweep, geometry: Rings) -> Rings | None:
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
    offset = _sector_offsets(sweep)
    corrected = (sweep.elevation - _offset_at(sweep, offset))[idx]
    gaps = np.diff(centres)
    local = np.minimum(np.r_[gaps[0], gaps], np.r_[gaps, gaps[-1]])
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
    conf = _confidence_labels(sweep, ring, centres)
    layout = RingLayout(
        "firings", centres, period=period, slot_ring=slot_ring, sector_offsets=offset
    )
    return Rings(ring.astype(np.int32), n_rings, "firings", conf, None, layout)


# --------------------------------------------------------------------------- table, stream


def _table_for(seen: np.ndarray):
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
        gaps = np.diff(table)
        local = np.minimum(np.r_[gaps[0], gaps], np.r_[gaps, gaps[-1]])
        match = _nearest(seen, table)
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
    found = _table_for(_medians(elevation_deg(xyz[far]), label, len(ids)))
    if found is None:
        return None, None
    key, _, table = found
    return CATALOGUE[key].name, len(table)


def _match_table(sweep: _Sweep, found: Rings) -> Rings | None:
    """The found cones matched to a preset's elevation table (:func:`_table_for`). Returns
    rings numbered by the table (which names the sensor)."""
    if found.layout is None:
        return None
    centres = found.layout.centres
    alive = ~np.isnan(centres)
    best = _table_for(centres[alive])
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
    new = np.where(dead, _nearest(sweep.elevation, table), remap[np.clip(ring, 0, None)])
    layout = dataclasses.replace(found.layout, centres=table, sensor=CATALOGUE[name].name)
    if layout.slot_ring is not None:
        slot = np.asarray(layout.slot_ring)
        layout = dataclasses.replace(layout, slot_ring=np.where(remap[slot] >= 0, remap[slot], 0))
    source = found.source if found.source != "geometry" else "table"
    conf = _confidence(sweep, new.astype(np.int32), table, np.zeros(OFFSET_SECTORS))
    conf = max(conf, found.confidence)
    return Rings(new.astype(np.int32), n_table, source, conf, CATALOGUE[name].name, layout)


def _follow(sweep: _Sweep, layout: RingLayout) -> Rings | None:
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
    gaps = np.diff(live)
    local = np.minimum(np.r_[gaps[0], gaps], np.r_[gaps, gaps[-1]])
    far = sweep.far
    best = None
    for offsets in (_sector_offsets(sweep), layout.sector_offsets):
        if offsets is None or len(offsets) != OFFSET_SECTORS:
            continue
        corrected = sweep.elevation - _offset_at(sweep, np.asarray(offsets, np.float64))
        nearest = _nearest(corrected, live)
        on_cone = np.abs(corrected[far] - live[nearest[far]]) <= local[nearest[far]] / 3.0
        conf = float(np.mean(on_cone)) if on_cone.size else 0.0
        if best is None or conf > best[0]:
            best = (conf, nearest)
        if conf >= _FOLLOW_CONFIDENCE:  # the sweep's own offsets hold: the usual case
            break
    conf, nearest = best
    ring = np.flatnonzero(alive)[nearest].astype(np.int32)
    return Rings(ring, layout.n_rings, layout.source, conf, layout.sensor, layout)


# A later sweep follows the learnt cones when at least this share of its far returns lies on
# them; else its rings are recovered afresh and matched to the learnt ones.
_FOLLOW_CONFIDENCE = 0.95


def _with_layout(xyz: np.ndarray, layout: RingLayout) -> Rings:
    """Rings of a later sweep with the ids of `layout` (learnt from earlier sweeps)."""
    if layout.rotation is not None:
        xyz = xyz @ np.asarray(layout.rotation).T
    sweep = _Sweep(xyz, origin_z=layout.origin_z)
    if sweep.n_returns < 32:
        return Rings(np.zeros(sweep.n, np.int32), 0, "none", 0.0)
    if layout.source == "blocks" and sweep.n % layout.period == 0:
        ring = np.asarray(layout.slot_ring)[np.arange(sweep.n) % layout.period]
        found = Rings(ring.astype(np.int32), layout.n_rings, "blocks", 1.0, layout.sensor, layout)
        # As when the layout was found: the repeat itself is the evidence.
        conf = _confidence_labels(sweep, found.ring, np.asarray(layout.centres))
        return dataclasses.replace(found, confidence=max(conf, _repeat_share(sweep, layout.period)))
    if layout.source == "scanlines":  # the lines again (cones bent by parallax: no follow)
        lines = _scanlines(sweep, None)
        if lines is not None and lines.trusted:
            renumbered = _renumbered(lines, layout)
            if renumbered.layout is not None:
                return renumbered
    elif layout.source != "blocks":
        followed = _follow(sweep, layout)
        if followed is not None and followed.confidence >= _FOLLOW_CONFIDENCE:
            return followed
    return _renumbered(recover_rings(xyz, levelled=True), layout)


def _renumbered(fresh: Rings, layout: RingLayout) -> Rings:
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
    nearest = _nearest(cones[ok], known[alive])
    gaps = np.diff(known[alive]) if alive.sum() > 1 else np.ones(1)
    local = np.minimum(np.r_[gaps[0], gaps], np.r_[gaps, gaps[-1]])
    off = np.abs(cones[ok] - known[alive][nearest]) > local[nearest] / 3.0
    if np.mean(off) > 0.2:
        return dataclasses.replace(fresh, layout=None)  # not the sensor the layout came from
    remap = np.zeros(len(cones), np.int64)
    remap[ok] = ids[nearest]
    ring = remap[np.clip(fresh.ring, 0, len(cones) - 1)].astype(np.int32)
    return Rings(ring, layout.n_rings, fresh.source, fresh.confidence,
                 layout.sensor or fresh.sensor, layout)  # fmt: skip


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


def table_rings(xyz, elevations_deg, sensor: str | None = None) -> Rings:
    """Rings of a ring-less sweep numbered by a sensor's elevation table (degrees, any order):
    each return takes the nearest table laser, so ring ids stay fixed when the lowest or
    highest lasers die. The confidence is the share of far returns within a third of the
    table's local gap of their laser; the source ``table``, never ``field``."""
    table = np.sort(np.asarray(elevations_deg, np.float64))
    if table.ndim != 1 or len(table) == 0:
        raise ValueError("the elevation table must be a non-empty list of degrees")
    # The table's elevations are the lasers' own: the cone apex at the origin, no search.
    sweep = _Sweep(np.asarray(xyz, np.float64).reshape(-1, 3), origin_z=0.0)
    ring = _nearest(sweep.elevation, table).astype(np.int32)
    if len(table) == 1 or sweep.n_returns < 32:
        return Rings(ring, len(table), "table", float(len(table) == 1), sensor)
    gaps = np.diff(table)
    local = np.minimum(np.r_[gaps[0], gaps], np.r_[gaps, gaps[-1]])
    far = sweep.far
    on_cone = np.abs(sweep.elevation[far] - table[ring[far]]) <= local[ring[far]] / 3.0
    conf = float(np.mean(on_cone)) if on_cone.size else 0.0
    return Rings(ring, len(table), "table", conf, sensor)


def follow_layout(xyz, layout: RingLayout) -> Rings | None:
    """Each return of a sweep numbered by the nearest live cone of `layout` (after the
    layout's turn and this sweep's sector offsets, or the layout's: :func:`_follow`), whatever
    its confidence: the ids stay the
    layout's when a fault (dead lasers, removed structures) makes the sweep's own cones
    disagree with it. None for a layout with fewer than four live cones or a sweep without
    returns."""
    xyz = np.asarray(xyz, np.float64).reshape(-1, 3)
    if layout.rotation is not None:
        xyz = xyz @ np.asarray(layout.rotation).T
    sweep = _Sweep(xyz, origin_z=layout.origin_z)
    if sweep.n_returns < 32:
        return None
    return _follow(sweep, layout)
