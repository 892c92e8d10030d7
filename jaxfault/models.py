"""The hybrid 3D-GCN + Transformer network and the Table I baselines, behind one interface.

Every model is an ``nnx.Module`` called as ``model(points[B, N, 3], valid[B, N], grid=None, *,
key=None, knn_method="auto")`` and returns logits ``[B, 4]`` over :data:`jaxfault.CLASSES`;
``knn_method`` is the neighbour search of every kNN inside (:mod:`jaxfault.graph`, the same
neighbours whichever it is), and ``grid[B, G, S, 4]`` is
the sweep's firing-grid occupancy (:mod:`jaxfault.grid`), read by a model built with
``occupancy=True`` (``grid``, the grid-only model, reads nothing else) and ignored by the
others. A key means training behaviour
(dropout, batch statistics, keyed random subsets); ``key=None`` is evaluation: deterministic,
running statistics, and invariant to the order of the points. Padded points (``valid`` false)
never contribute. :func:`create_model` builds any of them from a :class:`ModelConfig`;
:func:`split_model` and :func:`make_predict` give the pure, jitted prediction function.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import nnx

from jaxfault.config import MODELS, ModelConfig
from jaxfault.graph import METHODS as KNN_METHODS
from jaxfault.graph import gather_neighbours, knn
from jaxfault.nn.gcn import GraphConv, Pool, SurfaceConv
from jaxfault.nn.sampling import select_subset
from jaxfault.nn.setabstraction import InvResMLP, SetAbstraction, SharedMLP
from jaxfault.nn.transformer import EncoderLayer

__all__ = [
    "MODELS",
    "SPLIT_MODELS",
    "ModelConfig",
    "create_model",
    "make_predict",
    "make_predict_halves",
    "param_count",
    "split_model",
]


def _masked_max(features, valid):
    """Global max over valid points (B, N, C) -> (B, C); 0 for a cloud with none."""
    pooled = jnp.max(jnp.where(valid[..., None], features, -jnp.inf), axis=1)
    return jnp.where(jnp.isfinite(pooled), pooled, 0.0)


def _masked_mean(features, valid):
    """Mean over valid points (B, N, C) -> (B, C); 0 for a cloud with none."""
    count = jnp.maximum(jnp.sum(valid, axis=1, keepdims=True), 1)
    return jnp.sum(jnp.where(valid[..., None], features, 0.0), axis=1) / count


def sorted_sector_max(points, features, valid, sectors: int):
    """(B, sectors * C): the max of the features of each azimuth sector (0 for an empty one),
    sorted ascending per channel across the sectors."""
    azimuth = jnp.arctan2(points[..., 1], points[..., 0])
    index = jnp.clip(
        ((azimuth + jnp.pi) / (2 * jnp.pi) * sectors).astype(jnp.int32), 0, sectors - 1
    )
    member = (index[..., None] == jnp.arange(sectors)[None, None, :]) & valid[..., None]
    masked = jnp.where(member[..., None], features[:, :, None, :], -jnp.inf)  # (B, N, S, C)
    per_sector = jnp.max(masked, axis=1)
    per_sector = jnp.where(jnp.isfinite(per_sector), per_sector, 0.0)
    return jnp.sort(per_sector, axis=1).reshape(points.shape[0], -1)


def point_scale_features(points, neighbours, valid):
    """(B, N, 3): range / 50 m, z / 3 m and log10 of the mean distance to the neighbours;
    zero at padded points."""
    offsets = gather_neighbours(points, neighbours) - points[:, :, None, :]
    spacing = jnp.mean(jnp.sqrt(jnp.sum(jnp.square(offsets), axis=-1) + 1e-12), axis=-1)
    feats = jnp.stack(
        [
            jnp.linalg.norm(points, axis=-1) / 50.0,
            points[..., 2] / 3.0,
            jnp.log10(jnp.maximum(spacing, 1e-3)),
        ],
        axis=-1,
    )
    return jnp.where(valid[..., None], feats, 0.0)


class OccupancyBranch(nnx.Module):
    """grid (B, G, S, 4) -> (B, 2W): circular convolutions over the S azimuth sectors with the
    G ring groups x 4 channels as input features, then max and mean over the sectors."""

    def __init__(self, groups: int, width: int, *, rngs: nnx.Rngs):
        self.groups = groups
        self.conv1 = nnx.Conv(groups * 4, width, kernel_size=(3,), padding="CIRCULAR", rngs=rngs)
        self.conv2 = nnx.Conv(width, width, kernel_size=(3,), padding="CIRCULAR", rngs=rngs)
        self.norm = nnx.LayerNorm(width, rngs=rngs)

    def __call__(self, grid):
        b, g, s, c = grid.shape
        if g != self.groups or c != 4:
            raise ValueError(f"grid must be (B, {self.groups}, S, 4), got {grid.shape}")
        x = jnp.transpose(grid, (0, 2, 1, 3)).reshape(b, s, g * c)
        x = jax.nn.relu(self.conv1(x))
        x = jax.nn.relu(self.norm(self.conv2(x)))
        return jnp.concatenate([jnp.max(x, axis=1), jnp.mean(x, axis=1)], axis=-1)


def _occupancy(branch: OccupancyBranch, grid):
    if grid is None:
        raise ValueError("this model has an occupancy branch: pass grid[B, G, S, 4]")
    return branch(grid)


def _optional_occupancy(c: ModelConfig, pooled: int, rngs: nnx.Rngs):
    """``(branch or None, pooled width with it)``: a baseline's occupancy branch where the
    config asks for one, so that every Table I row can read the same grid."""
    if not c.occupancy:
        return None, pooled
    branch = OccupancyBranch(c.occupancy_groups, c.occupancy_width, rngs=rngs)
    return branch, pooled + 2 * c.occupancy_width


def _with_occupancy(branch: OccupancyBranch | None, pooled, grid):
    if branch is None:
        return pooled
    return jnp.concatenate([pooled, _occupancy(branch, grid)], axis=-1)


def _keys(key, n):
    return [None] * n if key is None else list(jax.random.split(key, n))


class Hybrid(nnx.Module):
    """kNN -> surface conv -> Transformer -> h * h' -> L graph convs -> max -> linear."""

    def __init__(self, c: ModelConfig, *, rngs: nnx.Rngs):
        self.k, self.token_set, self.token_stride = c.k, c.token_set, c.token_stride
        self.surface = SurfaceConv(c.dim, c.support_num, rngs=rngs)
        self.pool = c.pool
        self.embed = nnx.Linear(3, c.dim, rngs=rngs) if c.point_features else None
        self.position = nnx.Linear(3, c.dim, rngs=rngs)  # positions for the attention
        self.encoder = nnx.List(
            [
                EncoderLayer(c.dim, c.num_heads, c.mlp_dim, query_chunk=c.query_chunk, rngs=rngs)
                for _ in range(c.num_layers)
            ]
        )
        self.norm = nnx.LayerNorm(c.dim, rngs=rngs)
        widths = [c.dim] + [c.gcn_width] * c.gcn_layers
        self.convs = nnx.List(
            [
                GraphConv(a, b, c.support_num, rngs=rngs)
                for a, b in zip(widths[:-1], widths[1:], strict=True)
            ]
        )
        self.sectors = c.sectors
        pooled = c.gcn_width * {"max": 1, "maxmean": 2, "sectors": 1 + c.sectors}[c.pool]
        if c.occupancy:
            self.occupancy = OccupancyBranch(c.occupancy_groups, c.occupancy_width, rngs=rngs)
            pooled += 2 * c.occupancy_width
        else:
            self.occupancy = None
        self.head = nnx.Linear(pooled, c.num_classes, rngs=rngs)
        if c.gcn_norm:
            self.norms = nnx.List([nnx.LayerNorm(w, rngs=rngs) for w in widths])
        else:
            self.norms = None

    def _norm(self, i, x):
        return x if self.norms is None else self.norms[i](x)

    def __call__(self, points, valid, grid=None, *, key=None, knn_method="auto"):
        return self.classify(self.pool_points(points, valid, key=key, knn_method=knn_method), grid)

    def pool_points(self, points, valid, *, key=None, knn_method="auto"):
        """(B, D) the pooled point features: every layer that reads the points, none that
        reads the grid (a caller may run it while the grid is still being measured)."""
        neighbours = knn(points, self.k, valid, method=knn_method)
        local = self.surface(points, neighbours, valid)
        if self.embed is not None:
            local = local + self.embed(point_scale_features(points, neighbours, valid))
        local = jax.nn.relu(self._norm(0, local))
        x = local + self.position(points)
        b, n, _ = points.shape
        if self.token_set == "all":
            tokens = jnp.broadcast_to(jnp.arange(n), (b, n))
            token_valid = valid
        else:
            m = max(1, n // self.token_stride)
            tokens, token_valid = select_subset(points, valid, m, key, rate=self.token_stride)
        for layer in self.encoder:
            x = layer(x, tokens, token_valid)
        features = local * self.norm(x)  # element-wise fusion, paper eq. 19
        for i, conv in enumerate(self.convs, 1):
            features = jax.nn.relu(self._norm(i, conv(points, neighbours, valid, features)))
        pooled = _masked_max(features, valid)
        if self.pool == "maxmean":
            pooled = jnp.concatenate([pooled, _masked_mean(features, valid)], axis=-1)
        elif self.pool == "sectors":
            sector = sorted_sector_max(points, features, valid, self.sectors)
            pooled = jnp.concatenate([pooled, sector], axis=-1)
        return pooled

    def classify(self, pooled, grid=None):
        """Logits (B, classes) of :meth:`pool_points`' features and the grid (if read)."""
        if self.occupancy is not None:
            pooled = jnp.concatenate([pooled, _occupancy(self.occupancy, grid)], axis=-1)
        return self.head(pooled)


class _Head(nnx.Module):
    """Linear -> (Dropout) -> BatchNorm -> ReLU stages, then a linear classifier."""

    def __init__(self, in_features, widths, num_classes, dropout, *, rngs: nnx.Rngs):
        dims = (in_features, *widths)
        self.linears = nnx.List(
            [nnx.Linear(a, b, rngs=rngs) for a, b in zip(dims[:-1], dims[1:], strict=True)]
        )
        self.norms = nnx.List([nnx.BatchNorm(b, rngs=rngs) for b in widths])
        self.dropout = nnx.Dropout(dropout)
        self.out = nnx.Linear(dims[-1], num_classes, rngs=rngs)

    def __call__(self, x, *, key=None):
        for linear, norm, k in zip(
            self.linears, self.norms, _keys(key, len(self.norms)), strict=True
        ):
            x = self.dropout(linear(x), deterministic=key is None, rngs=k)
            x = jax.nn.relu(norm(x, use_running_average=key is None))
        return self.out(x)


class GCN3D(nnx.Module):
    """The 3D-GCN classifier: surface conv 32, conv 64, pool, conv 128, 256, pool, conv 1024,
    global max, Linear 256 -> Dropout 0.3 -> BatchNorm -> ReLU -> Linear."""

    def __init__(self, c: ModelConfig, *, rngs: nnx.Rngs):
        w, s = c.gcn3d_widths, c.support_num
        self.k = c.k
        self.conv0 = SurfaceConv(w[0], s, rngs=rngs)
        self.conv1 = GraphConv(w[0], w[1], s, rngs=rngs)
        self.pool1 = Pool(c.gcn3d_pool)
        self.conv2 = GraphConv(w[1], w[2], s, rngs=rngs)
        self.conv3 = GraphConv(w[2], w[3], s, rngs=rngs)
        self.pool2 = Pool(c.gcn3d_pool)
        self.conv4 = GraphConv(w[3], w[4], s, rngs=rngs)
        pooled = w[4]
        if c.occupancy:  # the hybrid's option, here too, so that Table I can show both
            self.occupancy = OccupancyBranch(c.occupancy_groups, c.occupancy_width, rngs=rngs)
            pooled += 2 * c.occupancy_width
        else:
            self.occupancy = None
        self.head = _Head(pooled, (256,), c.num_classes, 0.3, rngs=rngs)

    def __call__(self, points, valid, grid=None, *, key=None, knn_method="auto"):
        k_pool1, k_pool2, k_head = _keys(key, 3)
        nb = knn(points, self.k, valid, method=knn_method)
        f = jax.nn.relu(self.conv0(points, nb, valid))
        f = jax.nn.relu(self.conv1(points, nb, valid, f))
        points, valid, f = self.pool1(points, valid, f, key=k_pool1, knn_method=knn_method)
        nb = knn(points, self.k, valid, method=knn_method)
        f = jax.nn.relu(self.conv2(points, nb, valid, f))
        f = jax.nn.relu(self.conv3(points, nb, valid, f))
        points, valid, f = self.pool2(points, valid, f, key=k_pool2, knn_method=knn_method)
        nb = knn(points, self.k, valid, method=knn_method)
        f = self.conv4(points, nb, valid, f)
        pooled = _masked_max(f, valid)
        if self.occupancy is not None:
            pooled = jnp.concatenate([pooled, _occupancy(self.occupancy, grid)], axis=-1)
        return self.head(pooled, key=k_head)


class PointNet2(nnx.Module):
    """PointNet++ SSG classification: SA(512, 32: 64-64-128), SA(128, 64: 128-128-256),
    SA(all: 256-512-1024), then 512 -> 256 -> classes with BatchNorm and dropout."""

    def __init__(self, c: ModelConfig, *, rngs: nnx.Rngs):
        self.sa1 = SetAbstraction(
            c.sa_npoints[0], c.sa_radii[0], c.sa_nsamples[0], 0, (64, 64, 128), rngs=rngs
        )
        self.sa2 = SetAbstraction(
            c.sa_npoints[1], c.sa_radii[1], c.sa_nsamples[1], 128, (128, 128, 256), rngs=rngs
        )
        self.sa3 = SetAbstraction(None, 0.0, 0, 256, (256, 512, 1024), rngs=rngs)
        self.occupancy, pooled = _optional_occupancy(c, 1024, rngs)
        self.head = _Head(pooled, (512, 256), c.num_classes, c.dropout, rngs=rngs)

    def __call__(self, points, valid, grid=None, *, key=None, knn_method="auto"):
        k1, k2, k3, k_head = _keys(key, 4)
        p1, v1, f1 = self.sa1(points, valid, None, key=k1, knn_method=knn_method)
        p2, v2, f2 = self.sa2(p1, v1, f1, key=k2, knn_method=knn_method)
        pooled = _with_occupancy(self.occupancy, self.sa3(p2, v2, f2, key=k3), grid)
        return self.head(pooled, key=k_head)


class PointNeXt(nnx.Module):
    """PointNeXt-S style: stem MLP, then per stage a strided set abstraction (1/4 of the
    points) followed by `next_blocks` inverted-residual MLP blocks, global max, MLP head."""

    def __init__(self, c: ModelConfig, *, rngs: nnx.Rngs):
        self.stem = SharedMLP(3, (c.next_width,), rngs=rngs)
        widths = (c.next_width, *c.next_channels)
        stages = zip(widths[:-1], widths[1:], c.next_radii, c.next_blocks, strict=True)
        downs, blocks = [], []
        for a, b, r, n in stages:
            downs.append(SetAbstraction(None, r, 32, a, (b,), stride=4, rngs=rngs))
            blocks.append(
                nnx.List([InvResMLP(b, r, 32, c.next_expansion, rngs=rngs) for _ in range(n)])
            )
        self.downs, self.blocks = nnx.List(downs), nnx.List(blocks)
        self.occupancy, pooled = _optional_occupancy(c, widths[-1], rngs)
        self.head = _Head(pooled, c.next_head, c.num_classes, c.dropout, rngs=rngs)

    def __call__(self, points, valid, grid=None, *, key=None, knn_method="auto"):
        keys = iter(_keys(key, len(self.downs) + sum(map(len, self.blocks)) + 1))
        f = self.stem(points, valid, train=key is not None)
        for down, blocks in zip(self.downs, self.blocks, strict=True):
            points, valid, f = down(points, valid, f, key=next(keys), knn_method=knn_method)
            for block in blocks:
                f = block(points, valid, f, key=next(keys), knn_method=knn_method)
        pooled = _with_occupancy(self.occupancy, _masked_max(f, valid), grid)
        return self.head(pooled, key=next(keys))


def range_image(points, valid, shape: tuple[int, int], elevation_deg=(-31.33, 11.33)):
    """Spherical projection (B, H, W, 3): occupancy, range / 50 m, (z + 3 m) / 6 m per pixel,
    the maximum over the points falling in it (order independent). Rows span `elevation_deg`
    (low, high) in degrees (by default the HDL-32E's), columns the full turn."""
    h, w = shape
    low, high = elevation_deg
    rng = jnp.linalg.norm(points, axis=-1)
    elevation = jnp.degrees(jnp.arctan2(points[..., 2], jnp.hypot(points[..., 0], points[..., 1])))
    azimuth = jnp.arctan2(points[..., 1], points[..., 0])
    row = jnp.clip(((high - elevation) / (high - low) * h).astype(jnp.int32), 0, h - 1)
    col = jnp.clip(((azimuth + jnp.pi) / (2 * jnp.pi) * w).astype(jnp.int32), 0, w - 1)
    values = jnp.stack([jnp.ones_like(rng), rng / 50.0, (points[..., 2] + 3.0) / 6.0], -1)
    values = jnp.where(valid[..., None], jnp.clip(values, 0.0, None), 0.0)

    def one(r, cl, v):
        return jnp.zeros((h, w, 3)).at[r, cl].max(v)

    return jax.vmap(one)(row, col, values)


class CNN(nnx.Module):
    """A 2-D CNN over the range image of the sampled points: per stage two 3x3 conv +
    BatchNorm + ReLU, 2x2 max pooling between stages, global max, linear classifier."""

    def __init__(self, c: ModelConfig, *, rngs: nnx.Rngs):
        self.image = c.cnn_image
        self.elevation = c.cnn_elevation_deg
        widths = (3, *c.cnn_channels)
        convs, norms = [], []
        for a, b in zip(widths[:-1], widths[1:], strict=True):
            convs += [nnx.Conv(a, b, (3, 3), rngs=rngs), nnx.Conv(b, b, (3, 3), rngs=rngs)]
            norms += [nnx.BatchNorm(b, rngs=rngs), nnx.BatchNorm(b, rngs=rngs)]
        self.convs, self.norms = nnx.List(convs), nnx.List(norms)
        self.dropout = nnx.Dropout(c.dropout)
        self.occupancy, pooled = _optional_occupancy(c, widths[-1], rngs)
        self.out = nnx.Linear(pooled, c.num_classes, rngs=rngs)

    def __call__(self, points, valid, grid=None, *, key=None, knn_method="auto"):
        del knn_method  # no neighbour search: the one interface of every model
        x = range_image(points, valid, self.image, self.elevation)
        for i, (conv, norm) in enumerate(zip(self.convs, self.norms, strict=True)):
            x = jax.nn.relu(norm(conv(x), use_running_average=key is None))
            if i % 2 == 1 and i < len(self.convs) - 1:
                x = nnx.max_pool(x, (2, 2), strides=(2, 2))
        x = _with_occupancy(self.occupancy, jnp.max(x, axis=(1, 2)), grid)
        return self.out(self.dropout(x, deterministic=key is None, rngs=key))


class GridOnly(nnx.Module):
    """The firing-grid occupancy alone: the occupancy branch, then Linear 64 -> BatchNorm ->
    ReLU -> Linear. It reads no point: what the grid gives by itself."""

    def __init__(self, c: ModelConfig, *, rngs: nnx.Rngs):
        self.occupancy = OccupancyBranch(c.occupancy_groups, c.occupancy_width, rngs=rngs)
        self.head = _Head(2 * c.occupancy_width, (64,), c.num_classes, 0.0, rngs=rngs)

    def __call__(self, points, valid, grid=None, *, key=None, knn_method="auto"):
        del points, valid, knn_method  # the one interface of every model
        return self.head(_occupancy(self.occupancy, grid), key=key)


def create_model(config: ModelConfig, *, rngs: nnx.Rngs) -> nnx.Module:
    """Builds the model named by ``config.name``."""
    if config.name == "hybrid":
        return Hybrid(config, rngs=rngs)
    elif config.name == "gcn3d":
        return GCN3D(config, rngs=rngs)
    elif config.name == "pointnet2":
        return PointNet2(config, rngs=rngs)
    elif config.name == "pointnext":
        return PointNeXt(config, rngs=rngs)
    elif config.name == "cnn":
        return CNN(config, rngs=rngs)
    elif config.name == "grid":
        return GridOnly(config, rngs=rngs)
    raise ValueError(f"model name must be one of {MODELS}, got {config.name!r}")


def param_count(model: nnx.Module) -> int:
    """Number of trainable parameters (batch statistics excluded)."""
    return sum(x.size for x in jax.tree.leaves(nnx.state(model, nnx.Param)))


def split_model(model: nnx.Module):
    """``(graphdef, params, rest)``: the model as pure pytrees (rest holds batch statistics)."""
    return nnx.split(model, nnx.Param, ...)


def make_predict(graphdef, knn_method: str = "auto"):
    """The pure evaluation function ``predict(params, rest, points, valid, grid=None) ->
    logits``, jitted: it compiles once per input shape.

    Args:
      graphdef: the model's structure (:func:`split_model`).
      knn_method: the neighbour search every kNN of the model uses (``auto``, ``tree`` or
        ``blocked``, see :mod:`jaxfault.graph`). It is fixed for the returned function, so
        what it computes never depends on what was traced before (a serialized artifact
        needs ``blocked``: a KD-tree callback cannot be exported).
    """
    if knn_method not in KNN_METHODS:
        raise ValueError(f"knn_method must be one of {KNN_METHODS}, got {knn_method!r}")

    @jax.jit
    def predict(params, rest, points, valid, grid=None):
        return nnx.merge(graphdef, params, rest)(points, valid, grid, knn_method=knn_method)

    return predict


# Models with a point half that reads no grid (``pool_points``, then ``classify``).
SPLIT_MODELS = ("hybrid",)


def make_predict_halves(graphdef, name: str, knn_method: str = "auto"):
    """:func:`make_predict` in two jitted halves for a model of :data:`SPLIT_MODELS`:
    ``(points_half(params, rest, points, valid) -> pooled, head(params, rest, pooled, grid)
    -> logits)``, or None for another model (`name` is its ``ModelConfig.name``). A caller
    can run the first half while it measures the grid; together they give
    :func:`make_predict`'s logits up to float rounding."""
    if knn_method not in KNN_METHODS:
        raise ValueError(f"knn_method must be one of {KNN_METHODS}, got {knn_method!r}")
    if name not in SPLIT_MODELS:
        return None

    @jax.jit
    def points_half(params, rest, points, valid):
        model = nnx.merge(graphdef, params, rest)
        return model.pool_points(points, valid, knn_method=knn_method)

    @jax.jit
    def head(params, rest, pooled, grid=None):
        return nnx.merge(graphdef, params, rest).classify(pooled, grid)

    return points_half, head
