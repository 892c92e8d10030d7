"""The tests that would have caught a detector that learnt the simulator: the shipped model on
real sweeps of every shared sensor, normal and with the project's faults, and on the
simulator's 20 Hz preset."""

from pathlib import Path

import numpy as np
import pytest
from conftest import REALDATA

from jaxfault import CLASSES
from jaxfault.config import VerifierConfig
from jaxfault.io import read_points
from jaxfault.predict import load_predictor
from jaxfault.realcheck import check_sweeps
from jaxfault.sim import FAMILIES, HDL32E_20HZ, simulate_scan

SHIPPED = Path(__file__).resolve().parents[1] / "pretrained" / "default"
C_THRESH = VerifierConfig().c_thresh
SUFFIXES = (".bin", ".pcd", ".npy", ".npz")


@pytest.fixture(scope="module")
def shipped():
    return load_predictor(SHIPPED)


# Known misses of the shipped model, measured by benchmarks/real.py and stated in
# benchmarks/README.md: strict xfails, so a model that fixes one of them makes the suite say so.
KNOWN_FAULTY_NORMAL = {
    "rsrubyplus.npz": "RS-Ruby Plus (128 beams, 11 % of its slots return): c_model 0.993",
    "av2_vlp32c_lower.npz": "Argoverse 2's upside-down lower unit: its vehicle and the upper unit "
    "hide the same sectors every sweep; partial occlusion, c_model 0.994",
}
# Channel failure by clusters on the fast_gicp sweep (a campus without a ring field, its
# ground band taken on a wall, benchmarks/README.md): 1 of benchmarks/real.py's 4 draws caught,
# 1 of the 3 here (the two others called partial occlusion).
KNOWN_MISSED_FAULTS: dict[tuple[str, str], str] = {
    ("hdl32e_fastgicp.pcd", "channel_failure/clusters"): "fast_gicp clusters: 1 of 3 caught",
}


# The same with the ring field withheld (rings recovered, jaxfault.rings).
KNOWN_FAULTY_NORMAL_WITHOUT_RING = dict(KNOWN_FAULTY_NORMAL)


def _sweeps(known=KNOWN_FAULTY_NORMAL):
    folder = REALDATA if REALDATA.is_dir() else None
    names = sorted(p.name for p in folder.iterdir() if p.suffix in SUFFIXES) if folder else []
    return [
        pytest.param(n, marks=pytest.mark.xfail(strict=True, reason=known[n])) if n in known else n
        for n in names
    ]


def test_every_shared_real_sweep_is_checked(realdata):
    names = sorted(p.name for p in realdata.iterdir() if p.suffix in SUFFIXES)
    # The known misses name files the folder holds (the parametrised test reads them all).
    assert names and set(KNOWN_FAULTY_NORMAL) <= set(names)
    assert set(KNOWN_FAULTY_NORMAL_WITHOUT_RING) <= set(names)


def _assert_normal(probs, name):
    c_model = 1.0 - float(probs[0])
    called = CLASSES[int(np.argmax(probs))]
    assert called == "normal" and c_model < C_THRESH, f"{name}: {called}, c_model {c_model:.3f}"


@pytest.mark.parametrize("name", _sweeps())
def test_shipped_model_calls_the_real_normal_sweep_normal(shipped, realdata, name):
    _assert_normal(shipped.predict_cloud(read_points(realdata / name)), name)


@pytest.mark.parametrize("name", _sweeps(KNOWN_FAULTY_NORMAL_WITHOUT_RING))
def test_shipped_model_calls_the_real_normal_sweep_normal_without_its_ring(shipped, realdata, name):
    cloud = read_points(realdata / name)
    _assert_normal(shipped.predict_sweep(cloud.xyz, None)[0], name)


VARIANTS = ("channel_failure/clusters", "channel_failure/rings", "global_occlusion",
            "partial_occlusion")  # fmt: skip


def _fault_cases():
    cases = []
    for name in ("nuscenes_hdl32e.pcd.bin", "hdl32e_fastgicp.pcd"):
        for variant in VARIANTS:
            reason = KNOWN_MISSED_FAULTS.get((name, variant))
            marks = [pytest.mark.xfail(strict=True, reason=reason)] if reason else []
            cases.append(pytest.param(name, variant, marks=marks))
    return cases


@pytest.fixture(scope="module")
def hdl32e_results(shipped, realdata):
    names = ("nuscenes_hdl32e.pcd.bin", "hdl32e_fastgicp.pcd")
    return check_sweeps(shipped, {n: read_points(realdata / n) for n in names}, draws=3, seed=0)


@pytest.mark.parametrize("name, variant", _fault_cases())
def test_shipped_model_detects_each_fault_on_real_hdl32e_sweeps(hdl32e_results, name, variant):
    rows = [r for r in hdl32e_results if r.sweep == name and r.variant == variant]
    assert len(rows) == 3
    # Most draws are flagged at the verifier's threshold and named right.
    flagged = sum(r.c_model >= C_THRESH for r in rows)
    named = sum(r.predicted == r.label for r in rows)
    assert flagged >= 2 and named >= 2, (
        f"{variant} on {name}: c_model {[round(r.c_model, 3) for r in rows]}, "
        f"called {[CLASSES[r.predicted] for r in rows]}"
    )


def test_each_example_says_the_share_of_returns_its_fault_removed(hdl32e_results):
    for r in hdl32e_results:
        if r.variant == "normal":
            assert r.removed == 0.0
        elif r.variant == "global_occlusion":  # each return removed with p ~ U[0.3, 0.5]
            assert 0.27 <= r.removed <= 0.53, r
        else:
            assert 0.0 < r.removed <= 1.0, r


def test_a_subset_of_the_variants_draws_the_same_faults(shipped, realdata, hdl32e_results):
    name = "nuscenes_hdl32e.pcd.bin"
    cloud = read_points(realdata / name)
    subset = check_sweeps(shipped, {name: cloud}, draws=3, seed=0, variants=["global_occlusion"])
    whole = [
        r for r in hdl32e_results if r.sweep == name and r.variant in ("normal", "global_occlusion")
    ]
    assert [(r.variant, r.seed, r.removed) for r in subset] == [
        (r.variant, r.seed, r.removed) for r in whole
    ]
    with pytest.raises(ValueError, match="unknown fault variants"):
        check_sweeps(shipped, {name: cloud}, variants=["dirt"])
    with pytest.raises(TypeError, match="the string"):
        check_sweeps(shipped, {name: cloud}, variants="global_occlusion")


@pytest.mark.parametrize("name", ["pandar40p.npz", "pandarqt64.npz"])
def test_shipped_model_sees_a_dirty_window_on_a_dual_return_unit(shipped, realdata, name):
    """Dual-return sweeps report every firing twice: random removal of 30-50 % of the
    returns empties few firings, and a grid of firings alone would call it normal."""
    cloud = read_points(realdata / name)
    results = check_sweeps(shipped, {name: cloud}, draws=3, seed=1, variants=["global_occlusion"])
    assert [r.variant for r in results] == ["normal"] + ["global_occlusion"] * 3
    rows = results[1:]
    assert [CLASSES[r.predicted] for r in rows] == ["global_occlusion"] * 3
    assert min(r.c_model for r in rows) >= C_THRESH


def test_shipped_model_calls_the_20hz_preset_normal(shipped):
    c_model = []
    for seed in range(9):
        cloud = simulate_scan(seed, FAMILIES[seed % len(FAMILIES)], sensor=HDL32E_20HZ)
        c_model.append(1.0 - float(shipped.predict_cloud(cloud)[0]))
    assert max(c_model) < C_THRESH, np.round(c_model, 3)


def test_the_real_check_against_a_rig_takes_the_rigs_marks_where_the_model_says_normal(
    shipped, realdata
):
    """Against a rig learnt from the sweep itself: the normal sweep is normal and unmarked;
    every example whose model class is normal but whose marks name a fault is counted as that
    fault, and every global occlusion draw (a third of the returns and more, at random) is
    named global occlusion, by the model or by the marks."""
    from jaxfault.rig import Rig

    name = "pandar40p.npz"
    cloud = read_points(realdata / name)
    rig = Rig.learn([cloud], shipped.data)
    results = check_sweeps(shipped, {name: cloud}, draws=3, seed=2, rigs={name: rig})
    normal = results[0]
    assert normal.variant == "normal" and normal.predicted == 0 and normal.marked is None
    decided = [r for r in results if int(np.argmax(r.probabilities)) == 0 and r.marked]
    assert decided, "no example the model calls normal was marked: the test says nothing"
    assert all(r.predicted == CLASSES.index(r.marked) for r in decided), decided
    rows = [r for r in results if r.variant == "global_occlusion"]
    assert [CLASSES[r.predicted] for r in rows] == ["global_occlusion"] * 3, rows
