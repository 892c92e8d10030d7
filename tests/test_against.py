"""A single sweep against its rig (:mod:`jaxfault.monitor.against`): the marks that decide a
verdict where the model calls the sweep normal (dead rings, the whole sweep thinned, evenly or
not), and the losses that a change of scene since the rig's sweep makes, which decide nothing."""

from pathlib import Path

import numpy as np
import pytest

from jaxfault.check import check_file
from jaxfault.io import PointCloud, read_points, write_points
from jaxfault.monitor.against import EVEN_SPREAD, against_rig, judge
from jaxfault.predict import load_predictor
from jaxfault.rig import Rig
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


def test_a_sweep_thinned_at_random_is_global_occlusion_against_its_rig(shipped, realdata, tmp_path):
    """A third of the real Pandar40P sweep's returns removed at random thins every ring alike:
    the rig's marks name global occlusion, and so does the check, whoever decides."""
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
    assert row["verdict"] == "global_occlusion" and row["decided_by"] in ("model", "rig"), row
    assert row["against_rig"]["fault_class"] == "global_occlusion"


def test_a_sweep_whose_rings_thinned_unevenly_is_channel_failure_against_its_rig(shipped, realdata):
    """Four fifths of the lower rings' returns removed and none of the others: the whole sweep
    thinned, but not evenly over the rings, which random removal cannot do."""
    cloud = read_points(realdata / "pandar40p.npz")
    rig = Rig.learn([cloud], shipped.data)
    lower = cloud.ring < np.median(cloud.ring)
    hit = np.random.default_rng(1).random(len(cloud)) < 0.8
    marks = _marks(shipped, cloud.select(~(lower & hit)), rig)
    assert marks["whole_sweep"] and marks["ring_spread"] >= EVEN_SPREAD, marks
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
    a third of their returns and more, and sectors empty; none of it is a fault."""
    rig = Rig.learn([simulate_scan(100, "urban", sensor=PRESETS[sensor])], shipped.data)
    sweep = simulate_scan(102, "rural", sensor=PRESETS[sensor])
    marks = _marks(shipped, sweep, rig)
    assert marks["lost"] > 0.05, marks  # the scene did change
    assert marks["fault_class"] is None, marks
