"""Firing-grid occupancy: the sweep's own firing step, rings from elevation, the grid's cells
against what the faults do, on simulated sensors of every kind and on real sweeps."""

import dataclasses

import numpy as np
import pytest

from jaxfault.grid import (
    GridConfig,
    firing_step,
    occupancy_grid,
    returns_per_firing,
    ring_cells,
)
from jaxfault.io import PointCloud, read_points
from jaxfault.sim import PRESETS, at_rate, simulate_scan
from jaxfault.sweep import rings_of


def _rings(xyz, ring=None):
    found = rings_of(xyz, ring)
    return found.ring, found.n_rings


def _azimuth(xyz):
    return np.mod(np.arctan2(xyz[:, 1], xyz[:, 0]), 2 * np.pi)


@pytest.mark.parametrize("name", ["hdl32e", "hdl32e_20hz", "vlp16", "vlp32c", "os1_64"])
def test_firing_step_recovers_the_presets_firings(name):
    sensor = PRESETS[name]
    cloud = simulate_scan(2, "urban", sensor=sensor)
    step = firing_step(_azimuth(cloud.xyz), cloud.ring)
    assert 2 * np.pi / step == pytest.approx(sensor.firings_per_rev, rel=0.005)


def test_firing_step_survives_heavy_thinning():
    cloud = simulate_scan(2, "urban")
    keep = np.random.default_rng(0).random(len(cloud)) > 0.45  # global occlusion at 45 %
    thin = cloud.select(keep)
    step = firing_step(_azimuth(thin.xyz), thin.ring)
    assert 2 * np.pi / step == pytest.approx(2168, rel=0.005)
    assert firing_step(np.zeros(3), np.zeros(3, int)) == 0.0  # too few returns to tell


@pytest.mark.parametrize("name", ["hdl32e", "vlp16", "os1_64"])
def test_rings_from_elevation(name):
    cloud = simulate_scan(4, "urban", sensor=PRESETS[name])
    ring, n = _rings(cloud.xyz)
    present = np.unique(cloud.ring)
    assert n == len(present)
    # Rank among the rings present is the true ring's rank.
    assert np.mean(present[ring] == cloud.ring) > 0.99
    given, n_given = _rings(cloud.xyz, cloud.ring)
    np.testing.assert_array_equal(given, cloud.ring) and n_given == cloud.ring.max() + 1


def test_rings_from_elevation_on_a_low_mount():
    """Mounted 0.6 m up, the lowest lasers meet the road within 3 m: they are found too."""
    sensor = dataclasses.replace(PRESETS["hdl32e"], height=0.6, ego_body=False)
    cloud = simulate_scan(4, "urban", sensor=sensor)
    assert np.percentile(np.hypot(cloud.xyz[:, 0], cloud.xyz[:, 1])[cloud.ring < 8], 90) < 3.0
    ring, n = _rings(cloud.xyz)
    assert n == 32 and np.mean(ring == cloud.ring) > 0.99


def test_dead_lasers_show_as_rings_without_points():
    from jaxfault.faults import ChannelFailureConfig, channel_failure

    cloud = simulate_scan(1, "urban")
    failed, info = channel_failure(cloud, 3, ChannelFailureConfig(method="rings"))
    dead = int(np.sum(info.params["dropped_rings"]))
    ring, n = _rings(failed.xyz)  # no ring field: from elevation alone
    found_dead = n - len(np.unique(ring))
    # Dead lasers between live ones leave wider gaps between elevation peaks; most are found
    # (two dead neighbours in a row can hide one another), none is invented.
    assert dead >= found_dead >= 0.6 * dead > 0


def test_grid_of_a_clean_sweep_and_of_faults():
    cloud = simulate_scan(5, "urban")
    config = GridConfig(sectors=36, ring_groups=8)
    clean = occupancy_grid(cloud.xyz, cloud.ring, config)
    assert clean.features.shape == (8, 36, 4) and clean.features.dtype == np.float32
    assert clean.firings == pytest.approx(2168, rel=0.005) and clean.n_rings == 32
    ground = clean.features[:3, :, 0]  # the lowest rings see the road all round
    assert np.median(ground) > 0.8
    assert clean.features[..., 2].mean() < 0.05  # few short gaps in a clean sweep

    rng = np.random.default_rng(1)
    thinned = cloud.select(rng.random(len(cloud)) > 0.4)
    g = occupancy_grid(thinned.xyz, thinned.ring, config).features
    live = clean.features[..., 0] > 0.5
    # Global occlusion: occupancy falls by about p_remove, short gaps per return rise to ~p.
    ratio = np.median(g[..., 0][live] / clean.features[..., 0][live])
    assert ratio == pytest.approx(0.6, abs=0.05)
    assert np.median(g[..., 2][live]) > 0.25

    azimuth = np.degrees(_azimuth(cloud.xyz))
    blocked = cloud.select(~((azimuth >= 100) & (azimuth < 140)))
    b = occupancy_grid(blocked.xyz, blocked.ring, config).features
    assert np.all(b[:, 10:14, 0] == 0) and np.all(b[:, 10:14, 1] == 1)
    np.testing.assert_allclose(b[:, 20:, 0], clean.features[:, 20:, 0])

    dead = cloud.select(cloud.ring >= 4)  # all four rings of group 0 dead
    d = occupancy_grid(dead.xyz, dead.ring, config).features
    assert np.all(d[0, :, 1] == 1.0) and np.all(d[1:, :, 1] <= clean.features[1:, :, 1] + 1e-6)


def test_grid_reads_the_same_at_every_spin_rate_and_beam_count():
    means = []
    for sensor in (
        PRESETS["hdl32e"],
        at_rate(PRESETS["hdl32e"], 20.0),
        at_rate(PRESETS["hdl32e"], 5.0),
    ):
        cloud = simulate_scan(6, "urban", sensor=sensor)
        means.append(occupancy_grid(cloud.xyz, cloud.ring).features[..., 0].mean())
    assert max(means) - min(means) < 0.03  # point counts differ four-fold
    for name in ("vlp16", "os1_128"):
        cloud = simulate_scan(6, "urban", sensor=PRESETS[name])
        grid = occupancy_grid(cloud.xyz, cloud.ring)
        assert grid.features.shape == (8, 36, 4)
        assert grid.firings == pytest.approx(PRESETS[name].firings_per_rev, rel=0.005)


def test_empty_and_tiny_sweeps_give_an_empty_grid():
    empty = occupancy_grid(np.zeros((0, 3)), np.zeros(0, np.int32))
    assert empty.firings == 0 and not empty.features.any()
    tiny = occupancy_grid(np.array([[5.0, 0.0, 0.0], [0.0, 5.0, 0.0]]), np.zeros(2, np.int32))
    assert tiny.firings == 0 and not tiny.features.any()


def test_imperfect_units_lose_returns_deterministically():
    base = PRESETS["hdl32e"]
    worn = dataclasses.replace(base, beam_dropout=0.05, gap_rate=0.005, near_loss=0.3, weak_beams=2)
    clean = simulate_scan(7, "urban", sensor=base)
    a, b = simulate_scan(7, "urban", sensor=worn), simulate_scan(7, "urban", sensor=worn)
    np.testing.assert_array_equal(a.xyz, b.xyz)
    assert 0.6 * len(clean) < len(a) < 0.97 * len(clean)
    g_clean = occupancy_grid(clean.xyz, clean.ring).features
    g_worn = occupancy_grid(a.xyz, a.ring).features
    assert g_worn[..., 3].mean() > 2 * g_clean[..., 3].mean()  # gap runs of 3-8 slots


def _dual_return(cloud):
    """Every firing reported twice (strongest and last, one surface): each return duplicated,
    the second a little farther along its beam."""
    xyz = np.concatenate([cloud.xyz, cloud.xyz * 1.002])
    return PointCloud(xyz, ring=np.concatenate([cloud.ring, cloud.ring]))


def test_dual_return_sweeps_are_judged_per_return():
    cloud = simulate_scan(5, "urban")
    dual = _dual_return(cloud)
    assert returns_per_firing(cloud.xyz, cloud.ring) == 1
    assert returns_per_firing(dual.xyz, dual.ring) == 2
    assert returns_per_firing(dual.xyz, _rings(dual.xyz)[0]) == 2  # rings from elevation
    single, double = ring_cells(cloud.xyz, cloud.ring), ring_cells(dual.xyz, dual.ring)
    assert double.returns_per_firing == 2 and double.firings == single.firings
    np.testing.assert_allclose(double.counts, single.counts)
    # Global occlusion on a dual-return unit: a random 40 % of the returns removed empties
    # only 16 % of its firings, but the grid reads the 40 %.
    rng = np.random.default_rng(3)
    for p_remove in (0.3, 0.5):
        thinned = dual.select(rng.random(len(dual)) > p_remove)
        cells = ring_cells(thinned.xyz, thinned.ring)
        assert cells.returns_per_firing == 2
        ratio = cells.counts.sum() / single.counts.sum()
        assert ratio == pytest.approx(1 - p_remove, abs=0.02)
        features = occupancy_grid(thinned.xyz, thinned.ring).features
        clean = occupancy_grid(dual.xyz, dual.ring).features
        assert features[..., 0].mean() < clean[..., 0].mean() - 0.2
    # Thinning a single-return sweep never makes it look dual.
    half = cloud.select(rng.random(len(cloud)) > 0.5)
    assert returns_per_firing(half.xyz, half.ring) == 1


def test_real_dual_return_sweeps(realdata):
    for name, mode in (("pandar40p.npz", 2), ("pandarqt64.npz", 2), ("vlp16.npz", 1),
                       ("pandarxt32.npz", 1), ("nuscenes_hdl32e.pcd.bin", 1)):  # fmt: skip
        cloud = read_points(realdata / name)
        returns = np.any(cloud.xyz != 0, axis=1)
        ring = _rings(cloud.xyz, cloud.ring)[0][returns]
        assert returns_per_firing(cloud.xyz[returns], ring) == mode, name


def test_real_sweeps(realdata):
    nuscenes = read_points(realdata / "nuscenes_hdl32e.pcd.bin")
    far = np.linalg.norm(nuscenes.xyz, axis=1) > 1.0  # no-returns lie near the origin
    grid = occupancy_grid(nuscenes.xyz[far], nuscenes.ring[far])
    assert grid.firings == pytest.approx(1084, rel=0.015) and grid.n_rings == 32
    # Ring-less real sweeps: rings from elevation, HDL-32E and HDL-64E.
    gicp = read_points(realdata / "hdl32e_fastgicp.pcd")
    gicp = PointCloud(gicp.xyz[np.linalg.norm(gicp.xyz, axis=1) > 1.0])
    grid = occupancy_grid(gicp.xyz, _rings(gicp.xyz)[0])
    assert grid.n_rings == 32 and grid.firings == pytest.approx(2170, rel=0.03)
    kitti = read_points(realdata / "kitti_hdl64e.bin")
    assert 60 <= rings_of(kitti.xyz, None).n_rings <= 70  # 64 lasers in two irregular blocks
    # A PandarXT-32 indoors: its lower 16 lasers return only from within 3 m.
    xt32 = read_points(realdata / "pandarxt32.npz")
    assert rings_of(xt32.xyz, None).n_rings == 32


def test_a_mount_hides_the_lowest_beams_in_its_window():
    base = PRESETS["hdl32e"]
    all_round = dataclasses.replace(base, mount_block_deg=-20.0)
    cloud = simulate_scan(8, "urban", sensor=all_round)
    low = np.sort(base.elevations_deg) <= -20.0
    assert not np.isin(cloud.ring, np.flatnonzero(low)).any()
    assert np.isin(np.flatnonzero(~low), cloud.ring).all()
    behind = dataclasses.replace(base, mount_block_deg=-20.0, mount_block_azimuth=(180.0, 90.0))
    cloud = simulate_scan(8, "urban", sensor=behind)
    azimuth = np.degrees(_azimuth(cloud.xyz))
    hidden = np.isin(cloud.ring, np.flatnonzero(low)) & (np.abs(azimuth - 180.0) < 45.0)
    assert not hidden.any() and np.isin(cloud.ring, np.flatnonzero(low)).any()


def test_the_grid_needs_ring_ids():
    xyz = np.array([[5.0, 0.0, 0.0], [0.0, 5.0, 0.0]])
    with pytest.raises(ValueError, match="rings_of"):
        ring_cells(xyz, None)
    with pytest.raises(ValueError, match="integers like the sweep"):
        ring_cells(xyz, np.zeros(3, np.int32))


def test_spread_sample_is_short_and_samples_every_laser_alike():
    from jaxfault.geometry import SHARE_SAMPLE, STRIDES, sample_stride, spread_sample

    assert sample_stride(2 * SHARE_SAMPLE) == 1
    assert sample_stride(2 * SHARE_SAMPLE + 1) == STRIDES[0]
    for lasers in (16, 32, 40, 64, 80, 96, 128):
        for firings in (1800, 4000):  # points in firing order: laser = index % lasers
            idx = np.arange(lasers * firings)
            sample = spread_sample(idx)
            assert len(sample) <= 2 * SHARE_SAMPLE
            per_laser = np.bincount(sample % lasers, minlength=lasers)
            assert per_laser.min() >= 0.9 * per_laser.max(), (lasers, firings)
    huge = np.arange(2 * SHARE_SAMPLE * STRIDES[-1] * 2)
    assert sample_stride(len(huge)) == STRIDES[-1] and len(spread_sample(huge)) > 2 * SHARE_SAMPLE
