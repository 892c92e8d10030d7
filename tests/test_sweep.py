"""One owner of "raw sweep -> model input": the host and traced forms agree, bad rings fail."""

import dataclasses

import jax
import numpy as np
import pytest
from conftest import tilted

from jaxfault.config import DataConfig
from jaxfault.faults import ChannelFailureConfig, FaultConfig, apply_fault
from jaxfault.io import PointCloud
from jaxfault.sim import PRESETS, simulate_scan
from jaxfault.sweep import measure, returns, traced

DATA = DataConfig()
TRACED = jax.jit(lambda xyz, valid, ring: traced(xyz, valid, ring, DATA))


def _padded(xyz, ring, size=131072):
    """A sweep padded to a fixed size, the padding rows neither valid nor at the origin."""
    n = len(xyz)
    out = np.full((size, 3), 5.0, np.float32)
    out[:n] = xyz
    rings = np.full(size, 7, np.int32)
    rings[:n] = ring
    return out, np.arange(size) < n, rings


@pytest.mark.parametrize(
    "sensor,family", [("hdl32e", "urban"), ("vlp16", "rural"), ("os1_128", "highway")]
)
def test_traced_equals_host_measure(sensor, family):
    cloud = simulate_scan(3, family, sensor=PRESETS[sensor])
    faulted, _ = apply_fault(1, returns(cloud, DATA), jax.random.key(2), FaultConfig())
    for xyz, ring in ((cloud.xyz, cloud.ring), (faulted.xyz, faulted.ring)):
        host = measure(xyz, ring, DATA)
        points, sampled, grid = TRACED(*_padded(xyz, ring))
        np.testing.assert_array_equal(np.asarray(sampled), host.valid)
        np.testing.assert_array_equal(np.asarray(points), host.points)
        np.testing.assert_allclose(np.asarray(grid), host.grid, atol=1e-6)
        assert host.grid[..., 0].max() > 0.5  # a measured grid, not an empty one


def test_traced_grid_of_a_dual_return_sweep_and_an_empty_one():
    cloud = simulate_scan(1, "urban")
    keep = np.random.default_rng(0).random(len(cloud.xyz)) < 0.7
    # Every firing reported twice (strongest and last), then 30 % of the returns thinned.
    xyz = np.repeat(cloud.xyz, 2, axis=0)[np.repeat(keep, 2)]
    ring = np.repeat(cloud.ring, 2)[np.repeat(keep, 2)]
    host = measure(xyz, ring, DATA)
    assert host.cells.returns_per_firing == 2
    np.testing.assert_allclose(np.asarray(TRACED(*_padded(xyz, ring))[2]), host.grid, atol=1e-6)
    empty = np.zeros((10, 3), np.float32)
    assert not np.asarray(TRACED(*_padded(empty, np.zeros(10, np.int32)))[2]).any()


def test_measure_recovers_rings_once_and_checks_them():
    cloud = simulate_scan(0, "urban")
    ringless = measure(cloud.xyz, None, DATA)
    assert ringless.rings.source != "field" and ringless.rings.trusted
    with_field = measure(cloud.xyz, cloud.ring, DATA)
    assert with_field.rings.source == "field"
    np.testing.assert_array_equal(measure(cloud.xyz, with_field.rings, DATA).grid, with_field.grid)
    with pytest.raises(ValueError, match="ring must be"):
        measure(cloud.xyz, cloud.ring[:-1], DATA)
    with pytest.raises(ValueError, match="ring must be"):
        measure(cloud.xyz, cloud.ring.astype(np.float32), DATA)
    with pytest.raises(ValueError, match=">= 0"):
        measure(cloud.xyz, cloud.ring - 1, DATA)
    with pytest.raises(ValueError, match=r"\(N, 3\)"):
        measure(cloud.xyz[:, :2], None, DATA)
    points_only = measure(cloud.xyz, None, DATA, cells=False)
    assert points_only.grid is None and points_only.n_points == ringless.n_points


def test_returns_keep_the_rings_recovered_on_the_raw_sweep():
    cloud = simulate_scan(2, "rural")
    raw = PointCloud(np.concatenate([cloud.xyz, np.zeros((50, 3), np.float32)]))
    out = returns(raw, DATA)
    assert len(out) == len(cloud.xyz) and out.ring is not None
    assert measure(out.xyz, out.ring, DATA).rings.source == "field"
    # A channel failure acts on those rings: every return of a failed ring goes.
    failed, info = apply_fault(
        1, out, jax.random.key(0), FaultConfig(channel_failure=ChannelFailureConfig(method="rings"))
    )
    assert len(failed) < len(out) and info.params


def _real_or_sim(name):
    from conftest import REALDATA

    from jaxfault.io import read_points

    path = REALDATA / name
    return read_points(path) if path.is_file() else None


@pytest.mark.parametrize("name", ["rsrubyplus.npz", "av2_vlp32c_lower.npz", "sim"])
def test_traced_grid_against_a_rig_equals_the_host_one(name):
    """Masked cells, sparse rings scaled, absent lasers left out: the same in both forms."""
    from jaxfault.rig import Rig

    cloud = simulate_scan(2, "urban") if name == "sim" else _real_or_sim(name)
    if cloud is None:
        pytest.skip(f"{name}: no shared real sweeps here")
    rig = Rig.learn([cloud], DATA)
    if name == "sim":  # a rig whose lowest two lasers never return, and a hidden sector
        mask = rig.mask.copy()
        mask[:2] = True
        mask[:, 5:8] = True
        rig = dataclasses.replace(rig, mask=mask)
    faulted, _ = apply_fault(3, returns(cloud, DATA), jax.random.key(1), FaultConfig())
    run = jax.jit(lambda xyz, valid, ring, tables: traced(xyz, valid, ring, DATA, tables))
    for xyz, ring in ((cloud.xyz, cloud.ring), (faulted.xyz, faulted.ring)):
        host = measure(xyz, ring, DATA, rig=rig)
        grid = run(*_padded(xyz, ring), rig.tables())[2]
        np.testing.assert_allclose(np.asarray(grid), host.grid, atol=1e-6)
        assert not np.allclose(host.grid, measure(xyz, ring, DATA).grid)  # the rig mattered


@pytest.mark.parametrize("name", ["hdl32e", "os1_64"])
def test_a_tilted_unit_is_measured_in_its_own_frame(name):
    """A ring-less sweep of a unit pitched 15 degrees and rolled 5, in the vehicle's frame:
    the rings found there carry the turn, and the model's points and the firing grid are
    measured in the unit's frame, as for the level sweep (in the turned frame every cone's
    azimuths bunch on one side, and its points lean)."""
    cloud = simulate_scan(2, "urban", sensor=PRESETS[name])
    data = DataConfig()
    level = measure(cloud.xyz, None, data)
    xyz = tilted(cloud.xyz, 15.0, 5.0).astype(np.float32)
    turned = measure(xyz, None, data)
    assert turned.rings.layout.rotation is not None, turned.rings.describe()
    as_tilted = measure(xyz, dataclasses.replace(turned.rings, layout=None), data)  # same ids
    off = np.abs(turned.grid - level.grid).mean()
    assert off < 0.5 * np.abs(as_tilted.grid - level.grid).mean()
    assert off < 0.01
    # Levelled, the points' heights are the sensor frame's (the turn about z aside).
    assert np.abs(turned.rings.level(xyz)[:, 2] - cloud.xyz[:, 2]).max() < 0.02
