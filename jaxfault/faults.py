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
from jaxfault.grid import estimate_rings
from jaxfault.io import PointCloud
from jaxfault.preprocess import pad_to_bucket

__all__ = [
    "ChannelFailureConfig",
    "FaultConfig",
    "FaultInfo",
    "GlobalOcclusionConfig",
    "PartialOcclusionConfig",
    "apply_fault",
    "channel_failure",
    "global_occlusion",
    "global_occlusion_mask",
    "partial_occlusion",
    "partial_occlusion_mask",
    "ring_failure_mask",
    "dense_band",
]


def _check_range(name, value, low=-np.inf, high=np.inf):
    if len(value) != 2 or not low <= value[0] <= value[1] <= high:
        raise ValueError(f"{name} must be a (low, high) pair within [{low}, {high}], got {value}")


@dataclasses.dataclass(frozen=True)
class ChannelFailureConfig:
    """Channel failure.

    Attributes:
      method: ``clusters`` (the paper's), ``rings`` (whole laser channels, jittable) or
        ``mixed`` (each draw picks one of the two with even odds, from its key: a channel
        failure on a real sensor is dead lasers as often as it is lost structures).
      z_band: the dense band ``[z_min^K, z_max^K]`` in metres, sensor frame. The paper gives no
        numbers; for an HDL-32E about 1.84 m above the road the ground lies near z = -1.84, and
        most returns of a sweep lie on it, so the default band is the ground +- 0.6 m (road,
        curbs, kerb-side clutter). Everything above it (walls, vehicles, trees) is "sparse".
      n_kmeans: KMeans clusters on z inside the band (paper: 50).
      kmeans_fit_points: KMeans is fitted on an evenly strided subset of at most this many band
        points, then every band point is assigned to its nearest centre (same clusters on 1-D
        data, a fraction of the time).
      dbscan_eps, dbscan_min_samples: DBSCAN on xyz outside the band (paper: 0.5 m, 5).
        DBSCAN noise points belong to no cluster and are never removed: channel failure stays a
        removal of whole structures, unlike global occlusion's point-by-point removal.
      p_drop: range of the fraction of clusters (or of the cloud's channels) removed
        (paper: U[0.3, 0.8]).
      n_rings: laser channels assumed by the jittable :func:`ring_failure_mask` when called
        directly; :func:`channel_failure` uses the cloud's own ring count (its ``ring`` field,
        or rings estimated from elevation by :func:`jaxfault.grid.estimate_rings`).
      band_around_ground: centre the dense band on the cloud's ground, the mode of the z
        histogram (0.1 m bins) of the points within 20 m horizontally, +- `band_half_width`;
        `z_band` is then unused. Mounting heights differ between vehicles, and a fixed band
        would miss the ground of a sensor 0.5 m or 2.5 m above it. False uses `z_band`.
      band_half_width: half height of that band, metres.
    """

    method: str = "clusters"
    z_band: tuple[float, float] = (-2.44, -1.24)
    n_kmeans: int = 50
    kmeans_fit_points: int = 8192
    dbscan_eps: float = 0.5
    dbscan_min_samples: int = 5
    p_drop: tuple[float, float] = (0.3, 0.8)
    n_rings: int = 32
    band_around_ground: bool = True
    band_half_width: float = 0.6

    def __post_init__(self):
        if self.method not in ("clusters", "rings", "mixed"):
            raise ValueError(
                f"channel failure method must be clusters, rings or mixed, got {self.method!r}"
            )
        _check_range("p_drop", self.p_drop, 0.0, 1.0)
        _check_range("z_band", self.z_band)


@dataclasses.dataclass(frozen=True)
class GlobalOcclusionConfig:
    """Global occlusion: each point removed independently with p_remove ~ U[range] (paper)."""

    p_remove: tuple[float, float] = (0.3, 0.5)

    def __post_init__(self):
        _check_range("p_remove", self.p_remove, 0.0, 1.0)


@dataclasses.dataclass(frozen=True)
class PartialOcclusionConfig:
    """Partial occlusion: K cylindrical sectors, points inside removed with probability r_del.

    Attributes:
      n_sectors: K ~ U{low..high} (paper: 1..4).
      width_deg: sector azimuth width ~ U[range] (paper: 25-45 degrees); centre ~ U[0, 360).
      rho_mask: sector radius limit ~ U[range], metres. The paper gives no distribution; 10 m is
        a nearby obstacle or a smear on the window that still lets far returns through, 50 m
        (the range box) blocks the whole sector.
      z_low, z_high: the sector's vertical range, each ~ U[range] in metres (sensor frame). The
        paper gives none; the defaults always reach below the ground (z < -1.84) half of the time
        or more and up to between 0.5 m and the top of the box.
      r_del: deletion probability inside a sector ~ U[range] (paper: 0.5-1.0).
    """

    n_sectors: tuple[int, int] = (1, 4)
    width_deg: tuple[float, float] = (25.0, 45.0)
    rho_mask: tuple[float, float] = (10.0, 50.0)
    z_low: tuple[float, float] = (-3.0, -2.0)
    z_high: tuple[float, float] = (0.5, 3.0)
    r_del: tuple[float, float] = (0.5, 1.0)

    def __post_init__(self):
        if not 1 <= self.n_sectors[0] <= self.n_sectors[1]:
            raise ValueError(f"n_sectors must satisfy 1 <= low <= high, got {self.n_sectors}")
        for name in ("width_deg", "rho_mask", "z_low", "z_high"):
            _check_range(name, getattr(self, name))
        _check_range("r_del", self.r_del, 0.0, 1.0)


@dataclasses.dataclass(frozen=True)
class FaultConfig:
    channel_failure: ChannelFailureConfig = ChannelFailureConfig()
    global_occlusion: GlobalOcclusionConfig = GlobalOcclusionConfig()
    partial_occlusion: PartialOcclusionConfig = PartialOcclusionConfig()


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
    near = np.hypot(xyz[:, 0], xyz[:, 1]) < 20.0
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
    return estimate_rings(cloud.xyz, cloud.ring)


def _to_python(params: dict) -> dict:
    return {k: np.asarray(v).tolist() for k, v in params.items()}


def _finish(cloud: PointCloud, class_id: int, removed: np.ndarray, params: dict):
    removed = np.asarray(removed)[: len(cloud)]
    return cloud.select(~removed), FaultInfo(class_id, _to_python(params), removed)


def global_occlusion(cloud, key_or_seed, config: GlobalOcclusionConfig = GlobalOcclusionConfig()):
    """Removes each point independently with probability p_remove ~ U[config.p_remove]."""
    _, valid, _ = _padded(cloud)
    removed, params = _global_jit(_as_key(key_or_seed), valid, config)
    return _finish(cloud, CLASSES.index("global_occlusion"), removed, params)


def partial_occlusion(
    cloud, key_or_seed, config: PartialOcclusionConfig = PartialOcclusionConfig()
):
    """Removes points inside K random cylindrical sectors (see :func:`partial_occlusion_mask`)."""
    points, valid, _ = _padded(cloud)
    removed, params = _partial_jit(_as_key(key_or_seed), points, valid, config)
    return _finish(cloud, CLASSES.index("partial_occlusion"), removed, params)


def channel_failure(cloud, key_or_seed, config: ChannelFailureConfig = ChannelFailureConfig()):
    """Removes a fraction p_drop of the cloud's clusters (``clusters``) or channels (``rings``)."""
    class_id = CLASSES.index("channel_failure")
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
        return _finish(cloud, class_id, removed, params)
    removed, params = _cluster_failure(cloud.xyz, key, config)
    return _finish(cloud, class_id, removed, params)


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
        db_labels = db.fit(xyz[outside].astype(np.float64)).labels_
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


def apply_fault(
    class_id: int, cloud: PointCloud, key_or_seed, config: FaultConfig = FaultConfig()
) -> tuple[PointCloud, FaultInfo]:
    """Applies the fault of label `class_id` (0 = normal leaves the cloud as it is)."""
    if class_id == 0:
        return cloud, FaultInfo(0, {}, np.zeros(len(cloud), bool))
    if class_id == 1:
        return channel_failure(cloud, key_or_seed, config.channel_failure)
    if class_id == 2:
        return global_occlusion(cloud, key_or_seed, config.global_occlusion)
    if class_id == 3:
        return partial_occlusion(cloud, key_or_seed, config.partial_occlusion)
    raise ValueError(f"class_id must be 0..{len(CLASSES) - 1}, got {class_id}")
