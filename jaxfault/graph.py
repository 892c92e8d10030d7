"""Exact k-nearest-neighbour graphs on padded point clouds, and neighbour gathering.

:func:`knn` returns, for every point, the indices of its `k` nearest *other* valid points by
Euclidean distance, nearest first. Two algorithms compute the same answer:

* ``"tree"``: a KD-tree (``scipy.spatial.cKDTree``) built on the host over the valid points only
  and called from JAX through :func:`jax.pure_callback`. O(N log N) time, O(N k) memory. This is
  the fast path on CPU, where XLA's ``top_k`` over full rows is slow.
* ``"blocked"``: pure XLA. Rows are processed ``block_size`` at a time with ``lax.map``; each
  block computes its (block, N) squared distances and keeps the `k` smallest with ``top_k``.
  O(N^2) time, O(N * block_size) peak extra memory, never an N x N matrix. This is the path on
  accelerators, where the callback would cost a host round trip.

``method="auto"`` picks ``tree`` when the default backend is the CPU and ``blocked`` otherwise.

Conventions, the same for both methods:

* Self is excluded by index, not by distance, so duplicate points (common in lidar) are each
  other's neighbours at distance 0.
* Padded points (``valid == False``) are never returned for a valid row.
* A valid row with only m < k other valid points fills slots m..k-1 with its nearest neighbour
  (slot 0), or with its own index when m == 0. Repeating a neighbour leaves max-aggregation
  unchanged.
* Rows of padded points are filled with their own index.
* Ties in distance may be ordered differently by the two methods; the distances agree.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
from scipy.spatial import cKDTree

__all__ = ["gather_neighbours", "knn"]

METHODS = ("auto", "tree", "blocked")


def knn(
    points: jax.Array,
    k: int,
    valid: jax.Array | None = None,
    *,
    method: str = "auto",
    block_size: int = 512,
) -> jax.Array:
    """Exact k nearest neighbours, self excluded.

    Args:
      points: float (N, 3) or (B, N, 3), metres.
      k: neighbours per point (static), at least 1.
      valid: bool (N,) or (B, N); None for all valid.
      method: ``auto``, ``tree`` or ``blocked`` (see the module docstring).
      block_size: rows per block for ``blocked``.

    Returns:
      int32 (N, k) or (B, N, k) neighbour indices, nearest first, filled as the module
      docstring says.
    """
    if method not in METHODS:
        raise ValueError(f"method must be one of {METHODS}, got {method!r}")
    if k < 1:
        raise ValueError(f"k must be at least 1, got {k}")
    points = jnp.asarray(points, jnp.float32)
    if points.ndim not in (2, 3) or points.shape[-1] != 3:
        raise ValueError(f"points must have shape (N, 3) or (B, N, 3), got {points.shape}")
    if valid is None:
        valid = jnp.ones(points.shape[:-1], bool)
    valid = jnp.asarray(valid, bool)
    if valid.shape != points.shape[:-1]:
        raise ValueError(f"valid must have shape {points.shape[:-1]}, got {valid.shape}")
    if method == "auto":
        method = "tree" if jax.default_backend() == "cpu" else "blocked"
    single = (
        _knn_tree if method == "tree" else functools.partial(_knn_blocked, block_size=block_size)
    )
    if points.ndim == 3:
        return jax.vmap(lambda p, v: single(p, v, k))(points, valid)
    return single(points, valid, k)


def _fill(idx: jax.Array, found: jax.Array, valid: jax.Array) -> jax.Array:
    """Applies the fill rule to raw (N, k) indices where `found` marks real neighbours."""
    own = jnp.arange(idx.shape[0], dtype=jnp.int32)[:, None]
    first = jnp.where(found[:, :1], idx[:, :1], own)
    idx = jnp.where(found, idx, first)
    return jnp.where(valid[:, None], idx, own).astype(jnp.int32)


def _knn_blocked(points: jax.Array, valid: jax.Array, k: int, *, block_size: int) -> jax.Array:
    n = points.shape[0]
    block = min(block_size, n)
    n_blocks = -(-n // block)
    pad = n_blocks * block - n
    rows = jnp.arange(n_blocks * block, dtype=jnp.int32).reshape(n_blocks, block)
    queries = jnp.pad(points, ((0, pad), (0, 0))).reshape(n_blocks, block, 3)
    columns = jnp.arange(n, dtype=jnp.int32)
    k_eff = min(k, n)

    def one_block(args):
        q, r = args
        # Sum of squared differences rather than |q|^2 + |p|^2 - 2 q.p: the expansion loses
        # precision exactly where it matters, between close (and duplicate) points.
        d = jnp.sum(jnp.square(q[:, None, :] - points[None, :, :]), axis=-1)
        excluded = (~valid)[None, :] | (r[:, None] == columns[None, :])
        d = jnp.where(excluded, jnp.inf, d)
        neg, idx = jax.lax.top_k(-d, k_eff)
        return idx.astype(jnp.int32), jnp.isfinite(neg)

    idx, found = jax.lax.map(one_block, (queries, rows))
    idx = idx.reshape(-1, k_eff)[:n]
    found = found.reshape(-1, k_eff)[:n]
    if k_eff < k:
        idx = jnp.pad(idx, ((0, 0), (0, k - k_eff)))
        found = jnp.pad(found, ((0, 0), (0, k - k_eff)))
    return _fill(idx, found, valid)


def _knn_tree_host(points: np.ndarray, valid: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """numpy KD-tree kNN of one cloud; returns raw (N, k) indices and the found mask."""
    n = points.shape[0]
    idx = np.zeros((n, k), np.int32)
    found = np.zeros((n, k), bool)
    members = np.flatnonzero(valid)
    m = members.size
    if m >= 2:
        # Query one extra neighbour so that self can be removed by index; with duplicates self
        # need not come first, and when it is missing from the k + 1 the last one is dropped.
        q = min(k + 1, m)
        sub = points[members].astype(np.float64)
        # Sliding-midpoint build (balanced_tree=False): faster here, and the median build
        # recurses deeply on duplicate-heavy clouds, which overflowed the small stack of the
        # XLA thread that runs this callback (a segfault, seen with 46 identical points).
        tree = cKDTree(sub, balanced_tree=False)
        _, local = tree.query(sub, k=q, workers=-1)
        local = local.reshape(m, q)
        rest = local[:, 1:]
        own = np.arange(m)
        misplaced = np.flatnonzero(local[:, 0] != own)
        if misplaced.size:
            rows = local[misplaced]
            is_self = rows == misplaced[:, None]
            is_self[~is_self.any(axis=1), q - 1] = True
            rest[misplaced] = rows[~is_self].reshape(-1, q - 1)
        width = min(k, q - 1)
        if m == n:
            idx[:, :width] = rest[:, :width]
        else:
            idx[members, :width] = members[rest[:, :width]]
        found[members, :width] = True
    return idx, found


def _knn_tree(points: jax.Array, valid: jax.Array, k: int) -> jax.Array:
    n = points.shape[0]
    shapes = (
        jax.ShapeDtypeStruct((n, k), jnp.int32),
        jax.ShapeDtypeStruct((n, k), jnp.bool_),
    )
    idx, found = jax.pure_callback(
        functools.partial(_batched_tree_host, k=k),
        shapes,
        points,
        valid,
        vmap_method="expand_dims",
    )
    return _fill(idx, found, valid)


def _batched_tree_host(points, valid, *, k: int):
    """Host side of the callback; accepts a leading batch axis added by vmap."""
    points, valid = np.asarray(points), np.asarray(valid)
    if points.ndim == 2:
        return _knn_tree_host(points, valid, k)
    lead = points.shape[:-2]
    flat_p = points.reshape(-1, *points.shape[-2:])
    flat_v = np.broadcast_to(valid, (*lead, valid.shape[-1])).reshape(-1, valid.shape[-1])
    results = [_knn_tree_host(p, v, k) for p, v in zip(flat_p, flat_v, strict=True)]
    idx = np.stack([r[0] for r in results]).reshape(*lead, -1, k)
    found = np.stack([r[1] for r in results]).reshape(*lead, -1, k)
    return idx, found


def gather_neighbours(values: jax.Array, neighbours: jax.Array) -> jax.Array:
    """Gathers per-point values at neighbour indices.

    Args:
      values: (N, C) or (B, N, C).
      neighbours: int (N, K) or (B, N, K) from :func:`knn`.

    Returns:
      (N, K, C) or (B, N, K, C).
    """
    if values.ndim == 3:
        return jax.vmap(gather_neighbours)(values, neighbours)
    return values[neighbours]
