"""Pre-norm Transformer encoder over point features, with a key-padding mask.

Attention uses :func:`jax.nn.dot_product_attention`. Its cost grows as N x M for N queries and M
keys: with ``token_set="all"`` (the paper's) every point attends to every valid point, M = N;
``"pooled"`` restricts the keys and values to a subset of M = N / token_stride points (the
coordinate-hash subset at evaluation, a keyed random one in training) while every point is
still a query, which divides time and memory by token_stride. Queries are processed in chunks
of `query_chunk` so that the score matrix never exceeds chunk x M per head.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import nnx

__all__ = ["EncoderLayer", "masked_attention"]


def masked_attention(q, k, v, key_valid, query_chunk: int):
    """Multi-head attention of q (B, N, H, D) over k, v (B, M, H, D) with key mask (B, M)."""
    mask = key_valid[:, None, None, :]
    n = q.shape[1]
    if n <= query_chunk:
        return jax.nn.dot_product_attention(q, k, v, mask=mask)
    n_chunks = -(-n // query_chunk)
    pad = n_chunks * query_chunk - n
    qc = jnp.pad(q, ((0, 0), (0, pad), (0, 0), (0, 0)))
    qc = qc.reshape(q.shape[0], n_chunks, query_chunk, *q.shape[2:]).swapaxes(0, 1)
    out = jax.lax.map(lambda chunk: jax.nn.dot_product_attention(chunk, k, v, mask=mask), qc)
    out = out.swapaxes(0, 1).reshape(q.shape[0], n_chunks * query_chunk, *q.shape[2:])
    return out[:, :n]


class EncoderLayer(nnx.Module):
    """x + MHA(LN(x) -> keys LN(x)[tokens]); then x + MLP(LN(x)).

    Args:
      dim: model width D; num_heads: heads (D divisible by it); mlp_dim: hidden width.
      query_chunk: queries per attention chunk.
    """

    def __init__(
        self, dim: int, num_heads: int, mlp_dim: int, *, query_chunk: int = 2048, rngs: nnx.Rngs
    ):
        if dim % num_heads:
            raise ValueError(f"dim {dim} is not divisible by num_heads {num_heads}")
        self.num_heads = num_heads
        self.query_chunk = query_chunk
        self.norm1 = nnx.LayerNorm(dim, rngs=rngs)
        self.qkv = nnx.Linear(dim, 3 * dim, rngs=rngs)
        self.out = nnx.Linear(dim, dim, rngs=rngs)
        self.norm2 = nnx.LayerNorm(dim, rngs=rngs)
        self.mlp_in = nnx.Linear(dim, mlp_dim, rngs=rngs)
        self.mlp_out = nnx.Linear(mlp_dim, dim, rngs=rngs)

    def __call__(self, x, token_idx, token_valid):
        """x (B, N, D); token_idx (B, M) indices of the key/value points; token_valid (B, M)."""
        b, n, d = x.shape
        h = self.num_heads
        q, k, v = jnp.split(self.qkv(self.norm1(x)), 3, axis=-1)
        take = jax.vmap(lambda a, i: a[i])
        k, v = take(k, token_idx), take(v, token_idx)
        heads = lambda t: t.reshape(t.shape[0], t.shape[1], h, d // h)  # noqa: E731
        att = masked_attention(heads(q), heads(k), heads(v), token_valid, self.query_chunk)
        x = x + self.out(att.reshape(b, n, d))
        return x + self.mlp_out(jax.nn.gelu(self.mlp_in(self.norm2(x))))
