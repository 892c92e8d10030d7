"""A single sweep against its rig (:mod:`jaxfault.rig.against`): the marks that decide a
verdict where the model calls the sweep normal (dead rings, the whole sweep thinned, evenly or
not), and the losses that a change of scene since the rig's sweep makes, which decide nothing."""

from pathlib import Path

import numpy as np
import pytest
from conftest import tilted

from jaxfault import check
from jaxfault.check import check_file
from jaxfault.grid import RingCells
from jaxfault.io import PointCloud, read_points, write_points
from jaxfault.predict import load_predictor
from jaxfault.rig import Rig
from jaxfault.rig.against import EVEN_SPREAD, against_rig, judge
from jaxfault.sim import PRESETS, simulate_scan

SHIPPED = Path(__file__).resolve().parents[1] / "pretrained" / "default"


@pytest.fixture(scope="module")
def shipped():
    return load_predictor(SHIPPED)


def _marks(predictor, cloud: PointCloud, rig: Rig) -> dict:
    return against_rig(predictor.measure(cloud.xyz, cloud.ring, rig=rig).cells, rig)


def test_the_model_decides_where_it_flags_and_the_rig_where_it_does_not():
    flagged = np.array([0.05, 0.05, 0.1, 0.8])
    calm = np.array([0.7, 0.1, 0.15, 0.05])
    marked = {"fault_class": "global_occlusion"}
    assert judge(flagged, marked, 0.9) == ("partial_occlusion", "model")
    assert judge(calm, marked, 0.9) == ("global_occlusion", "rig")
    assert judge(calm, {"fault_class": None}, 0.9) == ("normal", "model")
    assert judge(calm, None, 0.9) == ("normal", "model")
    with pytest.raises(ValueError, match="probabilities"):
        judge(np.full(4, np.nan), marked, 0.9)  # a sweep not judged has no verdict


def test_a_blocked_sector_decides_only_beside_a_model_that_leans_to_partial_occlusion():
    leaning = np.array([0.2, 0.05, 0.05, 0.7])  # c_model 0.8: below the threshold
    calm = np.array([0.9, 0.02, 0.02, 0.06])
    other = np.array([0.2, 0.7, 0.05, 0.05])  # leaning to another fault
    sector = {"fault_class": None, "azimuth_deg": [[40.0, 80.0]]}
    assert judge(leaning, sector, 0.9) == ("partial_occlusion", "model and rig")
    assert judge(calm, sector, 0.9) == ("normal", "model")
    assert judge(other, sector, 0.9) == ("normal", "model")
    assert judge(leaning, {"fault_class": None, "azimuth_deg": []}, 0.9) == ("normal", "model")
    assert judge(leaning, None, 0.9) == ("normal", "model")


def test_check_names_a_blocked_sector_partial_occlusion_where_the_model_leans_to_it(
    shipped, realdata, tmp_path, monkeypatch
):
    """`check --rig`'s wiring of the third rule: the model's probabilities are set (leaning to
    partial occlusion below the threshold); a sector of the real VLP-16 sweep emptied against
    its rig makes the verdict partial occlusion, decided by both; the sweep itself stays
    normal with the same probabilities, since nothing is marked on it."""
    from jaxfault.geometry import azimuth

    cloud = read_points(realdata / "vlp16.npz")
    rig = Rig.learn([cloud], shipped.data)
    leaning = np.array([0.3, 0.05, 0.05, 0.6], np.float32)
    monkeypatch.setattr(shipped, "predict_measured", lambda sweep, pooled=None: leaning)
    a = np.degrees(azimuth(cloud.xyz.astype(np.float64))) % 360
    path = tmp_path / "blocked.npz"
    write_points(path, cloud.select(~((a >= 60) & (a < 120))))
    row = check_file(shipped, path, rig=rig)
    assert row["against_rig"]["azimuth_deg"], row
    assert row["verdict"] == "partial_occlusion" and row["decided_by"] == "model and rig", row
    assert "verdict from a blocked sector against the rig" in check._text(row)
    write_points(tmp_path / "itself.npz", cloud)
    row = check_file(shipped, tmp_path / "itself.npz", rig=rig)
    assert row["verdict"] == "normal" and not row["against_rig"]["azimuth_deg"], row


def test_a_sweep_with_no_firing_step_is_marked_with_nothing(shipped, realdata):
    """Cells without a firing step have no occupancy to compare: all zero would read as a
    sweep that lost everything, a global occlusion the rig never saw."""
    rig = Rig.learn([read_points(realdata / "vlp16.npz")], shipped.data)
    zeros = np.zeros((rig.n_rings, rig.sectors))
    marks = against_rig(RingCells(zeros, zeros, zeros, zeros, 0, rig.n_rings), rig)
    assert marks["fault_class"] is None and not marks["whole_sweep"], marks


def test_a_sweep_thinned_at_random_is_global_occlusion_against_its_rig(shipped, realdata, tmp_path):
    """30 % of the real Pandar40P sweep's returns removed at random thins every ring alike.
    The model alone calls it normal (a dual-return unit: few firings empty); against its rig
    the marks name global occlusion, and that is the check's verdict, decided by the rig."""
    cloud = read_points(realdata / "pandar40p.npz")
    rig = Rig.learn([cloud], shipped.data)
    assert _marks(shipped, cloud, rig)["fault_class"] is None  # its own reference
    thinned = cloud.select(np.random.default_rng(0).random(len(cloud)) >= 0.3)
    marks = _marks(shipped, thinned, rig)
    assert marks["whole_sweep"] and marks["ring_spread"] < EVEN_SPREAD, marks
    assert marks["fault_class"] == "global_occlusion"
    path = tmp_path / "thinned.npz"
    write_points(path, thinned)
    row = check_file(shipped, path, rig=rig)
    assert row["c_model"] < 0.9, row  # the model alone: normal
    assert row["verdict"] == "global_occlusion" and row["decided_by"] == "rig", row
    assert row["against_rig"]["evenly"] is True
    text = check._text(row)
    assert "the whole sweep thinned, evenly over the rings" in text
    assert "verdict from the rig's marks" in text
    assert check_file(shipped, path)["verdict"] == "normal"  # without the rig


def test_a_sweep_whose_rings_thinned_unevenly_is_channel_failure_against_its_rig(shipped, realdata):
    """Four fifths of the lower rings' returns removed and none of the others: the whole sweep
    thinned, but not evenly over the rings, which random removal cannot do."""
    cloud = read_points(realdata / "pandar40p.npz")
    rig = Rig.learn([cloud], shipped.data)
    lower = cloud.ring < np.median(cloud.ring)
    hit = np.random.default_rng(1).random(len(cloud)) < 0.8
    marks = _marks(shipped, cloud.select(~(lower & hit)), rig)
    assert marks["whole_sweep"] and marks["ring_spread"] >= EVEN_SPREAD, marks
    assert marks["evenly"] is False
    assert marks["fault_class"] == "channel_failure"


def test_a_ring_silent_at_the_top_is_not_a_dead_laser_against_a_rig(shipped, realdata):
    """The VLP-16's top laser returns nothing: between the rig's sweep and this one that is
    what open sky does (the stage's silent-ring rule holds only between two consecutive
    sweeps), so it names no fault; a laser dark between live ones does."""
    cloud = read_points(realdata / "vlp16.npz")
    rig = Rig.learn([cloud], shipped.data)
    top = int(cloud.ring.max())
    marks = _marks(shipped, cloud.select(cloud.ring != top), rig)
    assert top not in marks["dead_rings"] and marks["fault_class"] is None, marks
    marks = _marks(shipped, cloud.select(cloud.ring != 9), rig)
    assert marks["dead_rings"] == [9] and marks["fault_class"] == "channel_failure", marks


@pytest.mark.parametrize("sensor", ["hdl32e", "os1_64"])
def test_a_change_of_scene_since_the_rigs_sweep_names_no_fault(shipped, sensor):
    """A rig learnt in a street judges a sweep in open country: the rings near the horizon lose
    a third of their returns and more (a rule for such a band would call it channel failure),
    and a sector may empty; none of it is a fault."""
    rig = Rig.learn([simulate_scan(100, "urban", sensor=PRESETS[sensor])], shipped.data)
    sweep = simulate_scan(102, "rural", sensor=PRESETS[sensor])
    marks = _marks(shipped, sweep, rig)
    assert marks["lost"] > 0.05, marks  # the scene did change
    assert marks["fault_class"] is None, marks


def test_check_names_a_unit_tilted_in_the_files_frame(shipped, realdata, tmp_path):
    """The real nuScenes sweep turned as a unit pitched 30 degrees and rolled 10 in a vehicle
    frame, with its ring field and without: `check` finds the tilt (31.5 degrees), says so,
    names the sensor from the field as on the level sweep, and judges it normal, as level
    (before: the field's medians, taken in the tilted frame, matched no table)."""
    cloud = read_points(realdata / "nuscenes_hdl32e.pcd.bin")
    xyz = tilted(cloud.xyz, 30.0, 10.0).astype(np.float32)
    path = tmp_path / "tilted.npz"
    write_points(path, PointCloud(xyz, cloud.intensity, cloud.ring))
    for drop_ring in (False, True):
        row = check_file(shipped, path, drop_ring=drop_ring)
        assert row["verdict"] == "normal", row
        assert row["rings"]["tilt_deg"] == pytest.approx(31.5, abs=0.3), row["rings"]
        assert "spin axis 31." in check._text(row)
        if not drop_ring:  # the field's rings fit the published table about the unit's axis
            assert row["rings"]["sensor"] == "HDL-32E", row["rings"]
    level = check_file(shipped, realdata / "nuscenes_hdl32e.pcd.bin")
    assert "tilt_deg" not in level["rings"]
