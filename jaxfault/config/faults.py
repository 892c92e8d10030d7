"""The fault generators' configurations (:mod:`jaxfault.faults` draws with them; the paper's
distributions are the defaults)."""

from __future__ import annotations

import dataclasses
import math

__all__ = ["ChannelFailureConfig", "FaultConfig", "GlobalOcclusionConfig", "PartialOcclusionConfig"]


def _check_range(name, value, low=-math.inf, high=math.inf):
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
      dbscan_max_points: above this many points outside the band (a 128-beam sweep holds
        several hundred thousand), DBSCAN runs on `dbscan_voxel` m voxels, each weighted by
        its points (``sample_weight``), and every point takes its voxel's cluster: exact
        DBSCAN keeps every neighbourhood in memory, over 20 GB for a dense 128-beam sweep.
      p_drop: range of the fraction of clusters (or of the cloud's channels) removed
        (paper: U[0.3, 0.8]).
      n_rings: laser channels assumed by the jittable :func:`jaxfault.faults.ring_failure_mask`
        when called directly; :func:`jaxfault.faults.channel_failure` uses the cloud's own ring
        count (its ``ring`` field, or rings recovered by :func:`jaxfault.sweep.rings_of`).
      band_around_ground: centre the dense band on the cloud's ground, the mode of the z
        histogram (0.1 m bins) of the points 1-20 m away horizontally (nearer ones are the
        ego vehicle: a roof is no ground), +- `band_half_width`;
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
    dbscan_max_points: int = 60_000
    dbscan_voxel: float = 0.1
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
    """The three fault generators' configurations, one per fault class."""

    channel_failure: ChannelFailureConfig = ChannelFailureConfig()
    global_occlusion: GlobalOcclusionConfig = GlobalOcclusionConfig()
    partial_occlusion: PartialOcclusionConfig = PartialOcclusionConfig()
