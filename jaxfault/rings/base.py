"""What a ring recovery gives: :class:`Rings` (each return's laser) and :class:`RingLayout`
(what a later sweep of the same sensor can reuse), with the constants and small array helpers
the recovery's modules share."""

from __future__ import annotations

import dataclasses

import numpy as np

MIN_CONFIDENCE = 0.8  # below this share of far returns on their cone, rings are not trusted
NO_RETURN = 0.05  # points nearer the origin than this (m) are no-return placeholders
FAR = 3.0  # horizontal distance (m) beyond which a cone is sharp (parallax, deskew small)
OFFSET_SECTORS = 36  # azimuth sectors of a sweep's elevation offsets (RingLayout.sector_offsets)
MAX_LASERS = 256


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


def ring_accuracy(recovered, true) -> float:
    """Share of points whose recovered ring is right, up to one constant shift of the ids
    (a sensor whose lowest laser saw nothing numbers its rings from the next one)."""
    recovered, true = np.asarray(recovered, np.int64), np.asarray(true, np.int64)
    if len(true) == 0:
        return 1.0
    _, counts = np.unique(recovered - true, return_counts=True)
    return float(counts.max() / len(true))


def off_z_deg(z: float) -> float:
    """Degrees between +z and a unit vector whose z component is `z` (a spin axis, or the
    third row of the turn that brings one onto z)."""
    return float(np.degrees(np.arccos(np.clip(z, -1.0, 1.0))))


def local_gaps(centres: np.ndarray) -> np.ndarray:
    """(R,) each of ascending `centres` (R >= 2 cone elevations, degrees): the gap to its
    nearer neighbour, the scale "on its cone" is judged against (within a third of it)."""
    gaps = np.diff(centres)
    return np.minimum(np.r_[gaps[0], gaps], np.r_[gaps, gaps[-1]])
