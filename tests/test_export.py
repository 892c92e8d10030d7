"""The jax.export artifact runs without the jaxfault package and gives the predictor's output."""

import json
import subprocess
import sys
import textwrap

import jax
import numpy as np
import pytest

from jaxfault import CLASSES
from jaxfault import export as jexport
from jaxfault.predict import DEFAULT_MODEL, load_predictor
from jaxfault.sim import simulate_scan

LOADER = textwrap.dedent(
    """
    import importlib.abc, sys

    class NoJaxfault(importlib.abc.MetaPathFinder):
        def find_spec(self, name, path=None, target=None):
            if name == "jaxfault" or name.startswith("jaxfault."):
                raise ImportError("jaxfault is blocked in this process")
            return None

    sys.meta_path.insert(0, NoJaxfault())
    try:
        import jaxfault  # noqa: F401
    except ImportError:
        pass
    else:
        raise SystemExit("jaxfault was importable")

    import jax, numpy as np
    detect = jax.export.deserialize(open(sys.argv[1], "rb").read())
    sweeps = np.load(sys.argv[2])  # xyz_<i>, valid_<i>, ring_<i> (absent for no grid)
    out = []
    for i in range(len([k for k in sweeps.files if k.startswith("xyz_")])):
        extra = (sweeps[f"ring_{i}"],) if f"ring_{i}" in sweeps.files else ()
        out.append(np.asarray(detect.call(sweeps[f"xyz_{i}"], sweeps[f"valid_{i}"], *extra)))
    np.save(sys.argv[3], np.stack(out))
    print("loaded without jaxfault", sorted(m for m in sys.modules if m.startswith("jaxfault")))
    """
)


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    out = tmp_path_factory.mktemp("exported")
    predictor = load_predictor(DEFAULT_MODEL)
    # Run the predictor first (as Verifier.warmup does): its KD-tree kNN is traced, and the
    # export must still serialize (it once raised "serialization of host_callbacks").
    predictor.predict_cloud(simulate_scan(1, "urban"))
    return predictor, jexport.export_predictor(predictor, out, platforms=("cpu",)), out


def _outside(artifact, sweeps, tmp_path) -> np.ndarray:
    """The artifact's probabilities of each ``(xyz, valid, ring)`` in `sweeps`, computed in a
    Python process that cannot import jaxfault."""
    arrays = {}
    for i, (xyz, valid, ring) in enumerate(sweeps):
        arrays[f"xyz_{i}"], arrays[f"valid_{i}"] = xyz.astype(np.float32), valid
        if ring is not None:
            arrays[f"ring_{i}"] = ring.astype(np.int32)
    np.savez(tmp_path / "sweeps.npz", **arrays)
    script = tmp_path / "load.py"
    script.write_text(LOADER)
    argv = [sys.executable, str(script), str(artifact), str(tmp_path / "sweeps.npz")]
    result = subprocess.run(
        [*argv, str(tmp_path / "p.npy")], cwd=tmp_path, capture_output=True, text=True, timeout=600
    )
    assert result.returncode == 0, result.stderr
    assert "loaded without jaxfault []" in result.stdout
    return np.load(tmp_path / "p.npy")


def test_artifact_runs_without_jaxfault_and_matches(exported, tmp_path):
    predictor, artifact, out = exported
    assert predictor.uses_grid
    cloud = simulate_scan(5, "rural")
    xyz, n = cloud.xyz, len(cloud.xyz)
    (outside,) = _outside(artifact, [(xyz, np.ones(n, bool), cloud.ring)], tmp_path)
    detect = jax.export.deserialize(artifact.read_bytes())
    inside = np.asarray(detect.call(xyz, np.ones(n, bool), cloud.ring.astype(np.int32)))
    np.testing.assert_array_equal(outside, inside)
    np.testing.assert_allclose(outside, predictor.predict_sweep(xyz, cloud.ring)[0], atol=1e-5)
    meta = json.loads((out / jexport.METADATA).read_text())
    assert meta["function"] == "detect(xyz, valid, ring) -> probabilities"
    assert meta["output"]["classes"] == list(CLASSES)
    assert meta["inputs"]["sampling_window"] == jexport.sampling_window(predictor)
    assert meta["platforms"] == ["cpu"]


def test_artifact_takes_a_sweep_smaller_than_its_window(exported):
    predictor, artifact, _ = exported
    detect = jax.export.deserialize(artifact.read_bytes())
    cloud = simulate_scan(2, "urban")
    n = 3000  # fewer points than the 12,288-point window
    assert n < jexport.sampling_window(predictor)
    xyz, ring = cloud.xyz[:n], cloud.ring[:n].astype(np.int32)
    small = np.asarray(detect.call(xyz, np.ones(n, bool), ring))
    padded = np.concatenate([xyz, np.full((500, 3), 7.0, np.float32)])
    mask = np.arange(n + 500) < n
    ring_padded = np.concatenate([ring, np.full(500, 3, np.int32)])
    np.testing.assert_allclose(small, np.asarray(detect.call(padded, mask, ring_padded)), atol=1e-6)
    np.testing.assert_allclose(small, predictor.predict_sweep(xyz, ring)[0], atol=1e-5)


def test_cli_writes_artifact(tmp_path, capsys):
    assert jexport.main(["--out", str(tmp_path), "--platforms", "cpu"]) == 0
    assert (tmp_path / jexport.ARTIFACT).stat().st_size > 10_000
    assert "wrote" in capsys.readouterr().out
    assert jexport.main(["--model", str(tmp_path / "missing"), "--out", str(tmp_path)]) == 2


BUCKET = 65536  # the real sweeps padded to a few sizes: the artifact compiles once per size


def test_artifact_matches_the_predictor_on_every_real_sweep(exported, realdata, tmp_path):
    """Every shared real sweep, with its ring field and with it withheld (rings recovered on
    the host), through the artifact in a Python without jaxfault: the predictor's
    probabilities within 1e-4."""
    from jaxfault.io import is_scan_file, read_points
    from jaxfault.rings import recover_rings

    predictor, artifact, _ = exported
    files = sorted(p for p in realdata.iterdir() if is_scan_file(p))
    sweeps, expected, names = [], [], []
    for path in files:
        cloud = read_points(path)
        n = len(cloud.xyz)
        size = -(-n // BUCKET) * BUCKET
        xyz = np.zeros((size, 3), np.float32)
        xyz[:n] = cloud.xyz
        valid = np.arange(size) < n
        fields = [("field", cloud.ring)] if cloud.ring is not None else []
        for how, field in fields + [("recovered", None)]:
            ring = recover_rings(cloud.xyz, field).ring
            sweeps.append((xyz, valid, np.concatenate([ring, np.zeros(size - n, np.int32)])))
            expected.append(predictor.predict_sweep(cloud.xyz, field)[0])
            names.append(f"{path.name} ({how})")
    outside = _outside(artifact, sweeps, tmp_path)
    worst = dict(zip(names, np.max(np.abs(outside - np.stack(expected)), axis=1), strict=True))
    assert len(worst) >= 2 * len(files) - 4 and max(worst.values()) <= 1e-4, worst


def test_artifact_with_a_rig_baked_in_matches_the_predictor_with_it(realdata, tmp_path):
    """Argoverse 2's lower unit, whose body the shipped model calls occluded: with its rig
    baked in, the artifact (outside jaxfault) gives what predict_sweep(rig=...) gives, normal
    and with a blocked sector, with the ring field and with rings numbered by the rig."""
    from jaxfault.geometry import azimuth
    from jaxfault.io import read_points
    from jaxfault.rig import Rig

    predictor = load_predictor(DEFAULT_MODEL)
    cloud = read_points(realdata / "av2_vlp32c_lower.npz")
    rig = Rig.learn([cloud], predictor.data)
    rig.save(tmp_path / "rig.json")
    out = tmp_path / "exported"
    assert (
        jexport.main(["--out", str(out), "--platforms", "cpu", "--rig", str(tmp_path / "rig.json")])
        == 0
    )
    meta = json.loads((out / jexport.METADATA).read_text())
    assert meta["rig"] == rig.summary()
    a = np.degrees(azimuth(cloud.xyz.astype(np.float64)))
    blocked = cloud.select(~((a >= 60.0) & (a < 100.0)))
    sweeps, expected = [], []
    for c in (cloud, blocked):
        for ring in (c.ring, rig.rings(c.xyz).ring):
            sweeps.append((c.xyz, np.ones(len(c), bool), ring))
            expected.append(predictor.predict_sweep(c.xyz, ring, rig=rig)[0])
    outside = _outside(out / jexport.ARTIFACT, sweeps, tmp_path)
    np.testing.assert_allclose(outside, np.stack(expected), atol=1e-4)
    assert outside[0, 0] > 0.9 and outside[2, 3] > 0.9  # normal; the blocked sector caught
