"""Preprocessing: range filter, distance-based sampling and farthest point sampling.

Pure ``jax.numpy`` on fixed-shape, masked arrays: ``points`` float32 (N, 3) in metres and
``valid`` bool (N,). Every function is jittable and vmappable and returns arrays whose shape
depends only on its static arguments.

The range box is x, y in [-50, 50] m and z in [-3, 3] m. The paper prints the axes the other
way round (x, y in [-3, 3], z in [-50, 50]), which for a roof-mounted spinning lidar would keep a
6 m x 6 m column of air; we read it as transposed. A minimum range (default 1 m) removes the
no-return points that nuScenes stores near the origin and the returns from the ego vehicle.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from jaxfault.config import DEFAULT_BOX

__all__ = [
    "DEFAULT_BOX",
    "distance_sample",
    "distance_sample_host",
    "filtered_sample_host",
    "range_filter_host",
    "farthest_point_indices",
    "farthest_point_sample",
    "pad_to_bucket",
    "range_filter",
]


def range_filter(
    points: jax.Array,
    valid: jax.Array | None = None,
    box=DEFAULT_BOX,
    min_range: float = 1.0,
) -> jax.Array:
    """Returns the (N,) mask of valid points inside `box` and at least `min_range` from the sensor.

    Args:
      points: float (N, 3), metres.
      valid: bool (N,), or None for all valid.
      box: ((x_min, x_max), (y_min, y_max), (z_min, z_max)), metres, bounds inclusive.
      min_range: minimum Euclidean distance from the sensor origin, metres.

    Points with a non-finite coordinate are never kept. NumPy inputs give a NumPy mask computed
    on the host (no compilation per cloud size); anything else goes through ``jax.numpy``.
    """
    host = isinstance(points, np.ndarray) and (valid is None or isinstance(valid, np.ndarray))
    xp = np if host else jnp
    points = xp.asarray(points)
    with np.errstate(invalid="ignore", over="ignore"):
        keep = xp.all(xp.isfinite(points), axis=-1)
        if valid is not None:
            keep = keep & xp.asarray(valid, dtype=bool)
        for axis, (low, high) in enumerate(box):
            keep = keep & (points[..., axis] >= low) & (points[..., axis] <= high)
        range_sq = xp.sum(xp.square(points), axis=-1)
        return keep & (range_sq >= min_range * min_range)


def pad_to_bucket(xyz: np.ndarray, bucket: int = 4096) -> tuple[np.ndarray, np.ndarray]:
    """Host-side padding of a variable-size cloud (N, 3) to the next multiple of `bucket`, so
    jitted functions compile for a few shapes only. Returns ``(points[M, 3], valid[M])``."""
    n = len(xyz)
    size = max(bucket, -(-n // bucket) * bucket)
    points = np.zeros((size, 3), np.float32)
    points[:n] = xyz
    return points, np.arange(size) < n


def _pad_to(points: jax.Array, valid: jax.Array, n: int) -> tuple[jax.Array, jax.Array]:
    extra = n - points.shape[0]
    if extra <= 0:
        return points, valid
    return (
        jnp.concatenate([points, jnp.zeros((extra, 3), points.dtype)]),
        jnp.concatenate([valid, jnp.zeros((extra,), bool)]),
    )


def distance_sample(
    points: jax.Array, valid: jax.Array | None, n: int, stride: int = 1
) -> tuple[jax.Array, jax.Array]:
    """Keeps the `n` valid points closest to the sensor (the paper's distance-based sampling).

    Args:
      points: float (N, 3), metres.
      valid: bool (N,), or None for all valid.
      n: number of output points (static).
      stride: keep every `stride`-th of the ``n * stride`` closest points instead: the same
        window around the sensor as ``n * stride`` points, at 1 / stride of the density (a
        cheaper view for small models; 1 is the paper's sampling).

    Returns:
      ``(points[n, 3], valid[n])`` ordered by increasing range; ties in range are broken by
      the lower input index. When fewer than `n` points are valid the tail is zero and invalid.
    """
    points = jnp.asarray(points, jnp.float32)
    valid = jnp.ones(points.shape[0], bool) if valid is None else jnp.asarray(valid, bool)
    points, valid = _pad_to(points, valid, n * stride)
    range_sq = jnp.where(valid, jnp.sum(jnp.square(points), axis=-1), jnp.inf)
    # The n * stride smallest ranges, ties to the lower index (lax.top_k keeps the lower index
    # first among equals, as a stable argsort does), at a tenth of a full sort's cost on CPU.
    order = jax.lax.top_k(-range_sq, n * stride)[1][::stride]
    out_valid = valid[order]
    out_points = jnp.where(out_valid[:, None], points[order], 0.0)
    return out_points, out_valid


# --- the host path: one definition for the builder, the predictor and the stream ----------
#
# Every path that chooses points from a sweep runs the same jitted XLA functions on the same
# bucketed shapes (pad_to_bucket), so the squared ranges are rounded the same way and ties are
# broken the same way (lower index first) as in the exported artifact, which holds these very
# functions. A NumPy re-implementation chose different points on sweeps with many equal ranges.
# jaxfault.sweep calls filtered_sample_host (the filter and the sampling in one dispatch);
# range_filter_host and distance_sample_host are the same steps one at a time.


@functools.partial(jax.jit, static_argnames=("box", "min_range"))
def _range_filter_jit(points, valid, box, min_range):
    return range_filter(points, valid, box, min_range)


@functools.partial(jax.jit, static_argnames=("n", "stride"))
def _distance_sample_jit(points, valid, n, stride):
    return distance_sample(points, valid, n, stride)


def _static_box(box) -> tuple:
    return tuple(tuple(float(v) for v in axis) for axis in box)


def range_filter_host(xyz, box=DEFAULT_BOX, min_range: float = 1.0) -> np.ndarray:
    """:func:`range_filter` of a host sweep (N, 3) of any size: bool (N,) in NumPy, compiled
    once per size bucket."""
    xyz = np.asarray(xyz, np.float32).reshape(-1, 3)
    points, valid = pad_to_bucket(xyz)
    keep = _range_filter_jit(points, valid, _static_box(box), float(min_range))
    return np.asarray(keep)[: len(xyz)]


@functools.partial(jax.jit, static_argnames=("box", "min_range", "n", "stride"))
def _filtered_sample_jit(points, valid, box, min_range, n, stride):
    keep = range_filter(points, valid, box, min_range)
    out, out_valid = distance_sample(points, keep, n, stride)
    return out, out_valid, jnp.count_nonzero(keep)


def filtered_sample_host(xyz, box, min_range: float, n: int, stride: int = 1):
    """:func:`range_filter_host` then :func:`distance_sample_host` of a host sweep (N, 3) in
    one dispatch, on one padded copy: ``(points[n, 3], valid[n], count)``, device arrays
    still computing (``count``: points the filter keeps), so that the host can do other work
    meanwhile. The same functions on the same padded arrays: the same points and count."""
    points, valid = pad_to_bucket(np.asarray(xyz, np.float32).reshape(-1, 3))
    return _filtered_sample_jit(
        points, valid, _static_box(box), float(min_range), int(n), int(stride)
    )


def distance_sample_host(
    xyz, keep, n: int, stride: int = 1, *, on_device: bool = False
) -> tuple[np.ndarray, np.ndarray]:
    """:func:`distance_sample` of a host sweep (N, 3) with mask `keep` (N,) (or None), in
    NumPy: ``(points[n, 3], valid[n])``, the same points the jitted function and the exported
    artifact choose. `on_device` returns the (still computing) device arrays instead, so that
    the host can do other work meanwhile and a model can take them without a round trip."""
    xyz = np.asarray(xyz, np.float32).reshape(-1, 3)
    points, valid = pad_to_bucket(xyz)
    if keep is not None:
        valid[: len(xyz)] &= np.asarray(keep, bool)
    out, out_valid = _distance_sample_jit(points, valid, int(n), int(stride))
    if on_device:
        return out, out_valid
    return np.asarray(out), np.asarray(out_valid)


def farthest_point_indices(
    points: jax.Array, valid: jax.Array, n: int, start: jax.Array
) -> tuple[jax.Array, jax.Array]:
    """Farthest point sampling from the point with index `start`.

    Args:
      points: float (N, 3); valid: bool (N,); n: picks (static); start: int index.

    Returns:
      ``(indices[n] int32, chosen[n] bool)`` in selection order; `chosen` is false for picks
      made after every valid point was taken (their index is then meaningless).
    """
    # Unchosen valid points hold their squared distance to the chosen set (>= 0); chosen points
    # hold -1 and invalid ones -inf, so argmax only returns a chosen or invalid point once every
    # valid point has been taken. Duplicates (distance 0) are still taken, after the rest.
    init = jnp.where(valid, jnp.inf, -jnp.inf)
    # One array per coordinate: each step is then one fused pass over the points (the same
    # sums in the same order as over an (N, 3) array, about 4 x quicker on the CPU).
    x, y, z = points[:, 0], points[:, 1], points[:, 2]

    def body(i, carry):
        distance, chosen, chosen_ok, current = carry
        chosen = chosen.at[i].set(current)
        chosen_ok = chosen_ok.at[i].set(distance[current] >= 0)
        d = jnp.square(x - x[current]) + jnp.square(y - y[current]) + jnp.square(z - z[current])
        distance = jnp.where(distance >= 0, jnp.minimum(distance, d), distance)
        distance = distance.at[current].set(jnp.where(valid[current], -1.0, -jnp.inf))
        return distance, chosen, chosen_ok, jnp.argmax(distance).astype(jnp.int32)

    carry = (init, jnp.zeros(n, jnp.int32), jnp.zeros(n, bool), jnp.asarray(start, jnp.int32))
    _, chosen, chosen_ok, _ = jax.lax.fori_loop(0, n, body, carry)
    return chosen, chosen_ok


def farthest_point_sample(
    points: jax.Array, valid: jax.Array | None, n: int, key: jax.Array
) -> tuple[jax.Array, jax.Array]:
    """Farthest point sampling of `n` valid points, starting from a keyed random valid point.

    Args:
      points: float (N, 3), metres.
      valid: bool (N,), or None for all valid.
      n: number of output points (static).
      key: PRNG key choosing the start point.

    Returns:
      ``(points[n, 3], valid[n])`` in selection order. Each valid input point is chosen at most
      once; when fewer than `n` points are valid the tail is zero and invalid.
    """
    points = jnp.asarray(points, jnp.float32)
    valid = jnp.ones(points.shape[0], bool) if valid is None else jnp.asarray(valid, bool)
    points, valid = _pad_to(points, valid, n)
    # Start uniformly among valid points: random scores, invalid ones pushed below.
    scores = jnp.where(valid, jax.random.uniform(key, valid.shape), -1.0)
    chosen, chosen_ok = farthest_point_indices(points, valid, n, jnp.argmax(scores))
    out_points = jnp.where(chosen_ok[:, None], points[chosen], 0.0)
    return out_points, chosen_ok
