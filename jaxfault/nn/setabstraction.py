"""PointNet++ set abstraction and PointNeXt inverted-residual blocks, on padded clouds.

Shapes: points (B, N, 3) metres, valid (B, N), features (B, N, C) or None. Centroids come from
farthest point sampling whose start is keyed in training and, at evaluation, the valid point
with the lowest coordinate hash (deterministic and independent of point order). Grouping takes
the `nsample` nearest valid points of each centroid and replaces those beyond `radius` by the
nearest one (the reference ball query's fill), with offsets divided by the radius.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import nnx

from jaxfault.graph import gather_neighbours, knn_query
from jaxfault.nn.sampling import select_subset
from jaxfault.preprocess import farthest_point_indices

__all__ = ["InvResMLP", "SetAbstraction", "SharedMLP", "fps_centroids", "group"]

_take = jax.vmap(lambda a, i: a[i])


def fps_centroids(points, valid, m: int, key=None):
    """FPS centroid indices (B, m) and validity (B, m)."""
    start, _ = select_subset(points, valid, 1, key)
    return jax.vmap(lambda p, v, s: farthest_point_indices(p, v, m, s[0]))(points, valid, start)


def group(
    centroids, points, valid, features, radius: float, nsample: int, knn_method: str = "auto"
):
    """Grouped inputs (B, M, nsample, 3 + C): offsets / radius, then neighbour features;
    `knn_method` is the neighbour search (:mod:`jaxfault.graph`)."""
    idx = knn_query(centroids, points, nsample, valid, method=knn_method)
    offsets = gather_neighbours(points, idx) - centroids[:, :, None, :]
    far = jnp.sum(jnp.square(offsets), axis=-1) > radius * radius
    idx = jnp.where(far, idx[..., :1], idx)
    offsets = (gather_neighbours(points, idx) - centroids[:, :, None, :]) / radius
    if features is None:
        return offsets
    return jnp.concatenate([offsets, gather_neighbours(features, idx)], axis=-1)


class SharedMLP(nnx.Module):
    """Linear -> masked BatchNorm -> ReLU, per point, for each width in `widths`."""

    def __init__(self, in_features: int, widths: tuple[int, ...], *, rngs: nnx.Rngs):
        dims = (in_features, *widths)
        self.linears = nnx.List(
            [nnx.Linear(a, b, rngs=rngs) for a, b in zip(dims[:-1], dims[1:], strict=True)]
        )
        self.norms = nnx.List([nnx.BatchNorm(b, rngs=rngs) for b in widths])

    def __call__(self, x, mask, *, train: bool, last_relu: bool = True):
        """x (..., C); mask (...) marks the entries that count in batch statistics."""
        mask = jnp.broadcast_to(mask[..., None], x.shape[:-1] + (1,))
        for i, (linear, norm) in enumerate(zip(self.linears, self.norms, strict=True)):
            x = linear(x)
            x = norm(x, use_running_average=not train, mask=jnp.broadcast_to(mask, x.shape))
            if last_relu or i < len(self.linears) - 1:
                x = jax.nn.relu(x)
        return x


class SetAbstraction(nnx.Module):
    """Sample `npoint` centroids (or 1 / `stride` of the points), group, shared MLP, max over
    each group. With neither, the whole cloud is one group (PointNet++'s last SA layer).
    """

    def __init__(
        self,
        npoint: int | None,
        radius: float,
        nsample: int,
        in_features: int,
        widths: tuple[int, ...],
        *,
        stride: int | None = None,
        rngs: nnx.Rngs,
    ):
        self.npoint, self.stride, self.radius, self.nsample = npoint, stride, radius, nsample
        self.mlp = SharedMLP(in_features + 3, widths, rngs=rngs)

    def __call__(self, points, valid, features, *, key=None, knn_method="auto"):
        train = key is not None
        npoint = max(1, points.shape[1] // self.stride) if self.stride else self.npoint
        if npoint is None:
            x = points if features is None else jnp.concatenate([points, features], axis=-1)
            x = self.mlp(x, valid, train=train)
            pooled = jnp.max(jnp.where(valid[..., None], x, -jnp.inf), axis=1)
            return jnp.where(jnp.isfinite(pooled), pooled, 0.0)
        idx, c_valid = fps_centroids(points, valid, npoint, key)
        if self.stride:  # as many centroids as the valid points call for, whatever the padding
            count = -(-jnp.sum(valid, axis=1) // self.stride)
            c_valid = c_valid & (jnp.arange(npoint)[None, :] < count[:, None])
        centroids = jnp.where(c_valid[..., None], _take(points, idx), 0.0)
        grouped = group(centroids, points, valid, features, self.radius, self.nsample, knn_method)
        mask = jnp.broadcast_to(c_valid[..., None], grouped.shape[:-1])
        x = jnp.max(self.mlp(grouped, mask, train=train), axis=2)
        return centroids, c_valid, jnp.where(c_valid[..., None], x, 0.0)


class InvResMLP(nnx.Module):
    """PointNeXt inverted residual block: local aggregation (group around every point, MLP,
    max), then a pointwise MLP expanding by `expansion`, with a residual connection."""

    def __init__(
        self, width: int, radius: float, nsample: int, expansion: int = 4, *, rngs: nnx.Rngs
    ):
        self.radius, self.nsample = radius, nsample
        self.local = SharedMLP(width + 3, (width,), rngs=rngs)
        self.pointwise = SharedMLP(width, (width * expansion, width), rngs=rngs)

    def __call__(self, points, valid, features, *, key=None, knn_method="auto"):
        train = key is not None
        grouped = group(points, points, valid, features, self.radius, self.nsample, knn_method)
        mask = jnp.broadcast_to(valid[..., None], grouped.shape[:-1])
        x = jnp.max(self.local(grouped, mask, train=train), axis=2)
        x = self.pointwise(x, valid, train=train, last_relu=False)
        return jnp.where(valid[..., None], jax.nn.relu(x + features), 0.0)
