"""Normal-scan sources: simulator ids, directory listing, bad files skipped and reported."""

import logging

import numpy as np
import pytest

from jaxfault.io import PointCloud, write_points
from jaxfault.sim import simulate_scan
from jaxfault.sources import SourceConfig, iter_scans, list_scans, load_scan, scan_seed


def test_sim_source_cycles_families():
    config = SourceConfig()
    ids = list_scans(config, 4)
    assert ids == [
        "sim/highway/000000",
        "sim/urban/000001",
        "sim/rural/000002",
        "sim/highway/000003",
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
    good = PointCloud(np.random.default_rng(0).normal(size=(50, 3)), ring=np.zeros(50))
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
    assert ids == ["hdl32e_fastgicp.pcd", "kitti_hdl64e.bin", "nuscenes_hdl32e.pcd.bin"]
    assert len(dict(iter_scans(config, ids))) == 3


def test_scan_seed_stable():
    assert scan_seed("sim/urban/000001") == scan_seed("sim/urban/000001")
    assert scan_seed("a") != scan_seed("b")
    assert 0 <= scan_seed("x") < 2**32
