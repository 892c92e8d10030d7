"""Every entry point handles an error the user can act on alike: one line, exit code 2, and
``JAXFAULT_DEBUG=1`` for the traceback (:func:`jaxfault.cli.entry_point`)."""

import importlib
import importlib.util
from pathlib import Path

import pytest

from jaxfault.cli import entry_point

ROOT = Path(__file__).resolve().parents[1]


def _main(name: str):
    if name.endswith(".py"):
        spec = importlib.util.spec_from_file_location(name[:-3], ROOT / name)
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
        return module.main
    return importlib.import_module(name).main


# Each command given a path that does not exist.
COMMANDS = {
    "train.py": ["--config", "{missing}.py", "--workdir", "{tmp}/run"],
    "evaluate.py": ["--checkpoint", "{missing}"],
    "jaxfault.table1": ["--config", "{missing}.py", "--workdir", "{tmp}/grid"],
    "jaxfault.data": ["build", "--out", "{tmp}/data", "--config", "{missing}.py"],
    "jaxfault.check": ["--model", "{missing}", "{tmp}/sweep.bin"],
    "jaxfault.rig.__main__": ["learn", "{missing}", "--out", "{tmp}/rig.json"],
    "jaxfault.export": ["--model", "{missing}", "--out", "{tmp}/exported"],
    "jaxfault.monitor.cli": ["--source", "directory", "--path", "{missing}", "--model", "none"],
}


@pytest.mark.parametrize("name", sorted(COMMANDS))
def test_an_entry_points_error_is_one_line_and_exit_code_2(name, tmp_path, capsys, monkeypatch):
    argv = [a.format(missing=tmp_path / "missing", tmp=tmp_path) for a in COMMANDS[name]]
    main = _main(name)
    monkeypatch.delenv("JAXFAULT_DEBUG", raising=False)
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith("error: ") and "missing" in err[-1], err
    assert not any("Traceback" in line for line in err)
    monkeypatch.setenv("JAXFAULT_DEBUG", "1")
    with pytest.raises((OSError, ValueError)):
        main(argv)


def test_the_wrapper_keeps_return_codes_and_names_an_interrupt(capsys, monkeypatch):
    monkeypatch.delenv("JAXFAULT_DEBUG", raising=False)
    assert entry_point(lambda: None)() == 0
    assert entry_point(lambda: 1)() == 1

    def interrupted():
        raise KeyboardInterrupt

    assert entry_point(interrupted)() == 130
    assert capsys.readouterr().err == "interrupted\n"

    def bug():
        raise TypeError("a bug of ours")

    with pytest.raises(TypeError):  # not the user's to fix: the traceback stands
        entry_point(bug)()
