"""train.py / evaluate.py end to end on configs/test.py: train, checkpoint, resume, evaluate."""

import dataclasses
import json
import shutil
import subprocess
import sys
from pathlib import Path

import jax
import numpy as np
import optax
import pytest
from jax.sharding import Mesh, NamedSharding
from jax.sharding import PartitionSpec as P

from jaxfault import CLASSES
from jaxfault.config import DataConfig, SourceConfig
from jaxfault.data import build_dataset, load_split
from jaxfault.evaluation import evaluate_predictor
from jaxfault.predict import load_predictor
from jaxfault.training import (
    TrainConfig,
    init_state,
    load_config,
    make_train_step,
    train_and_evaluate,
)

ROOT = Path(__file__).resolve().parents[1]
TEST_CONFIG = ROOT / "configs" / "test.py"


TIMINGS = ("epoch_seconds", "data_seconds", "step_seconds", "val_seconds")


def _without_timing(rows):
    return [{k: v for k, v in r.items() if k not in TIMINGS} for r in rows]


def _metrics(workdir):
    return [json.loads(x) for x in (workdir / "metrics.jsonl").read_text().splitlines()]


@pytest.fixture(scope="module")
def data_dir(tmp_path_factory):
    config = load_config(TEST_CONFIG)
    out = tmp_path_factory.mktemp("data") / "test"
    build_dataset(out, config.data, workers=1, progress=False)
    return out


@pytest.fixture(scope="module")
def trained(tmp_path_factory, data_dir):
    config = load_config(TEST_CONFIG, [f"data_dir={data_dir}"])
    workdir = tmp_path_factory.mktemp("runs") / "full"
    result = train_and_evaluate(config, workdir, progress=False)
    return config, workdir, result


def test_config_files_and_overrides():
    config = load_config(
        ROOT / "configs" / "default.py",
        [
            "batch_size=32",
            "model.name=gcn3d",
            "data.n_input=1024",
            "augment.translation=(0.1, 0.1, 0.0)",
            "max_steps=None",
        ],
    )
    assert config.batch_size == 32 and config.model.name == "gcn3d"
    assert config.data.n_input == 1024 and config.augment.translation == (0.1, 0.1, 0.0)
    paper = load_config(ROOT / "configs" / "paper.py")
    assert (
        paper.data.num_scans,
        paper.data.n_input,
        paper.model.k,
        paper.batch_size,
        paper.epochs,
        paper.model.num_layers,
    ) == (7000, 12_000, 16, 16, 100, 2)
    with pytest.raises(ValueError, match="unknown config field"):
        load_config(TEST_CONFIG, ["batch_sise=3"])
    with pytest.raises(ValueError, match="key=value"):
        load_config(TEST_CONFIG, ["batch_size"])
    with pytest.raises(ValueError, match="model name"):
        load_config(TEST_CONFIG, ["model.name=resnet"])


def test_train_writes_metrics_and_checkpoints(trained, data_dir):
    config, workdir, result = trained
    rows = _metrics(workdir)
    assert [r["epoch"] for r in rows] == [0, 1]
    steps_per_epoch = len(load_split(data_dir, "train")["label"]) // config.batch_size
    assert rows[-1]["step"] == 2 * steps_per_epoch == result["step"]
    assert 0.0 <= result["val_accuracy"] <= 1.0 and np.isfinite(result["train_loss"])
    for row in rows:  # where each epoch went
        assert (
            row["data_seconds"] + row["step_seconds"] + row["val_seconds"] <= row["epoch_seconds"]
            and min(row[k] for k in TIMINGS) > 0
        )
    for kind in ("latest", "best"):
        assert any((workdir / "checkpoints" / kind).iterdir())
    assert list((workdir / "tensorboard").iterdir())


def test_resume_after_kill_reproduces_metrics(trained, tmp_path):
    config, workdir, _ = trained
    resumed = tmp_path / "resumed"
    # "Killed" 2 steps into the second epoch (6 steps each): only epoch 0 was checkpointed.
    train_and_evaluate(dataclasses.replace(config, max_steps=8), resumed, progress=False)
    assert [r["epoch"] for r in _metrics(resumed)] == [0]
    train_and_evaluate(config, resumed, progress=False)
    assert _without_timing(_metrics(resumed)) == _without_timing(_metrics(workdir))
    a, b = load_predictor(workdir), load_predictor(resumed)
    for x, y in zip(jax.tree.leaves(a.params), jax.tree.leaves(b.params), strict=True):
        np.testing.assert_array_equal(x, y)


def test_incompatible_workdir_refused(trained):
    config, workdir, _ = trained
    other = dataclasses.replace(config, learning_rate=0.5)
    with pytest.raises(ValueError, match="different configuration") as refused:
        train_and_evaluate(other, workdir, progress=False)
    assert "(differing: learning_rate)" in str(refused.value)


def test_a_failed_first_run_leaves_no_config_behind(tmp_path):
    # A bad source path: refused before anything is written, so that the corrected command
    # is not then refused as "a different configuration".
    bad = TrainConfig(
        data=DataConfig(source=SourceConfig(kind="directory", path=str(tmp_path / "nowhere")))
    )
    with pytest.raises(ValueError, match="does not exist"):
        train_and_evaluate(bad, tmp_path / "run", progress=False)
    assert not (tmp_path / "run" / "config.json").exists()
    assert not (tmp_path / "run" / "data" / "build.json").exists()


def test_evaluate_and_predictor(trained, data_dir, tmp_path):
    _, workdir, _ = trained
    predictor = load_predictor(workdir)
    test = load_split(data_dir, "test")
    first = (test["points"][:3], test["valid"][:3], test["grid"][:3])
    probs = np.asarray(predictor.predict(*first))
    assert probs.shape == (3, 4)
    np.testing.assert_allclose(probs.sum(axis=1), 1.0, rtol=1e-5)
    report = evaluate_predictor(predictor, data_dir, tmp_path, latency_samples=3)
    counts = np.array(report["confusion_matrix"]["counts"])
    assert counts.sum() == report["examples"] == len(test["label"])
    assert report["accuracy"] == pytest.approx(np.trace(counts) / counts.sum())
    assert set(report["per_class"]) == {
        "normal",
        "channel_failure",
        "global_occlusion",
        "partial_occlusion",
    }
    assert report["latency"]["p95_ms"] >= report["latency"]["mean_ms"] * 0.5 > 0
    assert (tmp_path / "confusion.png").stat().st_size > 1000
    assert json.loads((tmp_path / "report.json").read_text())["accuracy"] == report["accuracy"]
    # The run folder means its best checkpoint; the latest one loads as well.
    best = load_predictor(workdir / "checkpoints" / "best").predict(*first)
    np.testing.assert_allclose(best, probs, rtol=1e-5, atol=1e-6)
    latest = np.asarray(load_predictor(workdir / "checkpoints" / "latest").predict(*first))
    assert latest.shape == (3, 4) and np.all(np.isfinite(latest))


def test_two_devices_same_loss_as_one(data_dir):
    assert jax.device_count() == 2
    config = load_config(TEST_CONFIG)
    train = load_split(data_dir, "train")
    batch = {
        "points": train["points"][:4],
        "valid": train["valid"][:4],
        "grid": train["grid"][:4],
        "label": train["label"][:4].astype(np.int32),
    }
    tx = optax.adam(config.learning_rate)
    results = []
    for devices in (jax.devices()[:1], jax.devices()[:2]):
        mesh = Mesh(np.array(devices), ("data",))
        shard, rep = NamedSharding(mesh, P("data")), NamedSharding(mesh, P())
        graphdef, state, _ = init_state(config, tx)
        step = make_train_step(graphdef, tx, config, mesh)  # the loop's own factory
        state = jax.device_put(state, rep)
        for _ in range(2):
            state, measured = step(state, jax.device_put(batch, shard), jax.random.key(0))
        results.append((float(measured["loss"]), jax.device_get(state.params)))
    assert results[0][0] == pytest.approx(results[1][0], rel=1e-5)
    for x, y in zip(jax.tree.leaves(results[0][1]), jax.tree.leaves(results[1][1]), strict=True):
        np.testing.assert_allclose(x, y, rtol=1e-4, atol=5e-5)  # reduction order


def test_batch_must_divide_devices(data_dir, tmp_path):
    config = load_config(TEST_CONFIG, [f"data_dir={data_dir}", "batch_size=3"])
    with pytest.raises(ValueError, match="divisible"):
        train_and_evaluate(config, tmp_path / "odd", progress=False)
    assert isinstance(config, TrainConfig)


def test_table1_grid_tiny(data_dir, tmp_path, monkeypatch):
    from jaxfault import table1
    from jaxfault.io import write_points
    from jaxfault.sim import HDL32E_20HZ, simulate_scan

    realdata = tmp_path / "real"  # two sweeps standing in for ../shared/realdata
    realdata.mkdir()
    write_points(realdata / "a.npz", simulate_scan(1, "urban", sensor=HDL32E_20HZ))
    write_points(realdata / "b.pcd", simulate_scan(2, "rural"))
    config = load_config(TEST_CONFIG, ["epochs=1"])
    rows = (
        table1.Row("gcn3d", "distance"),
        table1.Row("hybrid", "distance", options=False),
        table1.Row("grid", "distance"),
    )
    grid = tmp_path / "grid"
    # The grid builds its dataset unless it finds it built: the rows sample by distance, as
    # the test config does, so they share data_dir.
    shutil.copytree(data_dir, table1.dataset_dir(grid, config, "distance"))
    results = table1.run_table1(config, grid, rows, realdata=realdata, real_draws=1, progress=False)
    assert [(r["model"], r["sampling"], r["options"]) for r in results] == [
        ("gcn3d", "distance", True),
        ("hybrid", "distance", False),
        ("grid", "distance", True),
    ]
    assert load_predictor(grid / "grid-distance").uses_grid
    hybrid = load_predictor(grid / "hybrid-distance-paper-layers").config.model
    assert not (hybrid.occupancy or hybrid.point_features or hybrid.gcn_norm)
    assert hybrid.pool == "max"
    assert load_predictor(grid / "gcn3d-distance").uses_grid  # the base's occupancy branch
    first = results[0]
    assert set(first["recall"]) == set(CLASSES) and np.sum(first["confusion"]) > 0
    assert first["train_minutes"] > 0 and first["latency_ms"] > 0
    assert first["real"]["sweeps"] == 2 and 0 <= first["real"]["accuracy"] <= 1
    text = (grid / "table1.md").read_text()
    assert "| gcn3d | distance |" in text and "94.45 %" in text
    assert "| hybrid, paper layers | distance |" in text
    assert (grid / "confusion.png").stat().st_size > 0
    # A finished row is not run again: the grid resumes past it.
    monkeypatch.setattr(
        "jaxfault.training.train_and_evaluate", lambda *a, **k: pytest.fail("reran")
    )
    again = table1.run_table1(config, grid, rows, realdata=realdata, progress=False)
    assert again == results
    assert "—" in table1.table1_markdown(
        [{"model": "hybrid", "sampling": "fps", "accuracy": 0.5, "params": 10}]
    )
    assert table1.parse_rows("cnn:fps, hybrid:distance:paper, cnn:fps:grid, grid:distance") == (
        table1.Row("cnn", "fps"),
        table1.Row("hybrid", "distance", options=False),
        table1.Row("cnn", "fps", grid=True),
        table1.Row("grid", "distance"),
    )
    assert table1.parse_rows("equal") == table1.EQUAL_ROWS
    for bad in ("cnn", "cnn:fps:grid:nogrid", "cnn:fps:wide", "grid:distance:nogrid"):
        with pytest.raises(ValueError, match="model:sampling|reads the grid"):
            table1.parse_rows(bad)
    # Equal inputs: every row of the table reads the grid; the paper's rows read none.
    base = config.model
    assert all(row.model_config(base).occupancy for row in table1.EQUAL_ROWS)
    setting = {row.key: row.model_config(base) for row in table1.SETTING_ROWS}
    assert (
        not setting["cnn-fps"].occupancy and not setting["hybrid-distance-paper-layers"].occupancy
    )
    assert setting["hybrid-distance-paper-layers-grid"].occupancy
    assert not table1.Row("cnn", "fps").model_config(base).occupancy  # as measured before


def _benchmark(name):
    import importlib.util

    spec = importlib.util.spec_from_file_location(name, ROOT / "benchmarks" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_sampling_statistics_of_a_ring():
    sampling = _benchmark("sampling")
    azimuth = (np.arange(128) + 0.5) / 128 * 2 * np.pi - np.pi  # two points per sector
    ring = np.stack([10 * np.cos(azimuth), 10 * np.sin(azimuth), np.zeros(128)], axis=1)
    points = np.concatenate([ring, np.full((32, 3), 40.0)])[None]
    valid = np.arange(160)[None] < 128  # the far padding is not a sampled point
    stats = dict(zip(sampling.FEATURES, sampling.statistics(points, valid)[0], strict=True))
    assert stats["range p10"] == pytest.approx(10) and stats["range max"] == pytest.approx(10)
    assert stats["height std"] == pytest.approx(0, abs=1e-6)
    assert stats["azimuth sectors"] == 1.0 and stats["elevation bands"] == 1 / 16
    half = sampling.statistics(points[:, :64], valid[:, :64])[0]
    assert half[sampling.FEATURES.index("azimuth sectors")] == 0.5
    assert not sampling.statistics(points, np.zeros_like(valid)).any()  # nothing kept


def test_sampling_benchmark_scores_a_built_dataset(data_dir):
    result = _benchmark("sampling").score(data_dir, seed=0)
    assert result["test_examples"] == len(load_split(data_dir, "test")["label"])
    assert 0 <= result["accuracy"] <= 1 and set(result["recall"]) == set(CLASSES)
    assert set(result["medians"]) == set(CLASSES)


def test_diagnose_neighbourhoods_of_a_line():
    from jaxfault.models import ModelConfig

    diagnose = _benchmark("diagnose")
    line = np.zeros((1, 80, 3), np.float32)
    line[0, :64, 0] = np.arange(64)  # 64 points 1 m apart, then 16 padded
    valid = np.arange(80)[None] < 64
    c = ModelConfig(
        k=4, sa_npoints=(16, 4), sa_radii=(0.5, 100.0), sa_nsamples=(8, 8),
        next_radii=(0.5, 1000.0, 1000.0, 1000.0),
    )  # fmt: skip
    figures = diagnose.neighbourhood_figures(line, valid, c)
    assert figures["points"] == 64 and figures["spacing m"] == pytest.approx(1.0)
    assert figures["mean distance to the 4 nearest m"] == pytest.approx(1.5)  # (1 + 1 + 2 + 2) / 4
    # Radii under the spacing: every group is its centroid alone.
    assert figures["PointNet++ SA1 r=0.5 m: share alone"] == 1.0
    assert figures["PointNeXt stage 1 r=0.5 m: median others"] == 0.0
    # Radii over the cloud: every other candidate inside, up to the group size.
    assert figures["PointNet++ SA2 r=100 m: median others"] == 7.0  # 16 candidates, groups of 8
    assert figures["PointNet++ SA2 r=100 m: share alone"] == 0.0
    assert figures["PointNeXt stage 2 r=1000 m: median others"] == 19.0  # 80 // 4 candidates


def test_diagnose_accuracy_leaves_the_running_statistics(data_dir):
    from flax import nnx

    from jaxfault.models import ModelConfig, create_model, make_predict, split_model
    from jaxfault.predict import Predictor

    diagnose = _benchmark("diagnose")
    config = dataclasses.replace(
        load_config(TEST_CONFIG),
        model=ModelConfig(
            name="pointnext", next_width=8, next_channels=(8, 8, 8, 8), next_head=(8,)
        ),
    )
    graphdef, params, rest = split_model(create_model(config.model, rngs=nnx.Rngs(0)))
    assert jax.tree.leaves(rest)  # batch statistics to leave alone
    predictor = Predictor(config, params, rest, {}, graphdef, make_predict(graphdef))
    test = load_split(data_dir, "test")
    idx = np.arange(len(test["label"]))
    logits = predictor.predict(test["points"], test["valid"])
    expected = float(np.mean(np.argmax(np.asarray(logits), -1) == test["label"]))
    before = jax.tree.map(np.array, rest)
    assert diagnose.accuracy(predictor, test, idx, batch=3) == expected  # a ragged last batch
    for augmented in (None, config.augment):
        got = diagnose.accuracy(predictor, test, idx, augmented=augmented, train_mode=True)
        assert 0.0 <= got <= 1.0
    jax.tree.map(np.testing.assert_array_equal, before, jax.tree.map(np.array, predictor.rest))
    assert diagnose.accuracy(predictor, test, idx) == expected


def test_diagnose_row_reads_the_curve(trained):
    _, workdir, _ = trained
    figures = _benchmark("diagnose").diagnose_row(workdir, 4, {})
    epochs = [e for e in _metrics(workdir) if "train_loss" in e]
    assert figures["loss first"] == epochs[0]["train_loss"]
    assert figures["val accuracy"] == epochs[-1]["val_accuracy"]
    assert all(0.0 <= v <= 1.0 for k, v in figures.items() if "loss" not in k)
    assert {"test x0.5", "test x2", "eval-mode test, jitter 0.01 m only"} <= set(figures)


def test_shipped_model_loads_and_predicts():
    from flax import nnx

    from jaxfault.models import create_model, param_count
    from jaxfault.sim import simulate_scan

    predictor = load_predictor(ROOT / "pretrained" / "default")
    config = load_config(str(ROOT / "configs" / "default.py"))
    assert predictor.config == config  # configs/default.py builds the shipped model
    fresh = nnx.eval_shape(lambda: create_model(config.model, rngs=nnx.Rngs(0)))
    assert predictor.config.model.name == "hybrid" and predictor.uses_grid
    assert predictor.meta["params"] == param_count(fresh) == 34_852
    probs = predictor.predict_cloud(simulate_scan(123, "urban"))
    assert probs.shape == (4,) and abs(float(probs.sum()) - 1) < 1e-5


def test_cosine_schedule_warms_up_and_decays():
    from jaxfault.training import make_optimizer

    config = dataclasses.replace(
        load_config("configs/test.py"), learning_rate=1e-2, lr_schedule="cosine",
        warmup_epochs=1.0, epochs=4,
    )  # fmt: skip
    tx = make_optimizer(config, steps_per_epoch=10)
    params = {"w": np.zeros((), np.float32)}
    state = tx.init(params)
    steps = []
    for _ in range(40):  # Adam's first steps move by about the learning rate
        updates, state = tx.update({"w": np.ones((), np.float32)}, state, params)
        steps.append(-float(updates["w"]))
    assert steps[0] == pytest.approx(1e-3, rel=0.05)  # warm-up starts at 10 %
    assert max(steps) == pytest.approx(1e-2, rel=0.05) and int(np.argmax(steps)) in (9, 10, 11)
    assert steps[-1] < 0.05 * 1e-2
    constant = make_optimizer(load_config("configs/test.py"), 10)
    assert isinstance(constant, optax.GradientTransformation)
    with pytest.raises(ValueError, match="lr_schedule"):
        make_optimizer(dataclasses.replace(config, lr_schedule="step"), 10)


def _entry_point(name):
    import importlib.util

    spec = importlib.util.spec_from_file_location(name, ROOT / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_cli_user_errors_are_one_line_and_exit_2(tmp_path, capsys):
    evaluate, train = _entry_point("evaluate"), _entry_point("train")
    (tmp_path / "empty").mkdir()
    shipped = str(ROOT / "pretrained/default")
    run = str(tmp_path / "run")

    cases = [
        (evaluate.main, ["--checkpoint", str(tmp_path / "nonexistent")], "does not exist"),
        (train.main, ["--config", str(ROOT / "configs/nope.py"), "--workdir", "x"], "not found"),
        (
            train.main,
            ["--config", str(TEST_CONFIG), "--workdir", str(tmp_path), "--config.batchsize=3"],
            "unknown config field 'batchsize'",
        ),
        (
            train.main,
            ["--config", str(ROOT / "README.md"), "--workdir", run],
            "is not a Python file",
        ),
        # Checked before the dataset build, not after it.
        (
            train.main,
            ["--config", str(TEST_CONFIG), "--workdir", run, "--init", str(tmp_path / "nope")],
            "--init: no model at",
        ),
        # A --data folder must hold a dataset or sweeps: nothing is built in a wrong one.
        (
            evaluate.main,
            ["--checkpoint", shipped, "--data", str(tmp_path / "missing")],
            "no such folder",
        ),
        (
            evaluate.main,
            ["--checkpoint", shipped, "--data", str(tmp_path / "empty")],
            "holds neither a dataset",
        ),
    ]
    for main, argv, message in cases:
        assert main(argv) == 2
        err = capsys.readouterr().err
        assert message in err and "Traceback" not in err
    assert not (tmp_path / "run").exists() and not (tmp_path / "missing").exists()
    assert not any((tmp_path / "empty").iterdir())


@pytest.mark.parametrize(
    "script, args, message",
    [
        (
            "train.py",
            ["--config", str(TEST_CONFIG), "--workdir", "{tmp}", "--no-progress"],
            "INFO jaxfault.training: building the dataset in {tmp}/data",
        ),
        (
            "evaluate.py",
            ["--checkpoint", str(ROOT / "pretrained/default"), "--data", "{tmp}/data"],
            "INFO jaxfault.data: building the evaluation data in {tmp}/data",
        ),
    ],
)
def test_entry_points_log_info(tmp_path, script, args, message):
    # orbax gives the root logger a handler at import; the INFO lines must appear all the same.
    # A build record of another config stops each command right after its first INFO line.
    (tmp_path / "data").mkdir()
    (tmp_path / "data" / "build.json").write_text("{}")
    argv = [a.format(tmp=tmp_path) for a in args]
    done = subprocess.run(
        [sys.executable, str(ROOT / script), *argv],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=tmp_path,
    )
    assert done.returncode == 2, done.stderr
    assert message.format(tmp=tmp_path) in done.stderr
    assert "different configuration" in done.stderr
    assert "INFO absl" not in done.stderr  # other libraries' INFO stays out


_HELP = """
import runpy, sys
kind, target, *args = sys.argv[1:]
sys.argv = [target, *args]
try:
    (runpy.run_path if kind == "path" else runpy.run_module)(target, run_name="__main__")
except SystemExit as exc:
    assert exc.code in (0, None), exc.code
print("slow imports:", sorted(m for m in ("jax", "sklearn", "scipy.signal") if m in sys.modules))
"""


@pytest.mark.parametrize(
    "kind, target, args",
    [
        ("path", str(ROOT / "train.py"), ["--help"]),
        ("path", str(ROOT / "evaluate.py"), ["--help"]),
        ("module", "jaxfault.data", ["build", "--help"]),
        ("module", "jaxfault.check", ["--help"]),
    ],
)
def test_help_imports_no_jax(kind, target, args):
    # --help must answer at once: JAX, scikit-learn and scipy.signal take seconds to import.
    done = subprocess.run(
        [sys.executable, "-c", _HELP, kind, target, *args],
        capture_output=True,
        text=True,
        timeout=60,
        check=True,
    )
    assert "usage:" in done.stdout
    assert done.stdout.splitlines()[-1] == "slow imports: []"


def test_fine_tune_starts_from_the_checkpoint_weights(trained, tmp_path):
    from jaxfault.checkpoint import restore_weights
    from jaxfault.training import init_weights

    config, workdir, _ = trained
    _, params, rest, _ = restore_weights(workdir / "checkpoints" / "best", config.model)
    tuned_config = dataclasses.replace(config, init=str(workdir), epochs=1)
    got, got_rest = init_weights(workdir, tuned_config)
    for a, b in zip(jax.tree.leaves((params, rest)), jax.tree.leaves((got, got_rest)), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    result = train_and_evaluate(tuned_config, tmp_path / "tuned", progress=False)
    # Fresh optimiser state and step counter: one epoch from step 0, in its own workdir.
    assert result["epoch"] == 0 and result["step"] == _metrics(workdir)[0]["step"]
    other = dataclasses.replace(tuned_config, model=dataclasses.replace(config.model, k=4))
    with pytest.raises(ValueError, match="model config differs"):
        init_weights(workdir, other)


def test_evaluate_a_folder_of_own_sweeps(trained, tmp_path, capsys):
    from jaxfault.io import write_points
    from jaxfault.sim import simulate_scan

    _, workdir, _ = trained
    scans = tmp_path / "scans"
    scans.mkdir()
    for i in range(8):
        write_points(scans / f"{i:03d}.npz", simulate_scan(100 + i, "campus"))
    evaluate = _entry_point("evaluate")
    out = tmp_path / "eval"
    assert (
        evaluate.main(["--checkpoint", str(workdir), "--data", str(scans), "--out", str(out)]) == 0
    )
    report = json.loads((out / "report.json").read_text())
    manifest = json.loads((out / "data" / "manifest.json").read_text())
    assert manifest["config"]["source"] == {**manifest["config"]["source"], "kind": "directory"}
    assert sum(manifest["counts"]["test"].values()) == report["examples"] > 0
    # Eight sweeps make a test split far too small to quote: said, with the interval.
    low, high = report["accuracy_interval"]
    assert low <= report["accuracy"] <= high and high - low > 0.2
    assert f"holds only {report['examples']} examples" in capsys.readouterr().err


def test_two_evaluations_get_folders_of_their_own(capsys):
    evaluate = _entry_point("evaluate")
    run, model = Path("runs/default"), Path("pretrained/default")
    assert evaluate.default_out(run, None, workdir=True) == run
    outs = [
        evaluate.default_out(run, "out/scans", workdir=True),
        evaluate.default_out(model, None, workdir=False),
        evaluate.default_out(model, "out/scans", workdir=False),
        evaluate.default_out(model, "runs/default/data", workdir=False),
    ]
    assert len(set(outs)) == len(outs) and all(out.parts[0] == "eval" for out in outs)
    # --help offers no overrides, and one given is refused by name.
    with pytest.raises(SystemExit):
        evaluate.main(["--help"])
    assert "--config." not in capsys.readouterr().out
    with pytest.raises(SystemExit) as refused:
        evaluate.main(["--checkpoint", str(model), "--config.batch_size=4"])
    assert refused.value.code == 2 and "no --config overrides" in capsys.readouterr().err


def test_plots_leave_the_matplotlib_backend_alone(tmp_path):
    # A library function must not pick (or switch) the caller's backend: no pyplot at all.
    code = """
import sys
import numpy as np
from jaxfault.evaluation import plot_confusion
from jaxfault.table1 import plot_confusions
matrix = np.arange(16).reshape(4, 4)
plot_confusion(matrix, sys.argv[1] + "/one.png", "one")
row = {"model": "hybrid", "sampling": "fps", "accuracy": 0.5, "confusion": matrix.tolist()}
plot_confusions([row, row], sys.argv[1] + "/rows.png")
assert "matplotlib.pyplot" not in sys.modules
"""
    subprocess.run([sys.executable, "-c", code, str(tmp_path)], check=True, timeout=120)
    for name in ("one.png", "rows.png"):
        assert (tmp_path / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_table1_has_its_own_command(tmp_path, capsys):
    from jaxfault import table1

    evaluate = _entry_point("evaluate")
    argv = ["--config", str(ROOT / "configs" / "test.py"), "--workdir", str(tmp_path)]
    assert table1.main([*argv, "--rows", "cnn"]) == 2
    assert "model:sampling" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        evaluate.main(["--table1", "--config", "configs/test.py", "--workdir", str(tmp_path)])
    assert "python -m jaxfault.table1" in capsys.readouterr().err
