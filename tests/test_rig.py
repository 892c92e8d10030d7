"""The rig: learnt from normal sweeps, saved and loaded, and used by the model, the check and the
stream. A simulated unit whose mount hides a fixed sector is the case a single sweep cannot
judge: without its rig the shipped model may call it occluded; with a rig learnt from other
sweeps of the same unit it must call it normal, and still see a real blockage elsewhere."""

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

from jaxfault import C_THRESH, c_model
from jaxfault.check import check_file
from jaxfault.geometry import azimuth
from jaxfault.io import PointCloud, write_points
from jaxfault.monitor.frames import sim_frames
from jaxfault.monitor.verifier import Verifier
from jaxfault.predict import load_predictor
from jaxfault.rig import VERSION, Rig, RigError
from jaxfault.rig.__main__ import main as rig_main
from jaxfault.sim import PRESETS, simulate_scan

SHIPPED = Path(__file__).resolve().parents[1] / "pretrained" / "default"
# A VLP-32C whose mount hides 170-230 degrees of azimuth from every laser.
HIDDEN = dataclasses.replace(
    PRESETS["vlp32c"], mount_block_deg=90.0, mount_block_azimuth=(200.0, 60.0)
)


@pytest.fixture(scope="module")
def shipped():
    return load_predictor(SHIPPED)


@pytest.fixture(scope="module")
def hidden_rig(shipped):
    references = [simulate_scan(seed, "urban", sensor=HIDDEN) for seed in (1, 2)]
    return Rig.learn(references, shipped.data)


def _blocked(cloud: PointCloud, low_deg: float, high_deg: float) -> PointCloud:
    """`cloud` with every return between two azimuths removed (a bag over the window)."""
    a = np.degrees(azimuth(cloud.xyz.astype(np.float64)))
    return cloud.select(~((a >= low_deg) & (a < high_deg)))


def test_the_rig_learns_the_hidden_sector_and_the_sensor(hidden_rig):
    assert hidden_rig.sensor == "vlp32c" and hidden_rig.n_rings == 32
    sectors = np.flatnonzero(hidden_rig.mask.all(axis=0))  # masked in every ring
    # 170-230 degrees: sectors 17..22 of 10 degrees, with the edge ones partly hidden.
    assert set(range(18, 22)) <= set(sectors) <= set(range(16, 24)), sectors
    assert not hidden_rig.absent.any()


def test_a_self_occluded_rig_is_normal_with_its_profile(shipped, hidden_rig):
    without, with_rig = [], []
    for seed in (3, 4, 5):  # other sweeps of the same unit than the rig's
        cloud = simulate_scan(seed, "urban", sensor=HIDDEN)
        without.append(c_model(shipped.predict_cloud(cloud)))
        with_rig.append(c_model(shipped.predict_cloud(cloud, rig=hidden_rig)))
    # Without the profile the model may call it occluded (it does, today); with it, never.
    assert max(with_rig) < C_THRESH, (without, with_rig)


def test_a_real_blockage_of_another_sector_is_still_caught(shipped, hidden_rig):
    # Seeds 4 and 5: scenes where the generic model catches this blockage on an unhidden unit
    # (c_model 0.97; on seed 3's it gives 0.72 with or without the rig).
    for seed in (4, 5):
        cloud = _blocked(simulate_scan(seed, "urban", sensor=HIDDEN), 40.0, 80.0)
        probs = shipped.predict_cloud(cloud, rig=hidden_rig)
        assert c_model(probs) >= C_THRESH and int(np.argmax(probs)) == 3, np.round(probs, 3)


def test_a_rig_never_hides_a_fault_on_its_own_reference(shipped):
    reference = simulate_scan(7, "urban", sensor=HIDDEN)
    rig = Rig.learn([reference], shipped.data)
    probs = shipped.predict_cloud(_blocked(reference, 300.0, 340.0), rig=rig)
    assert c_model(probs) >= C_THRESH and int(np.argmax(probs)) == 3, np.round(probs, 3)
    dead = np.isin(reference.ring, np.arange(0, 32, 2))  # every other laser dead
    probs = shipped.predict_cloud(reference.select(~dead), rig=rig)
    assert c_model(probs) >= C_THRESH and int(np.argmax(probs)) == 1, np.round(probs, 3)


def test_save_and_load_give_the_same_rig(hidden_rig, tmp_path):
    path = tmp_path / "rig.json"
    hidden_rig.save(path)
    loaded = Rig.load(path)
    for field in ("sensor", "n_rings", "sectors", "firings", "sweeps", "ring_field"):
        assert getattr(loaded, field) == getattr(hidden_rig, field)
    for field in ("mask", "baseline", "spread", "level"):
        np.testing.assert_allclose(getattr(loaded, field), getattr(hidden_rig, field), atol=1e-6)
    a, b = loaded.layout, hidden_rig.layout
    assert a.source == b.source and a.sensor == b.sensor
    np.testing.assert_allclose(a.centres, b.centres, atol=1e-6)
    assert loaded.mount.upside_down == hidden_rig.mount.upside_down
    assert loaded.summary() == hidden_rig.summary()


def test_a_rig_with_nan_cones_round_trips(tmp_path):
    cloud = simulate_scan(0, "urban", sensor=PRESETS["vlp16"])
    rig = Rig.learn([PointCloud(cloud.xyz)])  # ring-less: a recovered layout
    layout = dataclasses.replace(rig.layout, centres=np.r_[np.nan, rig.layout.centres[1:]])
    rig = dataclasses.replace(rig, layout=layout)
    rig.save(tmp_path / "r.json")
    loaded = Rig.load(tmp_path / "r.json").layout
    assert np.isnan(loaded.centres[0])
    assert np.allclose(loaded.centres[1:], layout.centres[1:], atol=1e-6)
    # The layout's sector offsets (found from elevations) too; a file written before they
    # were kept loads without them, and one with a wrong count of them is refused.
    assert layout.sector_offsets is not None
    np.testing.assert_allclose(loaded.sector_offsets, layout.sector_offsets, atol=1e-9)
    doc = json.loads((tmp_path / "r.json").read_text())
    del doc["layout"]["sector_offsets"]
    (tmp_path / "old.json").write_text(json.dumps(doc))
    assert Rig.load(tmp_path / "old.json").layout.sector_offsets is None
    doc["layout"]["sector_offsets"] = [0.0] * 5
    (tmp_path / "bad.json").write_text(json.dumps(doc))
    with pytest.raises(RigError, match="corrupt"):
        Rig.load(tmp_path / "bad.json")


def test_bad_rig_files_give_one_clear_line(hidden_rig, tmp_path):
    good = tmp_path / "rig.json"
    hidden_rig.save(good)
    with pytest.raises(RigError, match="a rig of vlp32c, not of hdl64e"):
        Rig.load(good, sensor="hdl64e")
    corrupt = tmp_path / "corrupt.json"
    corrupt.write_text(good.read_text()[:200])
    with pytest.raises(RigError, match="corrupt rig file"):
        Rig.load(corrupt)
    doc = json.loads(good.read_text())
    doc["mask"] = doc["mask"][:3]
    (tmp_path / "short.json").write_text(json.dumps(doc))
    with pytest.raises(RigError, match="corrupt rig file"):
        Rig.load(tmp_path / "short.json")
    doc = json.loads(good.read_text())
    doc["version"] = VERSION + 1
    (tmp_path / "future.json").write_text(json.dumps(doc))
    with pytest.raises(RigError, match=f"version {VERSION + 1}, this jaxfault reads up to"):
        Rig.load(tmp_path / "future.json")
    for field, value in (("level", [None] * 32), ("sensor", ["vlp32c"]), ("n_rings", True),
                         ("version", 0), ("mask", [[2] * 36] * 32)):  # fmt: skip
        doc = json.loads(good.read_text())
        doc[field] = value
        (tmp_path / f"bad_{field}.json").write_text(json.dumps(doc))
        with pytest.raises(RigError, match="corrupt rig file"):
            Rig.load(tmp_path / f"bad_{field}.json")
    (tmp_path / "other.json").write_text(json.dumps({"format": "something else"}))
    with pytest.raises(RigError, match="not a jaxfault rig file"):
        Rig.load(tmp_path / "other.json")
    with pytest.raises(RigError, match="cannot read the rig"):
        Rig.load(tmp_path / "missing.json")
    for path in tmp_path.iterdir():  # every message is one line
        try:
            Rig.load(path, sensor="hdl64e")
        except RigError as exc:
            assert "\n" not in str(exc)


def test_a_sweep_of_another_sensor_does_not_fit_the_rig(shipped, hidden_rig, tmp_path):
    path = tmp_path / "hdl64e.npz"
    write_points(path, simulate_scan(0, "urban", sensor=PRESETS["hdl64e"]))
    row = check_file(shipped, path, rig=hidden_rig)  # its field: off the rig's cones
    assert row["verdict"] == "not judged" and "otherwise than the rig" in row["reason"], row
    # Fewer rings than the rig: a VLP-16 against the VLP-32C's rig, with and without a field.
    write_points(path, simulate_scan(0, "urban", sensor=PRESETS["vlp16"]))
    for drop_ring in (False, True):
        row = check_file(shipped, path, rig=hidden_rig, drop_ring=drop_ring)
        assert row["verdict"] == "not judged", row
        assert "otherwise than the rig" in row["reason"] or "not the rig's" in row["reason"]


def test_a_field_numbered_otherwise_than_the_rig_is_refused(shipped, hidden_rig, tmp_path):
    cloud = simulate_scan(3, "urban", sensor=HIDDEN)
    flipped = dataclasses.replace(cloud, ring=(31 - cloud.ring).astype(np.int32))  # top first
    path = tmp_path / "flipped.npz"
    write_points(path, flipped)
    row = check_file(shipped, path, rig=hidden_rig)
    assert row["verdict"] == "not judged" and "otherwise than the rig" in row["reason"]
    # A rig learnt from that field has no layout for ring-less sweeps, and says so.
    rig = Rig.learn([flipped], shipped.data)
    assert rig.layout is None
    with pytest.raises(RigError, match="--drop-ring"):
        rig.rings(cloud.xyz)


def test_check_names_the_lasers_the_sensor_has_and_the_ones_seen(shipped, tmp_path):
    from jaxfault.check import _text

    cloud = simulate_scan(0, "urban", sensor=PRESETS["vlp16"])
    top = int(np.argmax(PRESETS["vlp16"].elevations_deg))
    path = tmp_path / "vlp16.npz"
    write_points(path, cloud.select(cloud.ring != top))
    rings = check_file(shipped, path)["rings"]
    assert (rings["seen"], rings["lasers"], rings["sensor"]) == (15, 16, PRESETS["vlp16"].name)
    text = _text(check_file(shipped, path))
    assert "rings: 15 seen of the sensor's 16, from the ring field" in text
    ringless = check_file(shipped, path, drop_ring=True)["rings"]
    assert ringless["seen"] == 15 and ringless["source"] != "field"


def test_a_fault_judged_without_a_rig_says_how_a_rig_would_tell(shipped, hidden_rig, tmp_path):
    from jaxfault.check import _text

    blocked, normal = tmp_path / "blocked.npz", tmp_path / "normal.npz"
    write_points(blocked, _blocked(simulate_scan(4, "urban", sensor=HIDDEN), 40.0, 80.0))
    write_points(normal, simulate_scan(0, "urban", sensor=PRESETS["vlp32c"]))
    row = check_file(shipped, blocked)
    assert row["verdict"] == "partial_occlusion", row
    assert "without a rig" in row["hint"] and "python -m jaxfault.rig learn" in row["hint"]
    assert f"note: {row['hint']}" in _text(row)
    against = check_file(shipped, blocked, rig=hidden_rig)
    assert against["verdict"] == "partial_occlusion" and "hint" not in against
    assert check_file(shipped, normal)["verdict"] == "normal"
    assert "hint" not in check_file(shipped, normal)


def test_learning_refuses_an_empty_or_unmeasurable_sweep():
    with pytest.raises(RigError, match="returns: no rig in it"):
        Rig.learn([PointCloud(np.zeros((100, 3), np.float32))])
    with pytest.raises(RigError, match="at least one normal sweep"):
        Rig.learn([])
    with pytest.raises(RigError, match="unknown sensor"):
        Rig.learn([simulate_scan(0, "urban")], sensor="hdl99")


def test_ringless_sweeps_are_numbered_by_the_rig_learnt_with_the_field(shipped):
    reference = simulate_scan(1, "urban", sensor=HIDDEN)
    rig = Rig.learn([reference], shipped.data)
    later = simulate_scan(4, "urban", sensor=HIDDEN)
    rings = rig.rings(later.xyz)
    assert rings.trusted and rings.source != "field"
    keep = np.linalg.norm(later.xyz, axis=1) > 0.5
    assert np.mean(rings.ring[keep] == later.ring[keep]) > 0.99


def test_the_command_learns_saves_and_warns(tmp_path, capsys):
    sweep = tmp_path / "ref.npz"
    write_points(sweep, simulate_scan(1, "urban", sensor=HIDDEN))
    out = tmp_path / "rig.json"
    assert rig_main(["learn", str(sweep), "--out", str(out)]) == 0
    text = capsys.readouterr()
    assert "sensor: VLP-32C (vlp32c)" in text.out and "static mask:" in text.out
    assert "warning: the generic model calls" in text.err  # it sees the hidden sector
    assert Rig.load(out).sensor == "vlp32c"
    empty = tmp_path / "empty.npz"
    write_points(empty, PointCloud(np.zeros((50, 3), np.float32)))
    assert rig_main(["learn", str(empty), "--out", str(tmp_path / "x.json")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and err.count("\n") == 1
    assert not (tmp_path / "x.json").exists()


def test_a_stream_learns_its_rig_and_says_so(shipped):
    verifier = Verifier(shipped, learn_rig=3)
    statuses = []
    for frame in sim_frames(6, seed=3, sensor="vlp16"):
        verifier.observe(frame.xyz, frame.timestamp, ring=frame.ring)
        statuses.append(verifier.rig_status)
    assert statuses[0] == {"source": "learning", "frames": 1, "of": 3}
    assert statuses[-1]["source"] == "learnt" and len(statuses[-1]["frames"]) == 3
    assert verifier.rig is not None and verifier.rig.n_rings == 16
    # Judged against it afterwards, with and without the ring field.
    for frame in sim_frames(3, seed=9, sensor="vlp16"):
        for ring in (frame.ring, None):
            verdict = verifier.observe(frame.xyz, frame.timestamp, ring=ring)
            assert verdict.error is None and verdict.probabilities is not None, verdict.error
            assert 1.0 - verdict.probabilities["normal"] < C_THRESH


@pytest.mark.parametrize("fault", ["partial_occlusion@0", "channel_failure/rings@0"])
def test_a_stream_does_not_learn_a_fault_there_from_the_first_frame(shipped, fault):
    from jaxfault.monitor.inject import inject_faults, parse_fault

    frames = inject_faults(sim_frames(12, seed=5), (parse_fault(fault),), seed=2)
    verifier = Verifier(shipped, learn_rig=3)
    flagged = []
    for frame in frames:
        verdict = verifier.observe(frame.xyz, frame.timestamp, ring=frame.ring)
        flagged.append(verdict.level.name == "ERROR")
    # Concluded after the counter, and still latched at the end: nothing learnt it away.
    assert flagged[-1] and sum(flagged) >= 6, (flagged, verifier.rig_status)


def test_the_trust_rule_against_a_rig(hidden_rig):
    """Rings numbered by a rig's layout are judged down to RIG_MIN_CONFIDENCE; without a rig
    only trusted rings are; a sweep without rings never is."""
    from jaxfault.rings import MIN_CONFIDENCE, Rings
    from jaxfault.sweep import RIG_MIN_CONFIDENCE, may_judge

    ring = np.zeros(10, np.int32)
    layout = hidden_rig.layout
    conf = (RIG_MIN_CONFIDENCE + MIN_CONFIDENCE) / 2
    blurred = Rings(ring, 32, "table", conf, layout=layout)  # numbered by the rig's layout
    assert not may_judge(blurred) and may_judge(blurred, hidden_rig)
    alone = Rings(ring, 32, "geometry", conf)  # found on the sweep alone: the strict rule
    assert not may_judge(alone, hidden_rig)
    lost = Rings(ring, 32, "table", RIG_MIN_CONFIDENCE - 0.01, layout=layout)
    assert not may_judge(lost) and not may_judge(lost, hidden_rig)
    assert not may_judge(Rings(ring, 0, "none", 0.0), hidden_rig)


def test_kitti_sweeps_are_judged_against_the_other_kitti_sweeps_rig(shipped, realdata, tmp_path):
    """One car's HDL-64E: a rig learnt from one KITTI sweep judges the other, ring-less (its
    scan lines' cones move with the scene, so its rings are found afresh, as many as the rig's)."""
    from jaxfault.io import read_points

    rig = Rig.learn([read_points(realdata / "kitti_hdl64e_2.npz")], shipped.data)
    row = check_file(shipped, realdata / "kitti_hdl64e.bin", rig=rig)
    assert row["verdict"] == "normal", row


def test_the_command_learns_from_a_directory_and_a_pcap(tmp_path, capsys):
    from jaxfault.sim import HDL32E_20HZ, simulate_sequence
    from jaxfault.sim.pcap import write_pcap

    folder = tmp_path / "sweeps"
    folder.mkdir()
    for seed in (1, 2):
        write_points(folder / f"{seed}.npz", simulate_scan(seed, "urban", sensor=HIDDEN))
    out = tmp_path / "dir.json"
    assert rig_main(["learn", str(folder), "--out", str(out), "--model", "none"]) == 0
    assert "rig learnt from 2 sweeps" in capsys.readouterr().out
    assert Rig.load(out).sweeps == 2
    frames = simulate_sequence(4, 4, "urban", sensor=HDL32E_20HZ, returns_only=False)
    pcap = tmp_path / "drive.pcap"
    write_pcap(pcap, frames, HDL32E_20HZ, epoch=1_700_000_000.0)
    out = tmp_path / "pcap.json"
    argv = ["learn", str(pcap), "--sensor", "hdl32e_20hz", "--frames", "2", "--out", str(out)]
    assert rig_main([*argv, "--model", "none", "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["sweeps"] == 2 and summary["rings"] == 32 and summary["ring_field"]


def test_dead_lasers_on_a_ringless_sweep_are_judged_against_its_rig(shipped, tmp_path):
    """A fault must not make a sweep unjudged: dead lasers leave fewer cones than the rig's
    layout, and the sweep is still judged (and flagged), ring-less."""
    reference = simulate_scan(7, "urban", sensor=HIDDEN)
    rig = Rig.learn([reference], shipped.data, drop_ring=True)
    dead = np.isin(reference.ring, np.arange(0, 32, 2))
    path = tmp_path / "dead.npz"
    write_points(path, PointCloud(reference.xyz[~dead]))
    row = check_file(shipped, path, rig=rig)
    assert row["verdict"] == "channel_failure", row


def test_a_rig_keeps_the_lasers_that_saw_nothing_on_its_reference(shipped):
    from jaxfault.sweep import measure

    # The reference saw nothing on its two top lasers (an open sky); a later sweep where they
    # return is still the rig's, not "another sensor".
    full = simulate_scan(3, "urban", sensor=PRESETS["vlp16"])
    sky = full.select(full.ring < 14)
    rig = Rig.learn([sky], shipped.data)
    assert rig.sensor == "vlp16" and rig.n_rings == 16
    assert not rig.level[14:].any()
    sweep = measure(full.xyz, full.ring, shipped.data, rig=rig)
    assert sweep.grid.shape == measure(full.xyz, full.ring, shipped.data).grid.shape


def test_a_dense_units_faulted_sweeps_keep_the_rigs_ring_ids(shipped, realdata):
    """RS-Ruby Plus, lasers 0.1 degree apart, no ring field: a rig learnt from its sweep numbers
    faulted copies of it with the clean sweep's ids, and they are judged. A sweep's own sector
    offsets come from aligning its sectors with each other, and removing returns can shift that
    by a laser's gap; the rig's layout keeps its reference's offsets."""
    import jax

    from jaxfault.faults import apply_fault
    from jaxfault.io import read_points
    from jaxfault.realcheck import fault_variants
    from jaxfault.sweep import may_judge, returns

    ringless = dataclasses.replace(read_points(realdata / "rsrubyplus.npz"), ring=None)
    rig = Rig.learn([ringless], shipped.data)
    assert rig.layout is not None and rig.layout.sector_offsets is not None
    clean = returns(dataclasses.replace(ringless, ring=rig.rings(ringless.xyz).ring), shipped.data)
    same = []
    for v, (_, class_id, config) in enumerate(fault_variants(shipped.data.faults)):
        for i in range(3):
            key = jax.random.fold_in(jax.random.fold_in(jax.random.key(0), v), i)
            faulted, _ = apply_fault(class_id, clean, key, config)
            rings = rig.rings(faulted.xyz)
            assert may_judge(rings, rig), (v, i, rings.describe())
            same.append(np.mean(rings.ring == faulted.ring))
    assert min(same) >= 0.97, np.round(same, 3)


def test_a_dense_rig_hiding_part_of_its_view_keeps_its_ids_on_a_drive(shipped):
    """A simulated RS-Ruby Plus (lasers 0.1 degree apart) with static occlusions of its own,
    ring-less, ten frames into a drive against a rig of its first frame: its sectors' own
    elevation offsets are thrown off where the occlusions hide a band of lasers; the rig's
    layout (found from the point order's firings) keeps its reference's, and every return
    takes its laser's id. Nothing is marked dead."""
    from jaxfault.rig.against import against_rig
    from jaxfault.sim import simulate_sequence
    from jaxfault.sources import rig_blocks

    base = PRESETS["rs_ruby_plus"]
    unit = dataclasses.replace(
        base, blocks=rig_blocks(base.elevations_deg, np.random.default_rng(25))
    )
    drive = [f.cloud for f in simulate_sequence(25, 11, "rural", sensor=unit)]
    rig = Rig.learn([PointCloud(drive[0].xyz)], shipped.data)
    assert rig.layout.source == "firings" and rig.layout.sector_offsets is not None
    later = drive[10]
    rings = rig.rings(later.xyz)
    returned = np.linalg.norm(later.xyz, axis=1) > 0.05
    assert np.mean(rings.ring[returned] == later.ring[returned]) > 0.99, rings.describe()
    sweep = shipped.measure(later.xyz, None, rig=rig)
    assert sweep.judged and against_rig(sweep.cells, rig)["dead_rings"] == []


def test_the_command_leaves_out_a_sweep_without_returns_and_says_so(tmp_path, capsys):
    """A folder of references with one empty sweep in it (a capture's last partial turn):
    the command learns from the others and names the one it left out; Rig.learn itself, asked
    without `skipped`, still refuses, and with nothing left the command refuses in one line."""
    folder = tmp_path / "refs"
    folder.mkdir()
    good = simulate_scan(1, "urban", sensor=HIDDEN)
    write_points(folder / "a.npz", good)
    write_points(folder / "b.npz", PointCloud(np.zeros((50, 3), np.float32)))
    out = tmp_path / "rig.json"
    assert rig_main(["learn", str(folder), "--out", str(out), "--model", "none"]) == 0
    text = capsys.readouterr()
    assert "rig learnt from 1 of 2 sweeps" in text.out, text.out
    assert "b.npz left out of the rig: sweep 1 holds 0 returns" in text.err, text.err
    assert Rig.load(out).sweeps == 1
    empty = PointCloud(np.zeros((50, 3), np.float32))
    with pytest.raises(RigError, match="sweep 1 holds 0 returns"):
        Rig.learn([good, empty])
    skipped = []
    assert Rig.learn([good, empty], skipped=skipped).sweeps == 1 and skipped[0][0] == 1
    with pytest.raises(RigError, match="no sweep to learn from"):
        Rig.learn([empty, empty], skipped=[])
