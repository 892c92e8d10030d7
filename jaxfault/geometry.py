"""Per-point geometry of a sweep in NumPy, quick and bit for bit what the plain expressions give:
:func:`ranges` and :func:`azimuth`. NumPy alone, so that the simulator, the grid and ring
recovery share them without importing each other."""

from __future__ import annotations

import numpy as np

__all__ = ["SHARE_SAMPLE", "STRIDES", "azimuth", "ranges", "sample_stride", "spread_sample"]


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


# A share or a mode over a sweep's returns is measured on about this many of them at most (a
# sampling error of a few tenths of a percent): every k-th in their order, k a prime that no
# spinning unit's laser count (16 ... 128, 40, 80, 96) shares, so that every laser is sampled
# alike.
SHARE_SAMPLE = 32768
STRIDES = (7, 11, 13, 17, 19, 23, 29, 31, 37, 41, 43, 47, 53, 59, 61, 67, 71, 73, 79, 83, 89)


def sample_stride(n: int) -> int:
    """The k of :func:`spread_sample` for `n` items: 1 up to twice :data:`SHARE_SAMPLE`, else
    the smallest of :data:`STRIDES` that leaves at most twice as many (the largest beyond)."""
    if n <= 2 * SHARE_SAMPLE:
        return 1
    return next((p for p in STRIDES if n <= 2 * SHARE_SAMPLE * p), STRIDES[-1])


def spread_sample(values: np.ndarray) -> np.ndarray:
    """Every :func:`sample_stride`-th of `values` (all of them when they are few)."""
    return values[:: sample_stride(len(values))]
