"""Deformable-kernel 3D graph convolution (Lin et al., CVPR 2020, "Convolution in the Cloud").

Shapes: points (B, N, 3) metres, valid (B, N), neighbours (B, N, K) from
:func:`jaxfault.graph.knn` (so a valid point's neighbours are valid), features (B, N, C).
A kernel has S learnable support directions; the weight of neighbour j of point i for support s
is theta = relu(<(p_j - p_i) / |p_j - p_i|, d_s / |d_s|>). Only offsets enter, so these layers
are translation invariant. Outputs at padded points are zero.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import nnx

from jaxfault.graph import gather_neighbours, knn
from jaxfault.nn.sampling import select_subset

__all__ = ["GraphConv", "Pool", "SurfaceConv", "neighbour_directions"]

_EPS = 1e-12


def _uniform(rngs: nnx.Rngs, shape, bound: float) -> nnx.Param:
    return nnx.Param(jax.random.uniform(rngs.params(), shape, minval=-bound, maxval=bound))


def neighbour_directions(points: jax.Array, neighbours: jax.Array) -> jax.Array:
    """Unit offsets (B, N, K, 3) from each point to its neighbours (0 for a zero offset)."""
    offsets = gather_neighbours(points, neighbours) - points[:, :, None, :]
    norm = jnp.sqrt(jnp.sum(jnp.square(offsets), axis=-1, keepdims=True))
    return offsets / jnp.maximum(norm, _EPS)


def _theta(directions: jax.Array, support: jax.Array) -> jax.Array:
    """relu(cos) between unit offsets (B, N, K, 3) and support directions (3, S*C)."""
    support = support / jnp.maximum(jnp.linalg.norm(support, axis=0, keepdims=True), _EPS)
    return jax.nn.relu(directions @ support)


@jax.custom_vjp
def weighted_neighbour_max(values: jax.Array, neighbours: jax.Array, weights: jax.Array):
    """max_k weights[b, i, k, c] * values[b, neighbours[b, i, k], c] -> (B, N, C).

    Same value as ``jnp.max(weights * gather_neighbours(values, neighbours), axis=2)``, with a
    custom gradient: only the winning neighbour of each (point, channel) receives one, so the
    backward pass scatters B x N x C values instead of XLA's B x N x K x C (a scatter-add that
    dominated training time on the CPU). Without a gradient, the plain max: XLA fuses the
    gather, product and max into one pass instead of materialising the product for argmax.
    """
    return jnp.max(weights * gather_neighbours(values, neighbours), axis=2)


def _weighted_max_fwd(values, neighbours, weights):
    gathered = gather_neighbours(values, neighbours)
    product = weights * gathered
    arg = jnp.argmax(product, axis=2)[:, :, None, :]  # (B, N, 1, C)
    out = jnp.take_along_axis(product, arg, axis=2)[:, :, 0, :]
    return out, (
        neighbours,
        arg,
        jnp.take_along_axis(weights, arg, axis=2)[:, :, 0, :],
        jnp.take_along_axis(gathered, arg, axis=2)[:, :, 0, :],
        values.shape[1],
    )


def _weighted_max_bwd(residuals, g):
    neighbours, arg, w_sel, v_sel, n_values = residuals
    b, n, k = neighbours.shape
    c = g.shape[-1]
    source = jnp.take_along_axis(neighbours[..., None], arg, axis=2)[:, :, 0, :]  # (B, N, C)
    batch = jnp.broadcast_to(jnp.arange(b)[:, None, None], source.shape)
    channel = jnp.broadcast_to(jnp.arange(c)[None, None, :], source.shape)
    d_values = jnp.zeros((b, n_values, c), g.dtype).at[batch, source, channel].add(g * w_sel)
    slots = jnp.arange(k)[None, None, :, None]
    d_weights = jnp.where(slots == arg, (g * v_sel)[:, :, None, :], 0.0)
    return d_values, None, d_weights


weighted_neighbour_max.defvjp(_weighted_max_fwd, _weighted_max_bwd)


# Above this many (point, neighbour, channel) elements per cloud, a layer runs over chunks of
# points: its (B, N, K, S*C) intermediates then stay in the cache (at 12.3 M elements, 49 MB,
# one layer took 6 x the time of one with half as many). Training clouds of 1,024 points stay
# below it, so training runs as before.
_CHUNK_ELEMENTS = 2**22


def _over_point_chunks(fn, per_point: tuple, width: int):
    """``fn(*per_point)`` for arrays (B, N, ...) whose result is (B, N, C): whole when
    N x `width` is small, else over chunks of the points axis (``lax.map``) of at most
    _CHUNK_ELEMENTS elements in all. No point's result depends on another's, so the outputs
    are the whole's up to float rounding (XLA may compile a chunk's products differently; the
    gcn3d and hybrid logits at 2,048 and 12,000 points came out equal bit for bit), and so are
    the gradients of values every chunk reads (summed per chunk)."""
    b, n = per_point[0].shape[:2]
    if n * width <= _CHUNK_ELEMENTS:
        return fn(*per_point)
    rows = max(1, _CHUNK_ELEMENTS // (b * width))
    chunks = -(-n // rows)
    pad = chunks * rows - n

    def split(a):
        a = jnp.pad(a, [(0, 0), (0, pad)] + [(0, 0)] * (a.ndim - 2))
        return jnp.moveaxis(a.reshape(b, chunks, rows, *a.shape[2:]), 1, 0)

    out = jax.lax.map(lambda xs: fn(*xs), tuple(split(a) for a in per_point))
    return jnp.moveaxis(out, 0, 1).reshape(b, chunks * rows, *out.shape[3:])[:, :n]


class SurfaceConv(nnx.Module):
    """Surface convolution: per point, sum over supports of max over neighbours of theta.

    Args:
      kernel_num: output channels C.
      support_num: support directions S per kernel.
    """

    def __init__(self, kernel_num: int, support_num: int, *, rngs: nnx.Rngs):
        self.kernel_num = kernel_num
        self.support_num = support_num
        self.directions = _uniform(
            rngs, (3, support_num * kernel_num), 1.0 / (support_num * kernel_num) ** 0.5
        )

    def __call__(self, points, neighbours, valid):
        directions = self.directions[...]

        def conv(offsets):
            theta = _theta(offsets, directions)
            b, n, _, _ = theta.shape
            out = jnp.max(theta, axis=2).reshape(b, n, self.support_num, self.kernel_num)
            return jnp.sum(out, axis=2)

        width = neighbours.shape[2] * directions.shape[1]
        out = _over_point_chunks(conv, (neighbour_directions(points, neighbours),), width)
        return jnp.where(valid[..., None], out, 0.0)


class GraphConv(nnx.Module):
    """Graph convolution: a centre part plus, per support, theta-weighted neighbour features
    (max over neighbours), summed over supports.

    Args:
      in_features, out_features: channels C_in, C_out.
      support_num: support directions S.
    """

    def __init__(self, in_features: int, out_features: int, support_num: int, *, rngs: nnx.Rngs):
        self.out_features = out_features
        self.support_num = support_num
        bound = 1.0 / (out_features * (support_num + 1)) ** 0.5
        self.weights = _uniform(rngs, (in_features, (support_num + 1) * out_features), bound)
        self.bias = _uniform(rngs, ((support_num + 1) * out_features,), bound)
        self.directions = _uniform(rngs, (3, support_num * out_features), bound)

    def __call__(self, points, neighbours, valid, features):
        c = self.out_features
        fused = features @ self.weights[...] + self.bias[...][None, None, :]
        centre, support = fused[..., :c], fused[..., c:]
        directions = self.directions[...]

        def conv(offsets, nb):
            theta = _theta(offsets, directions)
            activation = weighted_neighbour_max(support, nb, theta)
            b, n, _ = activation.shape
            return jnp.sum(activation.reshape(b, n, self.support_num, c), axis=2)

        per_point = (neighbour_directions(points, neighbours), neighbours)
        activation = _over_point_chunks(conv, per_point, neighbours.shape[2] * directions.shape[1])
        return jnp.where(valid[..., None], centre + activation, 0.0)


class Pool(nnx.Module):
    """Max over each point's `neighbour_num` nearest neighbours, then keep 1 / `rate` of the
    points: keyed random subset in training, coordinate-hash subset at evaluation."""

    def __init__(self, rate: int, neighbour_num: int = 4):
        self.rate = rate
        self.neighbour_num = neighbour_num

    def __call__(self, points, valid, features, *, key=None, knn_method="auto"):
        neighbours = knn(points, self.neighbour_num, valid, method=knn_method)
        pooled = jnp.max(gather_neighbours(features, neighbours), axis=2)
        m = max(1, points.shape[1] // self.rate)
        idx, sub_valid = select_subset(points, valid, m, key, rate=self.rate)
        take = jax.vmap(lambda a, i: a[i])
        sub_points = jnp.where(sub_valid[..., None], take(points, idx), 0.0)
        return sub_points, sub_valid, jnp.where(sub_valid[..., None], take(pooled, idx), 0.0)
