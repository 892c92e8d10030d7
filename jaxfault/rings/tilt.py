"""The spin axis of a unit tilted in its sweep's frame (a vehicle-frame cloud): from a ring
field's cones (:func:`field_rotation`), from the band the returns' directions form round it
(:func:`band_axis`), sharpened on the far returns' cones (:func:`sharpest_axis`), and from
rings already found (:func:`cone_axis`); and how far found rings lean (:func:`ring_tilt`)."""

from __future__ import annotations

import numpy as np

from jaxfault.geometry import ranges, spread_sample
from jaxfault.rings.base import FAR, Rings, off_z_deg
from jaxfault.rings.cones import SweepAngles


def field_rotation(xyz: np.ndarray, ring: np.ndarray) -> np.ndarray | None:
    """The turn onto z of the spin axis that a ring field shows (:func:`cone_axis` on the far
    returns), where it leans by 0.5 degree or more (a unit tilted in a vehicle-frame cloud;
    0.00-0.30 degree on level sweeps), else None."""
    r = ranges(xyz)
    far = spread_sample(np.flatnonzero(r > FAR))
    if len(far) < 1000 or ring[far].min() < 0:
        return None
    axis = cone_axis(xyz[far] / r[far, None], ring[far])
    if off_z_deg(axis[2]) < 0.5:
        return None
    return rotation_to_z(axis)


def ring_tilt(sweep: SweepAngles, found: Rings) -> float:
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


def band_axis(u: np.ndarray) -> np.ndarray:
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


def sharpest_axis(u: np.ndarray, axis: np.ndarray) -> tuple[float, np.ndarray]:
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


def cone_axis(u: np.ndarray, ring: np.ndarray) -> np.ndarray:
    """The spin axis from return directions and their rings: the direction along which the
    returns of one ring vary least (pooled within-ring scatter, smallest eigenvalue)."""
    r = ring.astype(np.int64)
    n = int(r.max()) + 1
    counts = np.bincount(r, minlength=n).astype(np.float64)
    means = np.stack([np.bincount(r, u[:, j], n) for j in range(3)], 1)
    centred = u - (means / np.maximum(counts, 1.0)[:, None])[r]
    _, vectors = np.linalg.eigh(centred.T @ centred)
    return vectors[:, 0] * (1.0 if vectors[2, 0] >= 0 else -1.0)


def rotation_to_z(axis: np.ndarray) -> np.ndarray:
    """The rotation taking unit vector `axis` (upper hemisphere) onto +z (Rodrigues)."""
    z = np.array([0.0, 0.0, 1.0])
    v = np.cross(axis, z)
    sin, cos = np.linalg.norm(v), float(np.dot(axis, z))
    if sin < 1e-12:
        return np.eye(3)
    k = v / sin
    cross = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + sin * cross + (1 - cos) * cross @ cross
