"""Exact k-nearest-neighbour graphs on padded point clouds, and neighbour gathering.

:func:`knn` returns, for every point, the indices of its `k` nearest *other* valid points by
Euclidean distance, nearest first. Two algorithms compute the same answer:

* ``"tree"``: a KD-tree (``pykdtree``, in float64, its queries on every core) built on the host
  over the valid points only and called from JAX through :func:`jax.pure_callback`. O(N log N)
  time, O(N k) memory. This is the fast path on CPU, where XLA's ``top_k`` over full rows is
  slow.
* ``"blocked"``: pure XLA. Rows are processed ``block_size`` at a time with ``lax.map``; each
  block computes its (block, N) squared distances and keeps the `k` smallest with ``top_k``.
  O(N^2) time, O(N * block_size) peak extra memory, never an N x N matrix. This is the path on
  accelerators, where the callback would cost a host round trip.

``method="auto"`` picks ``tree`` when the default backend is the CPU and ``blocked`` otherwise.
The method is always an argument: a model passes its ``knn_method`` down to every search, so
what a traced function computes never depends on state outside its arguments (the exporter
passes ``blocked``: a serialized artifact cannot hold a host callback).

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
from pykdtree.kdtree import KDTree

__all__ = ["METHODS", "gather_neighbours", "knn", "knn_query"]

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
    method, points, valid = _checked(method, k, points, valid)
    single = (
        _knn_tree if method == "tree" else functools.partial(_knn_blocked, block_size=block_size)
    )
    if points.ndim == 3:
        return jax.vmap(lambda p, v: single(p, v, k))(points, valid)
    return single(points, valid, k)


def _checked(method: str, k: int, points, valid):
    """Validated (method with "auto" resolved, float32 points, bool valid)."""
    if method not in METHODS:
        raise ValueError(f"method must be one of {METHODS}, got {method!r}")
    if k < 1:
        raise ValueError(f"k must be at least 1, got {k}")
    points = jnp.asarray(points, jnp.float32)
    if points.ndim not in (2, 3) or points.shape[-1] != 3:
        raise ValueError(f"points must have shape (N, 3) or (B, N, 3), got {points.shape}")
    valid = jnp.ones(points.shape[:-1], bool) if valid is None else jnp.asarray(valid, bool)
    if valid.shape != points.shape[:-1]:
        raise ValueError(f"valid must have shape {points.shape[:-1]}, got {valid.shape}")
    if method == "auto":
        method = "tree" if jax.default_backend() == "cpu" else "blocked"
    return method, points, valid


def _fill(idx: jax.Array, found: jax.Array, valid: jax.Array) -> jax.Array:
    """Applies the fill rule to raw (N, k) indices where `found` marks real neighbours."""
    own = jnp.arange(idx.shape[0], dtype=jnp.int32)[:, None]
    first = jnp.where(found[:, :1], idx[:, :1], own)
    idx = jnp.where(found, idx, first)
    return jnp.where(valid[:, None], idx, own).astype(jnp.int32)


def knn_query(
    queries: jax.Array,
    points: jax.Array,
    k: int,
    valid: jax.Array | None = None,
    *,
    method: str = "auto",
    block_size: int = 512,
) -> jax.Array:
    """Exact k nearest valid `points` of each query point (queries are not excluded).

    Args:
      queries: float (Q, 3) or (B, Q, 3), metres.
      points: float (N, 3) or (B, N, 3).
      k: neighbours per query (static).
      valid: bool (N,) or (B, N) over `points`.
      method, block_size: as for :func:`knn`.

    Returns:
      int32 (Q, k) or (B, Q, k) indices into `points`, nearest first. With m < k valid points,
      slots m..k-1 repeat the nearest one; with none, all are 0.
    """
    method, points, valid = _checked(method, k, points, valid)
    queries = jnp.asarray(queries, jnp.float32)
    if queries.shape[:-2] != points.shape[:-2] or queries.shape[-1] != 3:
        raise ValueError(f"queries {queries.shape} do not match points {points.shape}")

    def single(q, p, v):
        if method == "tree":
            idx, found = _tree_callback(q, p, v, k, exclude_self=False)
        else:
            ids = jnp.full(q.shape[0], -1, jnp.int32)
            idx, found = _blocked_raw(q, ids, p, v, k, block_size)
        first = jnp.where(found[:, :1], idx[:, :1], 0)
        return jnp.where(found, idx, first).astype(jnp.int32)

    if points.ndim == 3:
        return jax.vmap(single)(queries, points, valid)
    return single(queries, points, valid)


def _blocked_raw(queries, query_ids, points, valid, k, block_size):
    """Blocked brute force: raw (Q, k) indices and found mask; a query never returns the point
    whose index equals its id (ids of -1 exclude nothing)."""
    n_q, n = queries.shape[0], points.shape[0]
    block = min(block_size, n_q)
    n_blocks = -(-n_q // block)
    pad = n_blocks * block - n_q
    ids = jnp.pad(query_ids, (0, pad), constant_values=-1).reshape(n_blocks, block)
    q_blocks = jnp.pad(queries, ((0, pad), (0, 0))).reshape(n_blocks, block, 3)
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

    idx, found = jax.lax.map(one_block, (q_blocks, ids))
    idx = idx.reshape(-1, k_eff)[:n_q]
    found = found.reshape(-1, k_eff)[:n_q]
    if k_eff < k:
        idx = jnp.pad(idx, ((0, 0), (0, k - k_eff)))
        found = jnp.pad(found, ((0, 0), (0, k - k_eff)))
    return idx, found


def _knn_blocked(points: jax.Array, valid: jax.Array, k: int, *, block_size: int) -> jax.Array:
    ids = jnp.arange(points.shape[0], dtype=jnp.int32)
    idx, found = _blocked_raw(points, ids, points, valid, k, block_size)
    return _fill(idx, found, valid)


def _tree_host(queries, points, valid, k: int, exclude_self: bool):
    """numpy KD-tree kNN of one cloud; raw (Q, k) indices into `points` and the found mask.

    With `exclude_self`, queries are the points themselves and each row drops its own index.
    """
    n_q = queries.shape[0]
    idx = np.zeros((n_q, k), np.int32)
    found = np.zeros((n_q, k), bool)
    members = np.flatnonzero(valid)
    m = members.size
    if m < (2 if exclude_self else 1):
        return idx, found
    # Query one extra neighbour so that self can be removed by index; with duplicates self
    # need not come first, and when it is missing from the k + 1 the last one is dropped.
    q = min(k + 1, m) if exclude_self else min(k, m)
    # Float64 distances: neighbours as exact as the coordinates allow (float32 distances
    # would order near-ties by rounding).
    sub = np.ascontiguousarray(points[members], np.float64)
    tree = KDTree(sub)
    rows = members if exclude_self else np.arange(n_q)
    ask = sub if exclude_self else np.ascontiguousarray(queries, np.float64)
    _, local = tree.query(ask, k=q, sqr_dists=True)
    local = local.reshape(len(rows), q).astype(np.int64)
    if exclude_self:
        rest = local[:, 1:]
        misplaced = np.flatnonzero(local[:, 0] != np.arange(m))
        if misplaced.size:
            cand = local[misplaced]
            is_self = cand == misplaced[:, None]
            is_self[~is_self.any(axis=1), q - 1] = True
            rest[misplaced] = cand[~is_self].reshape(-1, q - 1)
        local = rest
    width = local.shape[1]
    idx[rows, :width] = local if m == len(points) else members[local]
    found[rows, :width] = True
    return idx, found


def _tree_callback(queries, points, valid, k: int, exclude_self: bool):
    shapes = (
        jax.ShapeDtypeStruct((queries.shape[0], k), jnp.int32),
        jax.ShapeDtypeStruct((queries.shape[0], k), jnp.bool_),
    )
    host = functools.partial(_batched_tree_host, k=k, exclude_self=exclude_self)
    return jax.pure_callback(host, shapes, queries, points, valid, vmap_method="expand_dims")


def _knn_tree(points: jax.Array, valid: jax.Array, k: int) -> jax.Array:
    idx, found = _tree_callback(points, points, valid, k, exclude_self=True)
    return _fill(idx, found, valid)


def _batched_tree_host(queries, points, valid, *, k: int, exclude_self: bool):
    """Host side of the callback; accepts leading batch axes added by vmap (size 1 where an
    argument was not batched)."""
    queries, points, valid = np.asarray(queries), np.asarray(points), np.asarray(valid)
    if points.ndim == 2:
        return _tree_host(queries, points, valid, k, exclude_self)
    lead = np.broadcast_shapes(queries.shape[:-2], points.shape[:-2], valid.shape[:-1])
    qs = np.broadcast_to(queries, (*lead, *queries.shape[-2:])).reshape(-1, *queries.shape[-2:])
    ps = np.broadcast_to(points, (*lead, *points.shape[-2:])).reshape(-1, *points.shape[-2:])
    vs = np.broadcast_to(valid, (*lead, valid.shape[-1])).reshape(-1, valid.shape[-1])
    results = [_tree_host(q, p, v, k, exclude_self) for q, p, v in zip(qs, ps, vs, strict=True)]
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
