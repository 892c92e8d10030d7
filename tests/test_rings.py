"""Ring recovery without a ring field: real sweeps in file order and shuffled, simulated units
(tilted, pitching over the sweep, shuffled), streams that keep ring ids, and sweeps whose rings
cannot be recovered."""

import dataclasses

import jax
import numpy as np
import pytest
from conftest import REALDATA, tilted
from hypothesis import given, settings
from hypothesis import strategies as st

from jaxfault.config import DataConfig
from jaxfault.faults import apply_fault, fault_variant
from jaxfault.grid import returns_mask
from jaxfault.io import read_points
from jaxfault.rings import (
    NO_RETURN,
    RingTracker,
    elevation_deg,
    field_table,
    recover_rings,
    ring_accuracy,
)
from jaxfault.rings.cones import SweepAngles, geometry_rings, with_dead
from jaxfault.sensors import CATALOGUE
from jaxfault.sim import PRESETS, simulate_scan
from jaxfault.sweep import returns

# Measured by benchmarks/real.py and stated in benchmarks/README.md: strict xfails, so that a
# change that recovers them makes the suite say so.
KNOWN_UNRECOVERED = {
    "rsbpearl.npz": "dome unit, its upper lasers see only near returns: 0.901 of returns right",
    "rsrubyplus.npz": "lasers 0.1 degree apart, returns 3 m out (parallax): 0.680 right",
}


def _ringed_sweeps():
    if not REALDATA.is_dir():
        return [pytest.param(None, marks=pytest.mark.skip(reason=f"no real sweeps at {REALDATA}"))]
    names = []
    for path in sorted(REALDATA.iterdir()):
        if path.suffix not in (".bin", ".pcd", ".npz") or read_points(path).ring is None:
            continue
        marks = ()
        if path.name in KNOWN_UNRECOVERED:
            marks = pytest.mark.xfail(strict=True, reason=KNOWN_UNRECOVERED[path.name])
        names.append(pytest.param(path.name, marks=marks))
    return names


@pytest.mark.parametrize("name", _ringed_sweeps())
def test_real_sweep_rings_in_file_order(name):
    cloud = read_points(REALDATA / name)
    keep = returns_mask(cloud.xyz, NO_RETURN)
    found = recover_rings(cloud.xyz)
    assert found.trusted, found.describe()
    # A level sweep is judged as it is: no tilt found from its cones, nor from its field.
    assert found.turn is None and recover_rings(cloud.xyz, cloud.ring).turn is None
    assert ring_accuracy(found.ring[keep], cloud.ring[keep]) >= 0.99, found.describe()


def test_ring_field_is_used_as_it_is():
    cloud = simulate_scan(0, "urban")
    found = recover_rings(cloud.xyz, cloud.ring)
    assert found.source == "field" and found.confidence == 1.0
    np.testing.assert_array_equal(found.ring, cloud.ring)
    with pytest.raises(ValueError, match="like the sweep"):
        recover_rings(cloud.xyz, cloud.ring[:-1])


def test_a_ring_field_names_the_table_it_fits_and_its_lasers():
    # A VLP-16 whose top laser never returns: 15 rings seen, the sensor's 16 named.
    cloud = simulate_scan(0, "urban", sensor=PRESETS["vlp16"])
    top = np.argmax(PRESETS["vlp16"].elevations_deg)
    keep = cloud.ring != top
    assert field_table(cloud.xyz[keep], cloud.ring[keep]) == (PRESETS["vlp16"].name, 16)
    cloud = simulate_scan(1, "urban", sensor=PRESETS["hdl32e"])
    assert field_table(cloud.xyz, cloud.ring) == (PRESETS["hdl32e"].name, 32)
    # Rings that fit no published table: none named.
    bent = cloud.xyz.copy()
    bent[:, 2] *= 1.0 + 0.05 * cloud.ring / 31  # each ring's elevation off by up to 5 %
    assert field_table(bent, cloud.ring) == (None, None)


@pytest.mark.parametrize(
    "name,pitch,roll",
    [("hdl32e", 0.0, 0.0), ("vlp16", 3.0, -2.0), ("hdl64e", 0.0, 0.0), ("os1_128", 8.0, 0.0),
     ("vls128", 0.0, 0.0), ("pandar64", -5.0, 4.0), ("os2_32", 0.0, 0.0)],
)  # fmt: skip
def test_simulated_units_file_order_and_shuffled(name, pitch, roll):
    sensor = dataclasses.replace(PRESETS[name], pitch_deg=pitch, roll_deg=roll)
    cloud = simulate_scan(3, "urban", sensor=sensor)
    found = recover_rings(cloud.xyz)
    assert found.trusted, found.describe()
    assert ring_accuracy(found.ring, cloud.ring) >= 0.99, found.describe()
    perm = np.random.default_rng(0).permutation(len(cloud))
    shuffled = recover_rings(cloud.xyz[perm])
    assert ring_accuracy(shuffled.ring, cloud.ring[perm]) >= 0.97, shuffled.describe()


def test_pitching_unit_in_a_deskewed_frame():
    """A frame that pitches by up to 0.6 degree over the turn (a vehicle-frame or deskewed
    cloud): the elevation varies with azimuth; geometry still finds the rings, shuffled."""
    cloud = simulate_scan(5, "urban", sensor=PRESETS["hdl32e"])
    azimuth = np.arctan2(cloud.xyz[:, 1], cloud.xyz[:, 0])
    pitch = np.radians(0.6 * np.sin(azimuth))
    x, z = cloud.xyz[:, 0], cloud.xyz[:, 2]
    xyz = cloud.xyz.copy()
    xyz[:, 0] = np.cos(pitch) * x + np.sin(pitch) * z
    xyz[:, 2] = -np.sin(pitch) * x + np.cos(pitch) * z
    perm = np.random.default_rng(1).permutation(len(xyz))
    found = recover_rings(xyz[perm])
    assert ring_accuracy(found.ring, cloud.ring[perm]) >= 0.95, found.describe()


@pytest.mark.parametrize(
    "name,pitch,roll",
    [("os1_64", 15.0, 5.0), ("pandar_qt128", 15.0, 5.0), ("os2_128", 15.0, 5.0),
     ("rs_bpearl", 15.0, 5.0), ("hdl64e", 2.0, 0.0), ("vls128", 3.0, 1.0)],
)  # fmt: skip
def test_tilted_units_in_a_vehicle_frame(name, pitch, roll):
    """Dense uniform tables and a dome pitched 15 degrees and rolled 5, and dense units
    tilted by a few degrees, their points in the vehicle's frame: the spin axis is found from
    the cones themselves (the band of directions leans towards the scene by 2-4 degrees, more
    than these units' gaps), and the rings' layout carries the turn. (Before: 1-22 % of the
    returns right, or not trusted; 9 % for the HDL-64E tilted 2 degrees.)"""
    cloud = simulate_scan(5, "urban", sensor=PRESETS[name])
    found = recover_rings(tilted(cloud.xyz, pitch, roll))
    assert found.trusted, found.describe()
    assert ring_accuracy(found.ring, cloud.ring) >= 0.99, found.describe()
    assert found.layout.rotation is not None


@pytest.mark.parametrize(
    "name,least,off", [("nuscenes_hdl32e.pcd.bin", (0.99, 0.99), 0.3),
                       ("ouster_os1_128.npz", (0.99, 0.99), 0.3),
                       ("rsbpearl.npz", (0.85, 0.70), 0.6)],
)  # fmt: skip
# The RS-Bpearl dome at 30 degrees: 0.704 right, 0.769 before cones split by parallax were
# merged (the pair merged there, 0.1 degree apart between lasers 2.8 apart, is one laser; what
# is lost lies elsewhere in the turned dome's irregular gaps, not traced).
def test_real_sweeps_tilted_in_a_vehicle_frame(name, least, off):
    """Real sweeps turned as a tilted unit's vehicle-frame cloud (pitch 15 and roll 5, pitch 30
    and roll 10), without their ring field and with it: the nuScenes sweep's firing blocks are
    ranked by the cones' elevations about the unit's own axis (in the tilted frame its ids came
    out of order: 0.53 right, reported sure); the OS1-128's axis is found (before: not
    trusted); the RS-Bpearl dome as level (0.90) at 15 degrees. Levelled, the elevations are
    the sensor frame's (within 0.3 degree; the dome's, its returns mostly near, within 0.6)."""
    path = REALDATA / name
    if not path.is_file():
        pytest.skip(f"no real sweeps at {REALDATA}")
    cloud = read_points(path)
    keep = returns_mask(cloud.xyz, NO_RETURN)
    for (pitch, roll), at_least in zip(((15.0, 5.0), (30.0, 10.0)), least, strict=True):
        xyz = tilted(cloud.xyz, pitch, roll)
        true = np.degrees(np.arccos(np.cos(np.radians(pitch)) * np.cos(np.radians(roll))))
        for found in (recover_rings(xyz), recover_rings(xyz, cloud.ring)):  # without, with field
            assert found.trusted, found.describe()
            assert ring_accuracy(found.ring[keep], cloud.ring[keep]) >= at_least, found.describe()
            assert abs(np.degrees(np.arccos(found.turn[2, 2])) - true) < off
            # Levelled, every return's elevation is the sensor frame's, within `off` degree.
            level = found.level(xyz)[keep]
            assert np.abs(elevation_deg(level) - elevation_deg(cloud.xyz[keep])).max() < off


def test_stream_keeps_ring_ids_when_the_lowest_lasers_die():
    sensor = PRESETS["vlp16"]
    tracker = RingTracker(learn=2)
    for seed in range(2):
        tracker(simulate_scan(seed, "urban", sensor=sensor).xyz)
    assert tracker.layout is not None
    cloud = simulate_scan(7, "urban", sensor=sensor)
    alive = cloud.ring >= 3  # the three lowest lasers dead
    found = tracker(cloud.xyz[alive])
    assert found.n_rings == 16
    assert ring_accuracy(found.ring, cloud.ring[alive]) >= 0.99
    assert np.array_equal(np.unique(found.ring), np.arange(3, 16))


def test_noise_is_not_trusted():
    rng = np.random.default_rng(0)
    xyz = rng.normal(size=(20000, 3)) * np.array([20.0, 20.0, 3.0])
    found = recover_rings(xyz)
    assert not found.trusted, found.describe()


@pytest.mark.parametrize("n", [0, 1, 20, 150])
def test_sweeps_with_few_or_no_returns(n):
    xyz = np.zeros((400, 3))  # no-returns at the origin
    xyz[:n] = np.random.default_rng(0).normal(size=(n, 3)) * 5.0
    found = recover_rings(xyz)
    assert found.ring.shape == (400,) and not found.trusted, found.describe()


def test_medians_per_label_are_the_lower_medians():
    from jaxfault.rings.cones import medians

    rng = np.random.default_rng(3)
    for labels in (rng.integers(-2, 40, 3000), rng.integers(0, 5, 3000) * 50_000):
        values = np.round(rng.normal(0.0, 3.0, len(labels)), 1)  # ties within a label
        n = 45
        expected = np.full(n, np.nan)
        for i in range(n):
            group = np.sort(values[labels == i])
            if len(group):
                expected[i] = group[(len(group) - 1) // 2]
        np.testing.assert_array_equal(medians(values, labels, n), expected)


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_azimuth_is_the_modulo_of_arctan2_bit_for_bit(dtype):
    from jaxfault.rings import azimuth

    rng = np.random.default_rng(5)
    xyz = rng.normal(size=(20_000, 3)) * rng.choice([1e-30, 1e-6, 1.0, 1e4], size=(20_000, 1))
    xyz[:8, :2] = [[0.0, 0.0], [-0.0, 0.0], [0.0, -0.0], [-0.0, -0.0],
                   [-1.0, 0.0], [-1.0, -0.0], [1.0, -0.0], [-1.0, -1e-300]]  # fmt: skip
    xyz = xyz.astype(dtype)
    expected = np.mod(np.arctan2(xyz[:, 1], xyz[:, 0]), 2 * np.pi)
    got = azimuth(xyz)
    assert got.dtype == expected.dtype == dtype
    np.testing.assert_array_equal(got.view(f"u{got.itemsize}"), expected.view(f"u{got.itemsize}"))


def test_dead_lasers_on_a_real_sweep_still_match_its_table():
    """The real PandarXT-32 sweep (no ring field) with 20 of its 32 lasers dead (a keyed draw
    of the dead-laser fault), its returns numbered afresh: the 12 live cones match the
    published table, though the lowest live laser, seen only near the unit, lies half a gap
    off its table elevation; the dead lasers keep their ids (before: 11 cones from geometry,
    17 % of the returns right)."""
    faulted = next(_dead_laser_draws("pandarxt32.npz", [5]))
    found = recover_rings(faulted.xyz)
    assert found.source == "table" and found.n_rings == 32, found.describe()
    assert np.mean(found.ring == faulted.ring) >= 0.9  # the same ids, not shifted ones


@pytest.mark.parametrize("name, seed", [("pandar_ot128", 0), ("pandar_ot128", 1), ("pandar64", 1)])
def test_a_dense_unit_with_most_lasers_dead_keeps_its_table(name, seed):
    """A dense unit (lasers 0.1-0.17 degree apart) with about 70 % of its lasers dead, its
    points shuffled: the live ones' cones, some 0.1 degree apart beside gaps of a degree, are
    no split cones, and match the published table (before: the histogram was smoothed until
    they merged, 10-18 cones from geometry and 7-24 % of the returns right)."""
    cloud = simulate_scan(seed, "highway", sensor=PRESETS[name])
    rng = np.random.default_rng(seed)
    alive = rng.random(len(PRESETS[name].elevations_deg)) < 0.3
    xyz, ring = cloud.xyz[alive[cloud.ring]], cloud.ring[alive[cloud.ring]]
    perm = rng.permutation(len(xyz))
    found = recover_rings(xyz[perm].astype(np.float64))
    assert found.source == "table" and found.trusted, found.describe()
    assert ring_accuracy(found.ring, ring[perm]) >= 0.99


def test_live_lasers_close_together_are_two_cones_and_a_smeared_cone_one():
    """The cones' peaks: 38 live lasers of the OT128's table (0.1 degree apart where it is
    densest, gaps of a degree where lasers are dead) are 38 cones (34 when the close pairs were
    judged against the median gap alone); cones smeared over three nearby elevations (returns
    off their cone by parallax) are one cone each, with lasers dead or not."""
    from jaxfault.rings.cones import _cone_peaks

    rng = np.random.default_rng(0)
    table = np.sort(CATALOGUE["pandar_ot128"].elevations_deg)
    live = table[np.sort(rng.choice(128, 38, replace=False))]
    assert len(_cone_peaks(np.concatenate([rng.normal(e, 0.005, 1500) for e in live]))) == 38
    for lasers in (np.arange(16) * 2.8, np.array([0, 1, 4, 5, 6, 9, 13]) * 2.8):
        smeared = [rng.normal(e + d, 0.025, 800) for e in lasers for d in (0.0, 0.08, 0.16)]
        assert len(_cone_peaks(np.concatenate(smeared))) == len(lasers)


def test_dead_lasers_on_the_real_dome_leave_trusted_rings():
    """The real RS-Bpearl sweep (no ring field; its near cones smeared by parallax) with dead
    lasers (keyed draws of the fault), numbered afresh: its rings stay trusted, so the sweep is
    judged (a split test that looked only at the gaps beside a pair took the smeared cones' many
    peaks for lasers: 119-140 cones at a confidence of 0.23-0.38 on 3 of benchmarks/real.py's 12
    draws, and failed here)."""
    for k, faulted in enumerate(_dead_laser_draws("rsbpearl.npz", range(8))):
        found = recover_rings(faulted.xyz)
        assert found.trusted, (k, found.describe())


def _dead_laser_draws(name: str, keys):
    """The shared real sweep `name`'s returns with the dead-laser fault drawn by each of
    ``jax.random.key(k)`` for k in `keys` (skips without the shared sweeps)."""
    path = REALDATA / name
    if not path.is_file():
        pytest.skip(f"no real sweeps at {REALDATA}")
    data = DataConfig()
    class_id, config = fault_variant("channel_failure/rings", data.faults)
    cloud = returns(read_points(path), data)
    for k in keys:
        yield apply_fault(class_id, cloud, jax.random.key(k), config)[0]


def test_a_frame_shifted_off_the_unit_gets_no_tilt():
    """A level HDL-32E's sweep moved 1 m forward and 1.8 m up (a vehicle frame with a lever
    arm): no axis through the frame's origin lays its returns on sharp cones, so no tilt is
    taken (the sharpest-cone search found spurious ones of 0.7-1.8 degree here, and reported
    8 of these 10 sweeps trusted with 7-12 % of their rings right)."""
    for seed in range(10):
        cloud = simulate_scan(seed, "urban", sensor=PRESETS["hdl32e"])
        found = recover_rings(cloud.xyz.astype(np.float64) + np.array([1.0, 0.0, 1.8]))
        assert found.turn is None, (seed, found.describe())


def test_no_published_table_shows_a_dead_laser():
    """Every catalogue table as its cones: nothing is inserted for a dead laser (their gaps
    alternate, stagger and widen towards the edges, none past 1.8 times its neighbours')."""
    for key, entry in CATALOGUE.items():
        table = np.sort(np.asarray(entry.elevations_deg, np.float64))
        np.testing.assert_array_equal(with_dead(table), table, err_msg=key)


def test_a_run_of_dead_lasers_is_found():
    """Lasers 0.33 degree apart, three dead in a run and one more two lasers above them: the
    run's gap (four spacings) is filled with three cones where the lasers were, counted by the
    finer side's spacing though a doubled gap lies on the other. The single one beside, a
    doubled gap next to the run's, is not found."""
    table = np.arange(40) * 0.33 - 6.0
    dead = [10, 11, 12, 15]
    full = with_dead(np.delete(table, dead))
    np.testing.assert_allclose(full, np.delete(table, [15]), atol=1e-9)


def test_a_single_dead_laser_of_a_published_table_gets_at_most_one_cone_too_many():
    """Each interior laser of every catalogue table dead in turn: at most one cone too many is
    inserted for it (where its own gaps were wider than its neighbours'), never a run of them
    (a laser dead where a sparse spacing meets a dense one, counted by the dense spacing,
    would get four: the Pandar40P's at -7.15 degrees)."""
    for key, entry in CATALOGUE.items():
        table = np.sort(np.asarray(entry.elevations_deg, np.float64))
        for i in range(1, len(table) - 1):
            inserted = len(with_dead(np.delete(table, i))) - (len(table) - 1)
            assert inserted <= 2, (key, i, inserted)


def test_split_or_repeated_cones_show_no_dead_laser():
    """Cones in pairs 0.001 degree apart (one laser split, a label repeated), the pairs a degree
    apart: no gap is judged against a side holding such a pair, nothing is inserted."""
    pairs = np.repeat(np.arange(6.0), 2) + np.tile([0.0, 0.001], 6)
    np.testing.assert_array_equal(with_dead(pairs), pairs)
    exact = np.repeat(np.arange(6.0), 2)  # a repeated label's cone: zero gaps
    np.testing.assert_array_equal(with_dead(exact), exact)


def test_returns_only_a_cone_inserted_for_a_dead_laser_holds_are_off_their_cones():
    """A simulated VLP-16 whose 9th laser's returns are smeared evenly between the cones of
    its neighbours, clear of a third of the gap round each: no peak there, and the cone the
    gap gets as a dead laser must not count them as on a cone (a dead laser returns
    nothing), so the confidence falls by their share."""
    cloud = simulate_scan(0, "urban", sensor=PRESETS["vlp16"])
    xyz = cloud.xyz.astype(np.float64)
    smeared = (cloud.ring == 8) & (np.linalg.norm(xyz, axis=1) >= NO_RETURN)
    table = np.sort(np.asarray(PRESETS["vlp16"].elevations_deg, np.float64))
    low, high = table[7] + 0.7, table[9] - 0.7  # 2 degrees apart: a third is 0.67
    elevation = np.random.default_rng(0).uniform(low, high, np.count_nonzero(smeared))
    xyz[smeared, 2] = np.hypot(xyz[smeared, 0], xyz[smeared, 1]) * np.tan(np.radians(elevation))
    share = np.count_nonzero(smeared) / np.count_nonzero(np.linalg.norm(xyz, axis=1) >= NO_RETURN)
    found = geometry_rings(SweepAngles(xyz))
    assert found.n_rings == 16, found.describe()
    assert found.confidence <= 1.0 - 0.9 * share, (found.confidence, share)


@settings(max_examples=100, deadline=None)
@given(st.integers(8, 128), st.floats(0.1, 3.0), st.integers(0, 2**32 - 1))
def test_single_dead_lasers_never_give_more_cones_than_the_unit_has(n, spacing, seed):
    """A table of n lasers with gaps within 10 % of a spacing shows no dead laser; with some
    of every fourth interior laser dead, the cones inserted are no more than the lasers dead
    (each single one's gap spans two spacings, never counted as three)."""
    rng = np.random.default_rng(seed)
    table = np.r_[0.0, np.cumsum(spacing * rng.uniform(0.9, 1.1, n - 1))] - 10.0
    assert len(with_dead(table)) == n
    candidates = np.arange(1 + int(rng.integers(4)), n - 1, 4)
    dead = candidates[rng.random(len(candidates)) < 0.5]
    full = with_dead(np.delete(table, dead))
    assert n - len(dead) <= len(full) <= n, (len(full), n, len(dead))
