"""Dataset builder: layout, split by source scan, resumption, worker independence, bad files."""

import json

import numpy as np
import pytest

from jaxfault import CLASSES
from jaxfault.data import SPLITS, DataConfig, assign_splits, build_dataset, load_split, main
from jaxfault.grid import grid_features
from jaxfault.io import PointCloud, write_points
from jaxfault.preprocess import range_filter
from jaxfault.sim import simulate_scan
from jaxfault.sources import SourceConfig

SMALL = DataConfig(num_scans=10, n_input=256, scans_per_shard=2)


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    out = tmp_path_factory.mktemp("ds") / "small"
    manifest = build_dataset(out, SMALL, workers=1, progress=False)
    return out, manifest


def _shard_bytes(out):
    return {p.relative_to(out).as_posix(): p.read_bytes() for p in sorted(out.rglob("*.npz"))}


def test_layout_and_counts(built):
    out, manifest = built
    counts = manifest["counts"]
    assert sum(counts["train"].values()) == 7 * 4
    assert sum(counts["val"].values()) == 2 * 4 and sum(counts["test"].values()) == 1 * 4
    for split in SPLITS:  # one example of each class per source scan
        assert len(set(counts[split].values())) == 1
    assert manifest["classes"] == list(CLASSES) and manifest["skipped"] == []
    on_disk = json.loads((out / "manifest.json").read_text())
    assert on_disk["counts"] == counts


def test_examples_are_preprocessed(built):
    out, _ = built
    data = load_split(out, "train")
    assert data["points"].shape == (28, 256, 3) and data["points"].dtype == np.float32
    assert data["valid"].all()  # a simulated sweep has far more than 256 points in the box
    pts = data["points"]
    assert np.abs(pts[..., :2]).max() <= 50 and np.abs(pts[..., 2]).max() <= 3
    assert np.linalg.norm(pts, axis=-1).min() >= 1.0
    # Distance sampling: each example is ordered by range.
    r = np.linalg.norm(pts, axis=-1)
    assert np.all(np.diff(r, axis=1) >= -1e-6)
    # Faults remove points before sampling; normal examples keep the most.
    normal = data["n_points"][data["label"] == 0].mean()
    for c in (1, 2, 3):
        assert data["n_points"][data["label"] == c].mean() < normal
    params = [json.loads(p) for p in data["params"][data["label"] == 2]]
    assert all(0.3 <= p["p_remove"] <= 0.5 for p in params)


def test_split_by_source_scan_without_leakage(built):
    out, _ = built
    ids = {s: load_split(out, s)["scan_id"] for s in SPLITS}
    for a in SPLITS:
        for b in SPLITS:
            if a < b:
                assert not set(ids[a]) & set(ids[b]), f"scan in both {a} and {b}"
    for split in SPLITS:
        data = load_split(out, split)
        for scan_id in set(data["scan_id"]):
            assert sorted(data["label"][data["scan_id"] == scan_id]) == [0, 1, 2, 3]


def test_assign_splits_fractions_and_seed():
    ids = [f"s{i}" for i in range(200)]
    parts = assign_splits(ids, DataConfig())
    assert [len(parts[s]) for s in SPLITS] == [140, 30, 30]
    assert sorted(sum(parts.values(), [])) == sorted(ids)
    other = assign_splits(ids, DataConfig(seed=1))
    assert other["test"] != parts["test"]


def test_resume_after_kill_is_identical(built, tmp_path):
    out, _ = built
    again = tmp_path / "again"
    build_dataset(again, SMALL, workers=1, progress=False)
    # Simulate a build killed mid-way: shards missing, a torn temporary file, no manifest.
    (again / "manifest.json").unlink()
    (again / "train" / "shard-00001.npz").unlink()
    (again / "test" / "shard-00000.npz").unlink()
    (again / "train" / ".shard-00002.npz.tmp999").write_bytes(b"torn")
    build_dataset(again, SMALL, workers=1, progress=False)
    assert _shard_bytes(again) == _shard_bytes(out)
    assert (again / "manifest.json").read_text() == (out / "manifest.json").read_text()


def test_two_workers_same_result(built, tmp_path):
    out, _ = built
    build_dataset(tmp_path / "w2", SMALL, workers=2, progress=False)
    assert _shard_bytes(tmp_path / "w2") == _shard_bytes(out)


def test_incompatible_config_refused(built):
    out, _ = built
    with pytest.raises(ValueError, match="different configuration") as refused:
        build_dataset(
            out, DataConfig(num_scans=10, n_input=128, scans_per_shard=2), workers=1, progress=False
        )
    # One short line that names what differs.
    assert "config.n_input" in str(refused.value) and len(str(refused.value)) < 400


def test_a_build_recorded_before_a_field_existed_is_kept(built, tmp_path):
    """A field added since (its default reproduces the build) does not refuse the build; a
    value other than the default does."""
    import dataclasses
    import shutil

    out = tmp_path / "old"
    shutil.copytree(built[0], out)
    record = json.loads((out / "build.json").read_text())
    del record["config"]["renumber_faulted"]
    (out / "build.json").write_text(json.dumps(record))
    before = _shard_bytes(out)
    build_dataset(out, SMALL, workers=1, progress=False)
    assert _shard_bytes(out) == before
    with pytest.raises(ValueError, match="renumber_faulted"):
        build_dataset(out, dataclasses.replace(SMALL, renumber_faulted=0.5), workers=1)


def test_a_bad_source_writes_nothing(tmp_path):
    bad = DataConfig(source=SourceConfig(kind="directory", path=str(tmp_path / "missing")))
    with pytest.raises(ValueError, match="does not exist"):
        build_dataset(tmp_path / "out", bad, workers=1, progress=False)
    assert not (tmp_path / "out").exists()


def test_directory_source_with_bad_files(tmp_path):
    scans = tmp_path / "scans"
    scans.mkdir()
    rng = np.random.default_rng(0)
    for i in range(4):
        xyz = rng.uniform(-20, 20, (3000, 3)) * np.array([1, 1, 0.1])
        write_points(scans / f"{i}.bin", PointCloud(xyz, intensity=np.zeros(3000)))
    (scans / "9.bin").write_bytes(b"\x01\x02\x03")
    config = DataConfig(
        source=SourceConfig(kind="directory", path=str(scans)),
        num_scans=None,
        n_input=128,
        scans_per_shard=8,
    )
    manifest = build_dataset(tmp_path / "out", config, workers=1, progress=False)
    assert len(manifest["skipped"]) == 1 and manifest["skipped"][0].startswith("9.bin:")
    total = sum(sum(c.values()) for c in manifest["counts"].values())
    assert total == 4 * 4


def test_cli_build(tmp_path, capsys):
    # The DataConfig itself, set the way train.py sets it: no flags of its own.
    argv = ["build", "--out", str(tmp_path / "cli"), "--workers", "1", "--no-progress"]
    argv += ["--config.data.num_scans=3", "--config.data.n_input=64"]
    argv += ["--config.data.faults.channel_failure.method=rings"]
    assert main(argv) == 0
    printed = json.loads(capsys.readouterr().out)
    assert sum(sum(c.values()) for c in printed["counts"].values()) == 12
    manifest = json.loads((tmp_path / "cli" / "manifest.json").read_text())
    assert manifest["config"]["faults"]["channel_failure"]["method"] == "rings"
    assert main(["build", "--out", str(tmp_path / "x"), "--config.data.n_inptu=3"]) == 2
    assert "n_inptu" in capsys.readouterr().err
    with pytest.raises(FileNotFoundError, match="manifest"):
        load_split(tmp_path / "nothing", "train")


def test_example_grids_count_every_return_of_the_sweep():
    from jaxfault.data import make_examples
    from jaxfault.sweep import measure

    cloud = simulate_scan(3, "urban")
    config = DataConfig(n_input=128, box=((-20.0, 20.0), (-20.0, 20.0), (-3.0, 1.0)))
    examples = make_examples("sim/urban/000003", cloud, config)
    # The normal example's grid is the grid the predictor computes for the raw sweep: the
    # returns the smaller box leaves out still count as returned.
    grid = measure(cloud.xyz, cloud.ring, config).grid
    np.testing.assert_array_equal(examples[0]["grid"], grid)
    inside = cloud.select(np.asarray(range_filter(cloud.xyz, None, config.box, 1.0)))
    assert (
        grid_features(inside.xyz, inside.ring)[..., 0].mean() < examples[0]["grid"][..., 0].mean()
    )
    # A fault lowers the occupancy only where it acts: inside the box.
    assert examples[2]["grid"][..., 0].mean() < examples[0]["grid"][..., 0].mean()


def test_a_rig_scans_examples_are_measured_against_a_rig_of_another_sweep():
    import dataclasses

    from jaxfault.data import make_examples, rig_profile
    from jaxfault.sources import list_scans, load_scan, load_sibling, scan_sensor
    from jaxfault.sweep import measure

    source = SourceConfig(sensors=("vlp16",), randomize=True, rig_share=1.0)
    config = DataConfig(source=source, n_input=128)
    wide = [
        i
        for i in list_scans(source, 20)
        if max(b[3] for b in scan_sensor(source, i)[0].blocks) >= 20
    ]
    scan_id = wide[0]
    cloud = load_scan(source, scan_id)
    rig = rig_profile(scan_id, config)
    assert rig is not None and rig.sweeps == 1 and rig.mask.any()
    # Learnt from the unit's other sweep: its mask is the rig's blocks, not this scene's.
    sibling = load_sibling(source, scan_id)
    assert not np.array_equal(sibling.xyz[:100], cloud.xyz[:100])
    examples = make_examples(scan_id, cloud, config)
    normal = examples[0]["grid"][..., 0]
    # Without the profile the rig's own blocked cells read as empty; against it, they read as
    # their ring's typical occupancy, and the faults still lower the grid.
    plain = measure(cloud.xyz, cloud.ring, config)
    blocked = plain.grid[..., 0] < 0.05
    assert blocked.any() and normal[blocked].mean() > 0.3
    assert examples[2]["grid"][..., 0].mean() < normal.mean()  # global occlusion
    # Without rig_share the same scan goes without a profile.
    plainer = dataclasses.replace(config, source=dataclasses.replace(source, rig_share=0.0))
    assert rig_profile(scan_id, plainer) is None


def test_renumbered_faulted_copies_are_numbered_as_a_users_ringless_file():
    import dataclasses

    import jax

    from jaxfault.data import make_examples
    from jaxfault.faults import ChannelFailureConfig, FaultConfig, apply_fault
    from jaxfault.sim import PRESETS
    from jaxfault.sources import scan_seed
    from jaxfault.sweep import measure, returns

    cloud = simulate_scan(4, "urban", sensor=PRESETS["os1_64"])
    cloud = dataclasses.replace(cloud, ring=None)
    faults = FaultConfig(channel_failure=ChannelFailureConfig(method="rings"))
    config = DataConfig(n_input=128, faults=faults, renumber_faulted=1.0)
    scan_id = "sim/urban/000004"
    examples = make_examples(scan_id, cloud, config)
    clean = returns(cloud, config)  # the rings the faults act on: recovered on the clean scan
    for class_id, example in enumerate(examples):
        key = jax.random.fold_in(jax.random.key(config.seed), scan_seed(scan_id))
        faulted, _ = apply_fault(class_id, clean, jax.random.fold_in(key, class_id), faults)
        fresh = measure(faulted.xyz, None, config).grid  # what check --drop-ring measures
        np.testing.assert_array_equal(example["grid"], fresh)
    # Numbered by the clean scan's rings, the dead lasers stay in the grid as dead rings.
    # Numbered afresh, they keep their ids where the live cones match the published table (as
    # here), and are gone on a unit whose own calibration matches none (0.15 degree rms off).
    dead = CLASSES.index("channel_failure")
    kept = make_examples(scan_id, cloud, dataclasses.replace(config, renumber_faulted=0.0))
    np.testing.assert_array_equal(kept[dead]["grid"], examples[dead]["grid"])
    base = PRESETS["os1_64"]
    jitter = np.random.default_rng(0).normal(0.0, 0.15, len(base.elevations_deg))
    unit = dataclasses.replace(base, elevations_deg=tuple(np.add(base.elevations_deg, jitter)))
    cloud = dataclasses.replace(simulate_scan(4, "urban", sensor=unit), ring=None)
    fresh = make_examples(scan_id, cloud, config)
    kept = make_examples(scan_id, cloud, dataclasses.replace(config, renumber_faulted=0.0))
    assert kept[dead]["grid"][..., 1].mean() > fresh[dead]["grid"][..., 1].mean() + 0.05
    # A share of the scans, drawn from the scan id.
    from jaxfault.data import renumbers

    half = dataclasses.replace(config, renumber_faulted=0.5)
    ids = [f"sim/urban/{i:06d}" for i in range(200)]
    drawn = [renumbers(i, half) for i in ids]
    assert 80 <= sum(drawn) <= 120 and drawn == [renumbers(i, half) for i in ids]
    with pytest.raises(ValueError, match="renumber_faulted"):
        DataConfig(renumber_faulted=1.5)
