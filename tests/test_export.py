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
from jaxfault.io import PointCloud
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
    xyz = np.load(sys.argv[2])
    grid = () if sys.argv[4] == "-" else (np.load(sys.argv[4]),)
    out = detect.call(xyz, np.ones(len(xyz), bool), *grid)
    np.save(sys.argv[3], np.asarray(out))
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


def test_artifact_runs_without_jaxfault_and_matches(exported, tmp_path):
    predictor, artifact, out = exported
    cloud = simulate_scan(5, "rural")
    xyz = cloud.xyz
    np.save(tmp_path / "xyz.npy", xyz)
    grid = predictor.grid(xyz, cloud.ring)  # a host computation, an input of the artifact
    grid_arg = "-" if grid is None else str(tmp_path / "grid.npy")
    if grid is not None:
        np.save(grid_arg, grid)
    script = tmp_path / "load.py"
    script.write_text(LOADER)
    argv = [sys.executable, str(script), str(artifact), str(tmp_path / "xyz.npy")]
    result = subprocess.run(
        [*argv, str(tmp_path / "p.npy"), grid_arg],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert result.returncode == 0, result.stderr
    assert "loaded without jaxfault []" in result.stdout
    outside = np.load(tmp_path / "p.npy")
    detect = jax.export.deserialize(artifact.read_bytes())
    extra = () if grid is None else (grid,)
    inside = np.asarray(detect.call(xyz, np.ones(len(xyz), bool), *extra))
    np.testing.assert_array_equal(outside, inside)
    points, valid = predictor.preprocess(PointCloud(xyz))  # the same in-graph preprocessing
    extra = () if grid is None else (grid[None],)
    reference = np.asarray(predictor.predict(points[None], valid[None], *extra)[0])
    np.testing.assert_allclose(outside, reference, atol=1e-5)
    meta = json.loads((out / jexport.METADATA).read_text())
    assert meta["output"]["classes"] == list(CLASSES)
    assert meta["inputs"]["sampling_window"] == jexport.sampling_window(predictor)
    assert meta["platforms"] == ["cpu"]


def test_artifact_takes_a_sweep_smaller_than_its_window(exported):
    predictor, artifact, _ = exported
    detect = jax.export.deserialize(artifact.read_bytes())
    cloud = simulate_scan(2, "urban")
    n = 3000  # fewer points than the 12,288-point window
    assert n < jexport.sampling_window(predictor)
    xyz = cloud.xyz[:n]
    grid = predictor.grid(xyz, cloud.ring[:n])
    extra = () if grid is None else (grid,)
    small = np.asarray(detect.call(xyz, np.ones(n, bool), *extra))
    padded = np.concatenate([xyz, np.full((500, 3), 7.0, np.float32)])
    mask = np.arange(n + 500) < n
    np.testing.assert_allclose(small, np.asarray(detect.call(padded, mask, *extra)), atol=1e-6)
    np.testing.assert_allclose(small, predictor.predict_sweep(xyz, cloud.ring[:n])[0], atol=1e-5)


def test_cli_writes_artifact(tmp_path, capsys):
    assert jexport.main(["--out", str(tmp_path), "--platforms", "cpu"]) == 0
    assert (tmp_path / jexport.ARTIFACT).stat().st_size > 10_000
    assert "wrote" in capsys.readouterr().out
    assert jexport.main(["--model", str(tmp_path / "missing"), "--out", str(tmp_path)]) == 2


def test_artifact_matches_the_predictor_on_every_real_sweep(exported, realdata):
    from jaxfault.io import read_points

    predictor, artifact, _ = exported
    detect = jax.export.deserialize(artifact.read_bytes())
    data = predictor.config.data
    files = sorted(p for p in realdata.iterdir() if p.suffix in (".bin", ".pcd", ".npz"))
    worst = {}
    for path in files:
        cloud = read_points(path)
        xyz, n = cloud.xyz, len(cloud.xyz)
        grid = predictor.grid(xyz, cloud.ring)
        extra = () if grid is None else (grid,)
        outside = np.asarray(detect.call(xyz, np.ones(n, bool), *extra))
        reference = predictor.predict_sweep(xyz, cloud.ring)[0]
        worst[path.name] = float(np.max(np.abs(outside - reference)))
    assert max(worst.values()) <= 1e-5, worst
    assert data.sampling == "distance"
