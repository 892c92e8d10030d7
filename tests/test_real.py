"""The tests that would have caught a detector that learnt the simulator: the shipped model on
real sweeps of every shared sensor, normal and with the project's faults, and on the
simulator's 20 Hz preset."""

from pathlib import Path

import numpy as np
import pytest

from jaxfault import CLASSES
from jaxfault.io import read_points
from jaxfault.predict import load_predictor
from jaxfault.realcheck import check_sweeps
from jaxfault.sim import FAMILIES, HDL32E_20HZ, simulate_scan
from jaxfault.verifier import VerifierConfig

SHIPPED = Path(__file__).resolve().parents[1] / "pretrained" / "default"
C_THRESH = VerifierConfig().c_thresh
SUFFIXES = (".bin", ".pcd", ".npy", ".npz")


@pytest.fixture(scope="module")
def shipped():
    return load_predictor(SHIPPED)


def test_shipped_model_calls_every_real_normal_sweep_normal(shipped, realdata):
    files = sorted(p for p in realdata.iterdir() if p.suffix in SUFFIXES)
    assert files
    c_model = {p.name: 1.0 - float(shipped.predict_cloud(read_points(p))[0]) for p in files}
    faulty = {name: round(c, 3) for name, c in c_model.items() if c >= C_THRESH}
    assert not faulty, f"real normal sweeps called faulty (c_model >= {C_THRESH}): {faulty}"


@pytest.mark.parametrize("name", ["nuscenes_hdl32e.pcd.bin", "hdl32e_fastgicp.pcd"])
def test_shipped_model_detects_each_fault_on_real_hdl32e_sweeps(shipped, realdata, name):
    results = check_sweeps(shipped, {name: read_points(realdata / name)}, draws=3, seed=0)
    for variant in ("channel_failure/clusters", "channel_failure/rings", "global_occlusion",
                    "partial_occlusion"):  # fmt: skip
        rows = [r for r in results if r.variant == variant]
        assert len(rows) == 3
        # Every draw is flagged at the verifier's threshold, and most are named right.
        flagged = [r.c_model >= C_THRESH for r in rows]
        named = [CLASSES[r.predicted] for r in rows]
        assert all(flagged), f"{variant} on {name}: c_model {[r.c_model for r in rows]}"
        assert sum(r.predicted == r.label for r in rows) >= 2, f"{variant}: called {named}"


def test_shipped_model_calls_the_20hz_preset_normal(shipped):
    c_model = []
    for seed in range(9):
        cloud = simulate_scan(seed, FAMILIES[seed % len(FAMILIES)], sensor=HDL32E_20HZ)
        c_model.append(1.0 - float(shipped.predict_cloud(cloud)[0]))
    assert max(c_model) < C_THRESH, np.round(c_model, 3)
