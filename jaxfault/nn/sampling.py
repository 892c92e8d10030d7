"""Choosing subsets of points inside networks: keyed at training, deterministic at evaluation.

The public 3D-GCN reference pools with an unseeded random permutation even at test time, so
its predictions change from call to call. Here a subset is the `m` valid points with the lowest
score, where the score is uniform noise from an explicit key during training and, at evaluation,
a hash of the point's coordinates. The hash makes evaluation deterministic and invariant to the
order of the points (the same coordinates are kept whatever their index), while still spreading
the subset uniformly over the cloud like a random draw.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

__all__ = ["coordinate_hash", "select_subset"]


def coordinate_hash(points: jax.Array) -> jax.Array:
    """uint32 hash (..., N) of float32 coordinates (..., N, 3), order independent of index."""
    bits = jax.lax.bitcast_convert_type(points.astype(jnp.float32), jnp.uint32)
    h = jnp.full(points.shape[:-1], 0x9E3779B9, jnp.uint32)
    for axis in range(3):
        h = h ^ bits[..., axis]
        # murmur3 finaliser: every input bit affects every output bit.
        h = h ^ (h >> 16)
        h = h * jnp.uint32(0x85EBCA6B)
        h = h ^ (h >> 13)
        h = h * jnp.uint32(0xC2B2AE35)
        h = h ^ (h >> 16)
    return h


def select_subset(
    points: jax.Array,
    valid: jax.Array,
    m: int,
    key: jax.Array | None = None,
    rate: int | None = None,
) -> tuple[jax.Array, jax.Array]:
    """Indices (B, m) of a subset of valid points and its validity mask (B, m).

    Args:
      points: (B, N, 3); valid: (B, N); m: subset size (static).
      key: PRNG key for a uniformly random subset (training); None for the deterministic,
        order-invariant coordinate-hash subset (evaluation).
      rate: when given, only the first ceil(valid count / rate) picks are valid, so the subset
        depends on the valid points alone, not on how much padding the cloud carries.

    Valid points come first, by increasing score; the tail is padding (invalid).
    """
    # 31-bit integer scores: exact, so ties only between identical coordinates.
    bits = coordinate_hash(points) if key is None else jax.random.bits(key, valid.shape)
    score = (bits >> 1).astype(jnp.int32)
    score = jnp.where(valid, score, jnp.iinfo(jnp.int32).max)  # padded points last
    m_eff = min(m, points.shape[1])
    _, idx = jax.lax.top_k(-score, m_eff)
    if m_eff < m:
        idx = jnp.pad(idx, ((0, 0), (0, m - m_eff)))
    keep = jnp.take_along_axis(valid, idx, axis=1) & (jnp.arange(m) < m_eff)[None, :]
    if rate is not None:
        count = -(-jnp.sum(valid, axis=1) // rate)
        keep = keep & (jnp.arange(m)[None, :] < count[:, None])
    return idx, keep
