"""Fault generators: subset semantics, the paper's statistics, jit equivalence, determinism."""

import dataclasses
import hashlib
import subprocess
import sys
import textwrap

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from jaxfault import CLASSES
from jaxfault.faults import (
    ChannelFailureConfig,
    GlobalOcclusionConfig,
    PartialOcclusionConfig,
    apply_fault,
    channel_failure,
    cluster_labels,
    dense_band,
    global_occlusion,
    global_occlusion_mask,
    partial_occlusion,
    partial_occlusion_mask,
    ring_failure_mask,
)
from jaxfault.io import PointCloud
from jaxfault.preprocess import range_filter
from jaxfault.sim import HDL32E_10HZ, simulate_scan
from jaxfault.sweep import rings_of

RINGS = ChannelFailureConfig(method="rings")
seeds = st.integers(0, 2**31 - 1)


@pytest.fixture(scope="module")
def scan() -> PointCloud:
    """A range-filtered simulated sweep, thinned to keep DBSCAN quick."""
    cloud = simulate_scan(2, "urban")
    cloud = cloud.select(np.asarray(range_filter(cloud.xyz)))
    return cloud.select(np.arange(len(cloud)) % 4 == 0)


def assert_subset(cloud, out, info):
    """Output is exactly the input minus the removed mask: nothing moved or invented."""
    assert info.removed.shape == (len(cloud),) and info.removed.dtype == bool
    np.testing.assert_array_equal(out.xyz, cloud.xyz[~info.removed])
    np.testing.assert_array_equal(out.ring, cloud.ring[~info.removed])
    np.testing.assert_array_equal(out.intensity, cloud.intensity[~info.removed])


@settings(max_examples=10)
@given(seed=seeds)
def test_global_occlusion_binomial(scan, seed):
    out, info = global_occlusion(scan, seed)
    assert_subset(scan, out, info)
    p, n = info.params["p_remove"], len(scan)
    assert 0.3 <= p <= 0.5
    # 5-sigma binomial interval around p_remove.
    assert abs(info.removed.mean() - p) <= 5 * np.sqrt(p * (1 - p) / n)
    assert info.class_id == CLASSES.index("global_occlusion") and info.name == "global_occlusion"


def _inside_sectors(xyz, params):
    az = np.degrees(np.arctan2(xyz[:, 1], xyz[:, 0]))
    rho = np.hypot(xyz[:, 0], xyz[:, 1])
    inside = np.zeros(len(xyz), bool)
    for j in range(params["n_sectors"]):
        offset = np.abs((az - params["centre_deg"][j] + 180) % 360 - 180)
        inside |= (
            (offset <= params["width_deg"][j] / 2 + 1e-4)
            & (rho <= params["rho_mask"][j] + 1e-4)
            & (xyz[:, 2] >= params["z_low"][j] - 1e-4)
            & (xyz[:, 2] <= params["z_high"][j] + 1e-4)
        )
    return inside


@settings(max_examples=10)
@given(seed=seeds)
def test_partial_occlusion_only_inside_sectors(scan, seed):
    out, info = partial_occlusion(scan, seed)
    assert_subset(scan, out, info)
    params = info.params
    assert 1 <= params["n_sectors"] <= 4
    k = params["n_sectors"]
    assert all(25 <= w <= 45 for w in params["width_deg"][:k])
    assert all(0.5 <= r <= 1.0 for r in params["r_del"][:k])
    inside = _inside_sectors(scan.xyz, params)
    assert not np.any(info.removed & ~inside), "a point outside every sector was removed"
    if inside.sum() > 200:  # at least half of the covered points go (r_del >= 0.5), minus noise
        assert info.removed.sum() >= 0.4 * inside.sum()


@settings(max_examples=6)
@given(seed=seeds)
def test_channel_failure_rings_whole_channels(scan, seed):
    out, info = channel_failure(scan, seed, RINGS)
    assert_subset(scan, out, info)
    dropped = np.flatnonzero(info.params["dropped_rings"])
    assert len(dropped) == round(info.params["p_drop"] * 32)
    np.testing.assert_array_equal(info.removed, np.isin(scan.ring, dropped))


def test_channel_failure_clusters_whole_clusters(scan):
    config = ChannelFailureConfig()
    for seed in range(3):
        out, info = channel_failure(scan, seed, config)
        assert_subset(scan, out, info)
        labels, n = cluster_labels(scan.xyz, config, info.params["cluster_seed"])
        assert n == info.params["n_clusters"] > config.n_kmeans  # band and DBSCAN clusters
        dropped = np.array(info.params["dropped_clusters"], int)
        assert len(dropped) == round(info.params["p_drop"] * n)
        assert 0.3 <= info.params["p_drop"] <= 0.8
        for c in range(n):  # every cluster goes whole or stays whole
            members = info.removed[labels == c]
            assert members.all() == (c in dropped) and members.any() == (c in dropped)
        assert not info.removed[labels < 0].any(), "DBSCAN noise is never removed"


def test_cluster_band_is_kmeans_on_z(scan):
    config = ChannelFailureConfig()
    labels, _ = cluster_labels(scan.xyz, config, 0)
    z = scan.xyz[:, 2]
    z_low, z_high = dense_band(scan.xyz, config)
    band = (z >= z_low) & (z <= z_high)
    assert set(np.unique(labels[band])) == set(range(config.n_kmeans))
    # z clusters are intervals: sorted by z, labels never decrease.
    assert np.all(np.diff(labels[band][np.argsort(z[band], kind="stable")]) >= 0)


def test_dense_band_follows_the_ground():
    # The same scene seen from 1.84 m and from 0.8 m: the band sits on the ground both times.
    for height in (1.84, 0.8):
        sensor = dataclasses.replace(HDL32E_10HZ, height=height, ego_body=False)
        cloud = simulate_scan(3, "urban", sensor=sensor)
        z_low, z_high = dense_band(cloud.xyz, ChannelFailureConfig())
        assert z_low < -height < z_high and z_high - z_low == pytest.approx(1.2)
    fixed = ChannelFailureConfig(band_around_ground=False)
    assert dense_band(cloud.xyz, fixed) == fixed.z_band


def test_dense_band_is_not_the_ego_roof():
    # nuScenes' own sweeps hold thousands of returns from the roof within 1 m of the sensor,
    # 1.4 m above the road: 80 % as many as the ground's densest 0.1 m of height in the shared
    # one. Here more than the ground's (a third of the sweep against a quarter).
    cloud = simulate_scan(3, "urban", sensor=dataclasses.replace(HDL32E_10HZ, ego_body=False))
    rng = np.random.default_rng(0)
    n = len(cloud) // 3
    angle, radius = rng.uniform(0, 2 * np.pi, n), rng.uniform(0.3, 0.95, n)
    roof = np.column_stack([radius * np.cos(angle), radius * np.sin(angle), np.full(n, -0.4)])
    z_low, z_high = dense_band(np.concatenate([cloud.xyz, roof]), ChannelFailureConfig())
    assert z_low < -HDL32E_10HZ.height < z_high


def test_rings_from_elevation_recovers_simulated_rings(scan):
    assert np.mean(rings_of(scan.xyz, None).ring == scan.ring) > 0.999
    no_ring = PointCloud(scan.xyz, scan.intensity)
    out, info = channel_failure(no_ring, 5, RINGS)
    _, with_ring = channel_failure(scan, 5, RINGS)
    assert np.mean(info.removed == with_ring.removed) > 0.999


def test_jit_equals_no_jit():
    key = jax.random.key(3)
    points = jax.random.normal(jax.random.key(1), (500, 3)) * 10
    valid = jnp.arange(500) < 450
    ring = jnp.arange(500) % 32
    for fn, args in (
        (global_occlusion_mask, (key, valid, GlobalOcclusionConfig())),
        (partial_occlusion_mask, (key, points, valid, PartialOcclusionConfig())),
        (ring_failure_mask, (key, ring, valid, RINGS)),
    ):
        eager, _ = fn(*args)
        jitted, _ = jax.jit(fn, static_argnums=len(args) - 1)(*args)
        np.testing.assert_array_equal(eager, jitted)
        assert not np.asarray(eager)[450:].any(), "padded points are never removed"


def test_key_and_seed_agree_and_configs_validate(scan):
    a = global_occlusion(scan, 7)[1].removed
    b = global_occlusion(scan, jax.random.key(7))[1].removed
    c = global_occlusion(scan, jax.random.PRNGKey(7))[1].removed
    np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(a, c)
    with pytest.raises(ValueError, match="p_remove"):
        GlobalOcclusionConfig(p_remove=(0.6, 0.2))
    with pytest.raises(ValueError, match="method"):
        ChannelFailureConfig(method="lasers")
    with pytest.raises(ValueError, match="n_sectors"):
        PartialOcclusionConfig(n_sectors=(0, 4))
    with pytest.raises(ValueError, match="class_id"):
        apply_fault(4, scan, 0)
    normal, info = apply_fault(0, scan, 0)
    assert normal is scan and not info.removed.any()


_HASH_SCRIPT = textwrap.dedent(
    """
    import hashlib, sys
    import numpy as np
    from jaxfault.faults import apply_fault
    from jaxfault.preprocess import range_filter
    from jaxfault.sim import HDL32E_10HZ, simulate_scan
    cloud = simulate_scan(2, "urban")
    cloud = cloud.select(np.asarray(range_filter(cloud.xyz)))
    cloud = cloud.select(np.arange(len(cloud)) % 4 == 0)
    h = hashlib.sha256()
    for class_id in (1, 2, 3):
        h.update(np.packbits(apply_fault(class_id, cloud, 11)[1].removed).tobytes())
    sys.stdout.write(h.hexdigest())
    """
)


def test_deterministic_across_processes(scan):
    out = subprocess.run(
        [sys.executable, "-c", _HASH_SCRIPT], capture_output=True, text=True, check=True
    )
    h = hashlib.sha256()
    for class_id in (1, 2, 3):
        h.update(np.packbits(apply_fault(class_id, scan, 11)[1].removed).tobytes())
    assert out.stdout == h.hexdigest()
