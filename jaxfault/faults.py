"""Fault synthesis: channel failure, global occlusion and partial occlusion on normal clouds.

Each generator maps ``(cloud, key_or_seed, config) -> (faulted cloud, FaultInfo)``. The faulted
cloud is always a subset of the input points (nothing is moved or invented); ``FaultInfo.removed``
is the boolean mask of removed input points. Randomness comes only from the key (an integer seed
is turned into ``jax.random.key(seed)``), so a (scan, seed) pair gives the same fault in any
process and with any number of workers. Parameter ranges come from :class:`FaultConfig`, the
paper's values by default; where the paper gives none the choice is documented on the field.

Besides these cloud-level functions, the masks have fixed-shape, jittable forms over padded
arrays: :func:`global_occlusion_mask`, :func:`partial_occlusion_mask`, :func:`ring_failure_mask`.
The paper-faithful channel failure (``method="clusters"``: KMeans on z inside the dense band,
DBSCAN on xyz outside it) runs offline in numpy and scikit-learn.
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np
from sklearn.cluster import DBSCAN, KMeans

from jaxfault import CLASSES
from jaxfault.config import (
    ChannelFailureConfig,
    FaultConfig,
    GlobalOcclusionConfig,
    PartialOcclusionConfig,
)
from jaxfault.io import PointCloud
from jaxfault.preprocess import pad_to_bucket

CLASS_ID = {name: i for i, name in enumerate(CLASSES)}

__all__ = [
    "CHANNEL_METHODS",
    "FAULT_VARIANTS",
    "ChannelFailureConfig",
    "FaultConfig",
    "FaultInfo",
    "GENERATORS",
    "GlobalOcclusionConfig",
    "PartialOcclusionConfig",
    "apply_fault",
    "channel_failure",
    "fault_variant",
    "global_occlusion",
    "global_occlusion_mask",
    "partial_occlusion",
    "partial_occlusion_mask",
    "ring_failure_mask",
    "dense_band",
]


@dataclasses.dataclass(frozen=True)
class FaultInfo:
    """What a generator did.

    Attributes:
      class_id: label id in :data:`jaxfault.CLASSES`.
      params: the parameters drawn (plain Python numbers and lists).
      removed: bool (N,), the removed points of the input cloud.
    """

    class_id: int
    params: dict
    removed: np.ndarray

    @property
    def name(self) -> str:
        return CLASSES[self.class_id]


def _as_key(key_or_seed) -> jax.Array:
    if isinstance(key_or_seed, (int, np.integer)):
        return jax.random.key(int(key_or_seed))
    key = jnp.asarray(key_or_seed)
    if not jnp.issubdtype(key.dtype, jax.dtypes.prng_key):
        key = jax.random.wrap_key_data(key)
    return key


def _uniform(key, bounds, shape=()):
    return jax.random.uniform(key, shape, minval=bounds[0], maxval=bounds[1])


# --- jittable masks on padded arrays ---------------------------------------------------------


def global_occlusion_mask(
    key: jax.Array, valid: jax.Array, config: GlobalOcclusionConfig = GlobalOcclusionConfig()
) -> tuple[jax.Array, dict]:
    """Removed mask (N,) of global occlusion over valid points, and ``{"p_remove": p}``."""
    k_p, k_pts = jax.random.split(key)
    p = _uniform(k_p, config.p_remove)
    removed = valid & (jax.random.uniform(k_pts, valid.shape) < p)
    return removed, {"p_remove": p}


def partial_occlusion_mask(
    key: jax.Array,
    points: jax.Array,
    valid: jax.Array,
    config: PartialOcclusionConfig = PartialOcclusionConfig(),
) -> tuple[jax.Array, dict]:
    """Removed mask (N,) of partial occlusion and the drawn sector parameters.

    Up to ``n_sectors[1]`` sectors are drawn; the first K are active. A point is inside a
    sector when its horizontal range is at most rho_mask, its azimuth within width / 2 of the
    centre and its z within [z_low, z_high]; inside any active sector it is removed with that
    sector's r_del (one uniform draw per point, compared with the largest r_del covering it).
    """
    m = config.n_sectors[1]
    keys = jax.random.split(key, 8)
    k = jax.random.randint(keys[0], (), config.n_sectors[0], m + 1)
    centre = jax.random.uniform(keys[1], (m,), minval=0.0, maxval=360.0)
    width = _uniform(keys[2], config.width_deg, (m,))
    rho_mask = _uniform(keys[3], config.rho_mask, (m,))
    z_low = _uniform(keys[4], config.z_low, (m,))
    z_high = _uniform(keys[5], config.z_high, (m,))
    r_del = _uniform(keys[6], config.r_del, (m,))
    active = jnp.arange(m) < k
    azimuth = jnp.degrees(jnp.arctan2(points[:, 1], points[:, 0]))
    rho = jnp.hypot(points[:, 0], points[:, 1])
    offset = jnp.abs((azimuth[:, None] - centre[None, :] + 180.0) % 360.0 - 180.0)
    inside = (
        active[None, :]
        & (offset <= width[None, :] / 2)
        & (rho[:, None] <= rho_mask[None, :])
        & (points[:, 2:3] >= z_low[None, :])
        & (points[:, 2:3] <= z_high[None, :])
    )
    p_del = jnp.max(jnp.where(inside, r_del[None, :], 0.0), axis=1)
    removed = valid & (jax.random.uniform(keys[7], valid.shape) < p_del)
    params = {
        "n_sectors": k,
        "centre_deg": centre,
        "width_deg": width,
        "rho_mask": rho_mask,
        "z_low": z_low,
        "z_high": z_high,
        "r_del": r_del,
    }
    return removed, params


def ring_failure_mask(
    key: jax.Array,
    ring: jax.Array,
    valid: jax.Array,
    config: ChannelFailureConfig = ChannelFailureConfig(method="rings"),
) -> tuple[jax.Array, dict]:
    """Removed mask (N,) of whole dead channels: round(p_drop * n_rings) rings without
    replacement; returns ``{"p_drop": p, "dropped_rings": bool (n_rings,)}``."""
    k_p, k_perm = jax.random.split(key)
    p = _uniform(k_p, config.p_drop)
    count = jnp.round(p * config.n_rings).astype(jnp.int32)
    order = jax.random.permutation(k_perm, config.n_rings)
    dropped = jnp.zeros(config.n_rings, bool).at[order].set(jnp.arange(config.n_rings) < count)
    removed = valid & dropped[jnp.clip(ring, 0, config.n_rings - 1)]
    return removed, {"p_drop": p, "dropped_rings": dropped}


def dense_band(xyz: np.ndarray, config: ChannelFailureConfig) -> tuple[float, float]:
    """The z limits (metres) of the dense band of `xyz` (see :class:`ChannelFailureConfig`)."""
    if not config.band_around_ground or len(xyz) == 0:
        return config.z_band
    horizontal = np.hypot(xyz[:, 0], xyz[:, 1])
    near = (horizontal >= 1.0) & (horizontal < 20.0)  # nearer than 1 m: the ego vehicle
    z = xyz[near, 2] if np.count_nonzero(near) >= 100 else xyz[:, 2]
    low = np.floor(z.min() * 10) / 10
    counts, edges = np.histogram(z, bins=np.arange(low, z.max() + 0.2, 0.1))
    ground = float((edges[counts.argmax()] + edges[counts.argmax() + 1]) / 2)
    return ground - config.band_half_width, ground + config.band_half_width


# --- cloud-level generators ------------------------------------------------------------------


def _padded(cloud: PointCloud, ring: np.ndarray | None = None):
    points, valid = pad_to_bucket(cloud.xyz)
    ring_p = None
    if ring is not None:
        ring_p = np.zeros(len(valid), np.int32)
        ring_p[: len(cloud)] = ring
    return points, valid, ring_p


@functools.partial(jax.jit, static_argnums=2)
def _global_jit(key, valid, config):
    return global_occlusion_mask(key, valid, config)


@functools.partial(jax.jit, static_argnums=3)
def _partial_jit(key, points, valid, config):
    return partial_occlusion_mask(key, points, valid, config)


@functools.partial(jax.jit, static_argnums=3)
def _rings_jit(key, ring, valid, config):
    return ring_failure_mask(key, ring, valid, config)


def _cloud_rings(cloud: PointCloud) -> tuple[np.ndarray, int]:
    from jaxfault.sweep import rings_of  # the one boundary of rings (it imports no fault)

    rings = rings_of(cloud.xyz, cloud.ring)
    return rings.ring, rings.n_rings


def _to_python(params: dict) -> dict:
    return {k: np.asarray(v).tolist() for k, v in params.items()}


def _finish(cloud: PointCloud, name: str, removed: np.ndarray, params: dict):
    removed = np.asarray(removed)[: len(cloud)]
    return cloud.select(~removed), FaultInfo(CLASS_ID[name], _to_python(params), removed)


def global_occlusion(cloud, key_or_seed, config: GlobalOcclusionConfig = GlobalOcclusionConfig()):
    """Removes each point independently with probability p_remove ~ U[config.p_remove]."""
    _, valid, _ = _padded(cloud)
    removed, params = _global_jit(_as_key(key_or_seed), valid, config)
    return _finish(cloud, "global_occlusion", removed, params)


def partial_occlusion(
    cloud, key_or_seed, config: PartialOcclusionConfig = PartialOcclusionConfig()
):
    """Removes points inside K random cylindrical sectors (see :func:`partial_occlusion_mask`)."""
    points, valid, _ = _padded(cloud)
    removed, params = _partial_jit(_as_key(key_or_seed), points, valid, config)
    return _finish(cloud, "partial_occlusion", removed, params)


def channel_failure(cloud, key_or_seed, config: ChannelFailureConfig = ChannelFailureConfig()):
    """Removes a fraction p_drop of the cloud's clusters (``clusters``) or channels (``rings``)."""
    key = _as_key(key_or_seed)
    if config.method == "mixed":
        k_method, key = jax.random.split(key)
        method = "rings" if bool(jax.random.uniform(k_method) < 0.5) else "clusters"
        cloud, info = channel_failure(cloud, key, dataclasses.replace(config, method=method))
        return cloud, dataclasses.replace(info, params={**info.params, "method": method})
    if config.method == "rings":
        ring, n_rings = _cloud_rings(cloud)
        _, valid, ring_p = _padded(cloud, ring)
        removed, params = _rings_jit(
            key, ring_p, valid, dataclasses.replace(config, n_rings=max(n_rings, 1))
        )
        return _finish(cloud, "channel_failure", removed, params)
    removed, params = _cluster_failure(cloud.xyz, key, config)
    return _finish(cloud, "channel_failure", removed, params)


def cluster_labels(xyz: np.ndarray, config: ChannelFailureConfig, seed: int):
    """Cluster id per point (-1 for DBSCAN noise) and the number of clusters.

    Ids 0..n_kmeans-1 are the z clusters of the dense band, then the DBSCAN clusters.
    """
    labels = np.full(len(xyz), -1, np.int64)
    z = xyz[:, 2].astype(np.float64)
    z_low, z_high = dense_band(xyz, config)
    band = (z >= z_low) & (z <= z_high)
    n_band = 0
    if band.any():
        zb = z[band]
        stride = max(1, len(zb) // config.kmeans_fit_points)
        fit = np.sort(zb)[::stride, None]  # sorted: the fit subset does not depend on order
        n_band = min(config.n_kmeans, len(np.unique(fit)))
        km = KMeans(n_clusters=n_band, n_init=1, random_state=seed).fit(fit)
        # Re-index centres by z so cluster ids do not depend on KMeans' internal order.
        centres = np.sort(km.cluster_centers_[:, 0])
        edges = (centres[1:] + centres[:-1]) / 2
        labels[band] = np.searchsorted(edges, zb)
    outside = ~band
    n_db = 0
    if outside.sum() >= config.dbscan_min_samples:
        db = DBSCAN(eps=config.dbscan_eps, min_samples=config.dbscan_min_samples)
        points = xyz[outside].astype(np.float64)
        if len(points) <= config.dbscan_max_points:
            db_labels = db.fit(points).labels_
        else:  # voxels weighted by their points (see ChannelFailureConfig.dbscan_max_points)
            cell = np.floor(points / config.dbscan_voxel).astype(np.int64)
            cells, voxel, weight = np.unique(cell, axis=0, return_inverse=True, return_counts=True)
            centre = (cells + 0.5) * config.dbscan_voxel
            db_labels = db.fit(centre, sample_weight=weight).labels_[voxel.reshape(-1)]
        labels[outside] = np.where(db_labels >= 0, db_labels + n_band, -1)
        n_db = int(db_labels.max()) + 1
    return labels, n_band + n_db


def _cluster_failure(xyz: np.ndarray, key: jax.Array, config: ChannelFailureConfig):
    seed = int(jax.random.randint(key, (), 0, 2**31 - 1))
    rng = np.random.default_rng(seed)
    labels, n_clusters = cluster_labels(xyz, config, seed)
    p = float(rng.uniform(*config.p_drop))
    count = int(round(p * n_clusters))
    dropped = rng.choice(n_clusters, size=count, replace=False) if count else np.zeros(0, int)
    removed = np.isin(labels, dropped) & (labels >= 0)
    params = {
        "p_drop": p,
        "n_clusters": n_clusters,
        "dropped_clusters": np.sort(dropped),
        "cluster_seed": seed,
    }
    return removed, params


# Class name -> generator; a fault's FaultConfig section has the same name.
GENERATORS = {
    "channel_failure": channel_failure,
    "global_occlusion": global_occlusion,
    "partial_occlusion": partial_occlusion,
}
if tuple(GENERATORS) != CLASSES[1:]:
    raise RuntimeError(f"fault generators {tuple(GENERATORS)} do not match {CLASSES[1:]}")


def apply_fault(
    class_id: int, cloud: PointCloud, key_or_seed, config: FaultConfig = FaultConfig()
) -> tuple[PointCloud, FaultInfo]:
    """Applies the fault of label `class_id` (0 = normal leaves the cloud as it is), looked up
    by its class name in :data:`GENERATORS`."""
    if not 0 <= class_id < len(CLASSES):
        raise ValueError(f"class_id must be 0..{len(CLASSES) - 1}, got {class_id}")
    name = CLASSES[class_id]
    if name == "normal":
        return cloud, FaultInfo(0, {}, np.zeros(len(cloud), bool))
    return GENERATORS[name](cloud, key_or_seed, getattr(config, name))


# --- fault variants ------------------------------------------------------------------------
#
# A variant is a fault class with, for a channel failure, the method that draws it:
# ``class[/method]``. One table serves a stream's injected faults, the real-sweep checks and
# the stream benchmark.

CHANNEL_METHODS = ("clusters", "rings", "mixed")
# The variants every real sweep and benchmark episode is tested with, in this order.
FAULT_VARIANTS = (
    "channel_failure/clusters",
    "channel_failure/rings",
    "global_occlusion",
    "partial_occlusion",
)


def fault_variant(name: str, base: FaultConfig = FaultConfig()) -> tuple[int, FaultConfig]:
    """``(class id, config)`` of a variant ``class[/method]``: `base` with the channel
    failure's method set where the name gives one.

    Raises:
      ValueError: an unknown class, or a method that is not a channel failure's.
    """
    fault_class, _, method = name.partition("/")
    if fault_class not in CLASSES[1:]:
        raise ValueError(f"unknown fault class {fault_class!r}; one of {CLASSES[1:]}")
    if method:
        if fault_class != "channel_failure" or method not in CHANNEL_METHODS:
            raise ValueError(
                f"{name!r}: only channel_failure takes a method ({', '.join(CHANNEL_METHODS)})"
            )
        channel = dataclasses.replace(base.channel_failure, method=method)
        base = dataclasses.replace(base, channel_failure=channel)
    return CLASSES.index(fault_class), base
