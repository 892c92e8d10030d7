"""Configs: overrides parsed against the fields' types, the JSON round trip, and inference
that does not import training."""

import dataclasses
import subprocess
import sys
from pathlib import Path

import pytest

from jaxfault.config import (
    DataConfig,
    FaultConfig,
    ModelConfig,
    SourceConfig,
    TrainConfig,
    VerifierConfig,
    from_json,
    load_config,
    parse_value,
    to_json,
)

ROOT = Path(__file__).resolve().parents[1]
DEFAULT = ROOT / "configs" / "default.py"


def test_values_are_parsed_against_the_field_type():
    config = load_config(
        DEFAULT,
        [
            "data.box=((-40,40),(-40,40),(-3,3))",
            "data_dir=3",
            "data.num_scans=None",
            "learning_rate=1",
            "model.gcn_norm=false",
            "data.source.families=('urban','campus')",
        ],
    )
    assert config.data.box == ((-40, 40), (-40, 40), (-3, 3))
    assert config.data_dir == "3"  # a str field keeps the text
    assert config.data.num_scans is None
    assert config.learning_rate == 1.0 and isinstance(config.learning_rate, float)
    assert config.model.gcn_norm is False
    assert config.data.source.families == ("urban", "campus")
    for bad, match in (
        ("batch_size=3.5", "batch_size takes int"),
        ("batch_size=abc", "batch_size takes int"),
        ("model.gcn_norm=maybe", "gcn_norm takes bool"),
        ("augment.translation=(0.1, 0.1)", "translation takes tuple"),
        ("data.split=0.5", "split takes tuple"),
    ):
        with pytest.raises(ValueError, match=match):
            load_config(DEFAULT, [bad])
    assert parse_value("(1, 2)", tuple[float, float]) == (1.0, 2.0)


def test_overrides_of_one_section_apply_together():
    config = load_config(
        DEFAULT, ["data.source.kind=directory", "data.source.path=/data/scans", "init=runs/x"]
    )
    assert config.data.source == dataclasses.replace(
        config.data.source, kind="directory", path="/data/scans"
    )
    assert config.init == "runs/x"


def test_missing_config_file_names_the_configs():
    with pytest.raises(FileNotFoundError, match="default.py"):
        load_config(ROOT / "configs" / "nonexistent.py")


def test_a_config_of_another_kind_is_one_line_naming_the_kind_expected(capsys):
    sys.path.insert(0, str(ROOT))
    try:
        from train import main as train_main
    finally:
        sys.path.remove(str(ROOT))
    assert train_main(["--config", str(ROOT / "configs" / "verifier.py"), "--workdir", "/x"]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "gives a VerifierConfig; a TrainConfig was expected" in err
    with pytest.raises(ValueError, match="gives a TrainConfig; a VerifierConfig"):
        load_config(DEFAULT, kind=VerifierConfig)
    assert isinstance(load_config(DEFAULT, kind=TrainConfig), TrainConfig)


def test_table1_config_is_the_main_job_at_7_epochs_with_a_half_width_cnn():
    table1, default = load_config(ROOT / "configs" / "table1.py"), load_config(DEFAULT)
    assert table1.epochs == 7 and table1.model.cnn_channels == (32, 64, 128, 192)
    model = dataclasses.replace(table1.model, cnn_channels=default.model.cnn_channels)
    assert dataclasses.replace(table1, epochs=default.epochs, model=model) == default


@pytest.mark.parametrize("name", ["default.py", "paper.py", "test.py", "table1.py"])
def test_json_round_trip(name):
    config = load_config(ROOT / "configs" / name)
    assert from_json(TrainConfig, to_json(config)) == config
    for cls in (DataConfig, ModelConfig, SourceConfig, FaultConfig):
        assert from_json(cls, to_json(cls())) == cls()
    with pytest.raises(ValueError, match="no field"):
        from_json(ModelConfig, {"nmae": "hybrid"})


def test_inference_imports_no_training_code():
    # flax.nnx itself imports optax (nnx.Optimizer), so optax cannot be checked here. The
    # sensor vocabulary comes from the catalogue (jaxfault.sensors), not the simulator.
    code = (
        "import sys, jaxfault.monitor, jaxfault.monitor.verifier, jaxfault.predict, jaxfault.rig\n"
        "bad = [m for m in ('sklearn', 'tqdm', 'jaxfault.training', 'jaxfault.sim',\n"
        "       'jaxfault.data', 'jaxfault.faults', 'jaxfault.sources') if m in sys.modules]\n"
        "print(bad)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]", out.stdout + out.stderr


def test_config_files_import_no_training_stack():
    code = (
        "import sys\n"
        "from jaxfault.config import load_config\n"
        "for name in ('default', 'paper', 'test', 'table1', 'table1_paper', 'verifier'):\n"
        "    load_config(f'configs/{name}.py')\n"
        "print([m for m in ('jaxfault.training', 'jaxfault.models', 'jaxfault.data', 'flax',\n"
        "       'optax', 'jax') if m in sys.modules])\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=ROOT
    )
    assert out.stdout.strip() == "[]", out.stdout + out.stderr


def test_readme_names_the_dependencies_pyproject_installs():
    import re
    import tomllib

    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    readme = " ".join((ROOT / "README.md").read_text().split())
    runtime = readme[readme.index("This installs the runtime dependencies (") :]
    runtime, test = runtime.split(" and the `test` extra (", 1)
    test = test.split(")", 1)[0]

    def names(requirements):
        return {re.split(r"[<>=\[ ]", r, maxsplit=1)[0] for r in requirements}

    for name in names(project["dependencies"]):
        assert name in runtime and name not in test, name
    for name in names(project["optional-dependencies"]["test"]):
        assert name in test, name
