"""Normal-scan sources: simulator ids, directory listing, bad files skipped and reported."""

import dataclasses
import logging

import numpy as np
import pytest

from jaxfault.io import PointCloud, write_points
from jaxfault.sim import PRESETS, simulate_scan
from jaxfault.sources import (
    SourceConfig,
    is_rig,
    iter_scans,
    list_scans,
    load_scan,
    load_sibling,
    rig_blocks,
    scan_seed,
    scan_sensor,
)


def test_sim_source_cycles_families():
    config = SourceConfig()
    ids = list_scans(config, 4)
    assert ids == [
        "sim/highway/000000",
        "sim/urban/000001",
        "sim/rural/000002",
        "sim/campus/000003",
    ]
    np.testing.assert_array_equal(load_scan(config, ids[1]).xyz, simulate_scan(1, "urban").xyz)
    with pytest.raises(ValueError, match="num_scans"):
        list_scans(config)


def test_config_validation():
    with pytest.raises(ValueError, match="kind"):
        SourceConfig(kind="s3")
    with pytest.raises(ValueError, match="path"):
        SourceConfig(kind="directory")
    with pytest.raises(ValueError, match="families"):
        SourceConfig(families=("moon",))


def test_directory_source_skips_and_reports_bad_files(tmp_path, caplog):
    good = PointCloud(np.random.default_rng(0).uniform(1, 20, size=(50, 3)), ring=np.zeros(50))
    (tmp_path / "a" / "b").mkdir(parents=True)
    write_points(tmp_path / "a" / "b" / "2.pcd.bin", good)
    write_points(tmp_path / "1.bin", good)
    write_points(tmp_path / "3.pcd", good)
    (tmp_path / "4.bin").write_bytes(b"\x00" * 7)  # truncated
    (tmp_path / "5.npy").write_bytes(b"")  # empty
    (tmp_path / "notes.txt").write_text("not a scan")
    config = SourceConfig(kind="directory", path=str(tmp_path))
    ids = list_scans(config)
    assert ids == ["1.bin", "3.pcd", "4.bin", "5.npy", "a/b/2.pcd.bin"]
    skipped = []
    with caplog.at_level(logging.WARNING, logger="jaxfault.sources"):
        loaded = dict(iter_scans(config, ids, skipped))
    assert sorted(loaded) == ["1.bin", "3.pcd", "a/b/2.pcd.bin"]
    assert [s.scan_id for s in skipped] == ["4.bin", "5.npy"]
    assert "multiple" in skipped[0].reason and "empty" in skipped[1].reason
    assert "4.bin" in caplog.text and "5.npy" in caplog.text
    np.testing.assert_allclose(loaded["a/b/2.pcd.bin"].xyz, good.xyz)


def test_directory_source_errors(tmp_path):
    with pytest.raises(ValueError, match="does not exist"):
        list_scans(SourceConfig(kind="directory", path=str(tmp_path / "nope")))
    with pytest.raises(ValueError, match="no point-cloud files"):
        list_scans(SourceConfig(kind="directory", path=str(tmp_path)))


def test_real_directory(realdata):
    config = SourceConfig(kind="directory", path=str(realdata))
    ids = list_scans(config)
    # Every point-cloud file of the folder, whatever it holds today; notes and pcaps are not.
    suffixes = (".bin", ".pcd", ".npy", ".npz")
    files = sorted(p.name for p in realdata.iterdir() if p.is_file() and p.suffix in suffixes)
    assert files and ids == files
    loaded = dict(iter_scans(config, ids))
    assert sorted(loaded) == files
    assert all(len(cloud) > 1000 for cloud in loaded.values())


def test_randomized_sensors_are_drawn_from_the_scan_id():
    config = SourceConfig(sensors=("hdl32e", "vlp16", "os1_64"), randomize=True)
    draws = [scan_sensor(config, f"sim/urban/{i:06d}") for i in range(40)]
    assert draws[3] == scan_sensor(config, "sim/urban/000003")  # a pure function of the id
    sensors = [d[0] for d in draws]
    assert {s.name for s in sensors} == {"HDL-32E", "VLP-16", "OS1-64"}
    rates = [s.rotation_hz for s in sensors]
    assert 5.0 <= min(rates) and max(rates) <= 20.0 and max(rates) - min(rates) > 8
    assert all(0.5 <= s.height <= 2.5 for s in sensors)
    assert not any(s.ego_body for s in sensors if s.height < 1.2)
    assert 0 < sum(keep for _, keep in draws) < 40  # some scans lose their ring field
    # The firing rate is the preset's: the firings per turn follow the spin rate.
    for s in sensors:
        base = PRESETS[{"HDL-32E": "hdl32e", "VLP-16": "vlp16", "OS1-64": "os1_64"}[s.name]]
        expected = base.firings_per_rev * base.rotation_hz / s.rotation_hz
        assert abs(s.firings_per_rev - expected) <= 0.5
    cloud = load_scan(config, "sim/urban/000003")
    assert (cloud.ring is not None) == draws[3][1]
    with pytest.raises(ValueError, match="sensors"):
        SourceConfig(sensors=("hdl99",))


def test_scan_seed_stable():
    assert scan_seed("sim/urban/000001") == scan_seed("sim/urban/000001")
    assert scan_seed("a") != scan_seed("b")
    assert 0 <= scan_seed("x") < 2**32


def test_rig_units_get_blocks_and_a_sibling_sweep_of_the_same_unit():
    plain = SourceConfig(sensors=("hdl32e", "vlp16"), randomize=True, shuffle_share=0.5)
    rigs = dataclasses.replace(plain, rig_share=0.5, rig_sensors=("os1_128",))
    ids = list_scans(rigs, 40)
    flags = [is_rig(rigs, i) for i in ids]
    assert 8 < sum(flags) < 32 and not any(is_rig(plain, i) for i in ids)
    for scan_id, rig in zip(ids, flags, strict=True):
        sensor, keep = scan_sensor(rigs, scan_id)
        before, keep_before = scan_sensor(plain, scan_id)
        if not rig:  # a unit that is no rig is drawn as without rigs
            assert (sensor, keep) == (before, keep_before)
            continue
        assert sensor.name == "OS1-128" and 1 <= len(sensor.blocks) <= 3
        assert keep == keep_before and sensor.rotation_hz == before.rotation_hz
        assert len(sensor.absent_lasers) <= 2
    scan_id = ids[flags.index(True)]
    cloud, sibling = load_scan(rigs, scan_id), load_sibling(rigs, scan_id)
    assert (cloud.ring is None) == (sibling.ring is None)
    assert len(cloud) != len(sibling)  # another scene, the same unit
    again = load_sibling(rigs, scan_id)
    np.testing.assert_array_equal(sibling.xyz, again.xyz)
    with pytest.raises(ValueError, match="rig_share"):
        SourceConfig(rig_share=0.5)  # without randomize
    with pytest.raises(ValueError, match="rig_share"):
        SourceConfig(randomize=True, rig_share=1.5)


def test_rig_blocks_lie_in_the_units_field_of_view():
    rng = np.random.default_rng(0)
    elevations = PRESETS["vlp16"].elevations_deg
    for _ in range(50):
        blocks = rig_blocks(elevations, rng)
        assert 1 <= len(blocks) <= 3
        for low, high, centre, width in blocks:
            assert min(elevations) <= low < high <= max(elevations) + 1e-9
            assert 0.0 <= centre < 360.0 and 2.0 <= width <= 150.0
