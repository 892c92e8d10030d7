"""Per-point geometry of a sweep in NumPy, quick and bit for bit what the plain expressions give:
:func:`ranges` and :func:`azimuth`. NumPy alone, so that the simulator, the grid and ring
recovery share them without importing each other."""

from __future__ import annotations

import numpy as np

__all__ = ["azimuth", "ranges"]


def ranges(xyz) -> np.ndarray:
    """(N,) distance of each point of an (N, 3) float array from the origin, in its own float
    type: ``np.linalg.norm(xyz, axis=1)`` bit for bit (the same sums, in the same order), in a
    tenth of its time (numpy's reduction over a length-3 axis is slow)."""
    x = xyz[:, 0] * xyz[:, 0]
    x += xyz[:, 1] * xyz[:, 1]
    x += xyz[:, 2] * xyz[:, 2]
    return np.sqrt(x, out=x)


def azimuth(xyz) -> np.ndarray:
    """(N,) azimuth of each point of an (N, 3) array in [0, 2 pi], in its own float type:
    ``np.mod(np.arctan2(y, x), 2 pi)`` bit for bit (2 pi added where negative, and -0 made +0,
    as the modulo does; like it, a tiny negative angle rounds to 2 pi) without numpy's slow
    modulo."""
    a = np.arctan2(xyz[:, 1], xyz[:, 0])
    np.add(a, 2 * np.pi, out=a, where=a < 0)
    a += 0.0
    return a
