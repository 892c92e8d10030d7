"""Config files and saved configs: how a config file is loaded and overridden, and the JSON
round trip of ``config.json``, for any config dataclass of :mod:`jaxfault.config`:

* :func:`load_config` runs ``get_config()`` of a config file, then applies dotted overrides
  (``model.name=gcn3d``); each value is parsed against the field's type hint
  (:func:`parse_value`: literals with :func:`ast.literal_eval`, strings as they are).
* :func:`to_json` / :func:`from_json` are the JSON round trip of ``config.json``, driven by the
  dataclasses' type hints: nested sections rebuild as their dataclass, lists as tuples.

The names are also those of :mod:`jaxfault.config`, which re-exports them.
"""

from __future__ import annotations

import ast
import dataclasses
import importlib.util
import json
import os
import textwrap
import types
import typing
from pathlib import Path

__all__ = [
    "apply_overrides",
    "differing_fields",
    "differing_text",
    "from_json",
    "load_config",
    "overrides_help",
    "parse_value",
    "to_json",
]


# --- JSON round trip ----------------------------------------------------------------------


def to_json(config) -> dict:
    """A config dataclass as plain JSON types (tuples become lists)."""
    return json.loads(json.dumps(dataclasses.asdict(config)))


def from_json(cls, data: dict):
    """Rebuilds dataclass `cls` from :func:`to_json`'s dict: sections by their type hints,
    sequences as tuples. Fields missing from `data` keep their defaults (configs saved before
    the field existed); unknown keys are an error."""
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - names)
    if unknown:
        raise ValueError(f"{cls.__name__} has no field(s) {unknown}")
    kwargs = {}
    for name, value in data.items():
        hint = hints[name]
        if dataclasses.is_dataclass(hint) and isinstance(value, dict):
            kwargs[name] = from_json(hint, value)
        else:
            kwargs[name] = _tuples(value)
    return cls(**kwargs)


def differing_fields(found: dict, wanted: dict, prefix: str = "") -> list[str]:
    """The dotted names of the fields where two :func:`to_json` dicts differ."""
    names = []
    for key in sorted(set(found) | set(wanted)):
        a, b = found.get(key), wanted.get(key)
        if isinstance(a, dict) and isinstance(b, dict):
            names.extend(differing_fields(a, b, f"{prefix}{key}."))
        elif a != b:
            names.append(f"{prefix}{key}")
    return names


def differing_text(found: dict, wanted: dict, shown: int = 6) -> str:
    """The first `shown` of :func:`differing_fields`, and how many more; "" where equal."""
    fields = differing_fields(found, wanted)
    more = f" and {len(fields) - shown} more" if len(fields) > shown else ""
    return ", ".join(fields[:shown]) + more


def _tuples(value):
    if isinstance(value, list):
        return tuple(_tuples(v) for v in value)
    return value


# --- config files and overrides -----------------------------------------------------------


def load_config(path: str | os.PathLike, overrides: list[str] = (), *, kind: type | None = None):
    """Runs ``get_config()`` of a config file, then applies ``key.sub=value`` overrides; all
    overrides of one section are applied together. With `kind`, the config must be one
    (:class:`jaxfault.config.TrainConfig` for training, :class:`jaxfault.config.VerifierConfig`
    for the stream).

    Raises:
      FileNotFoundError: no such config file (the message lists ``configs/``).
      ValueError: not a Python file, not valid Python, no ``get_config()`` or one that returns
        no config or one of another kind; a malformed override, an unknown field or a value of
        the wrong type.
    """
    path = Path(path)
    if not path.is_file():
        known = sorted(p.name for p in path.parent.glob("*.py")) if path.parent.is_dir() else []
        hint = f"; {path.parent} holds {', '.join(known)}" if known else ""
        raise FileNotFoundError(f"config file {path} not found{hint}")
    if path.suffix != ".py":
        raise ValueError(f"config file {path} is not a Python file (.py) with get_config()")
    spec = importlib.util.spec_from_file_location("jaxfault_config", path)
    module = importlib.util.module_from_spec(spec)
    try:
        spec.loader.exec_module(module)
    except SyntaxError as exc:
        raise ValueError(f"config file {path} is not valid Python: {exc}") from exc
    if not callable(getattr(module, "get_config", None)):
        raise ValueError(f"config file {path} defines no get_config()")
    config = module.get_config()
    if not dataclasses.is_dataclass(config) or isinstance(config, type):
        raise ValueError(
            f"get_config() of {path} returned a value of type {type(config).__name__}, not a "
            "config dataclass"
        )
    if kind is not None and not isinstance(config, kind):
        raise ValueError(
            f"config file {path} gives a {type(config).__name__}; a {kind.__name__} was expected "
            f"here"
        )
    return apply_overrides(config, overrides)


def apply_overrides(config, overrides: list[str] = ()):
    """`config` (any config dataclass) with ``key.sub=value`` overrides applied; all
    overrides of one section are applied together.

    Raises:
      ValueError: a malformed override, an unknown field or a value of the wrong type.
    """
    tree: dict = {}
    for item in overrides:
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise ValueError(f"override {item!r} is not of the form key=value")
        *sections, name = key.split(".")
        node = tree
        for section in sections:
            node = node.setdefault(section, {})
            if not isinstance(node, dict):
                raise ValueError(f"cannot set {key}: {section} is a value, not a section")
        node[name] = value
    return _override(config, tree, "")


def _override(obj, tree: dict, prefix: str):
    if not dataclasses.is_dataclass(obj):
        raise ValueError(f"cannot set {prefix.rstrip('.')}: not a config section")
    hints = typing.get_type_hints(type(obj))
    fields = {f.name for f in dataclasses.fields(obj)}
    changes = {}
    for name, value in tree.items():
        if name not in fields:
            raise ValueError(f"unknown config field '{prefix}{name}'; known: {sorted(fields)}")
        if isinstance(value, dict):
            changes[name] = _override(getattr(obj, name), value, f"{prefix}{name}.")
        else:
            changes[name] = parse_value(value, hints[name], f"{prefix}{name}")
    return dataclasses.replace(obj, **changes)


def parse_value(text: str, hint, name: str = "value"):
    """`text` parsed as the type `hint` says.

    ``str`` fields take the text as it is; ``bool`` takes true/false/1/0; numbers, tuples and
    ``None`` are Python literals (:func:`ast.literal_eval`), checked against the hint
    (``((-40, 40), (-40, 40), (-3, 3))`` for a box; an int where a float is asked is a float).

    Raises:
      ValueError: the text is not a value of that type, with the field's name.
    """
    options = _options(hint)
    if text in ("None", "none", "null") and type(None) in options:
        return None
    errors = []
    for option in options:
        if option is type(None):
            continue
        try:
            return _parse_as(text, option)
        except (ValueError, SyntaxError, TypeError) as exc:
            errors.append(str(exc))
    wanted = " or ".join(_name(o) for o in options)
    raise ValueError(f"{name} takes {wanted}, got {text!r}")


def _options(hint) -> tuple:
    if isinstance(hint, types.UnionType) or typing.get_origin(hint) is typing.Union:
        return typing.get_args(hint)
    return (hint,)


def _name(hint) -> str:
    return getattr(hint, "__name__", str(hint))


def _parse_as(text: str, hint):
    if hint is str:
        return text
    if hint is bool:
        if text.lower() in ("true", "1"):
            return True
        if text.lower() in ("false", "0"):
            return False
        raise ValueError("not a boolean")
    value = ast.literal_eval(text)
    return _check(value, hint)


def _check(value, hint):
    origin = typing.get_origin(hint) or hint
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise TypeError("not a number")
        return float(value)
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise TypeError("not an integer")
        return value
    if origin is tuple:
        if not isinstance(value, (tuple, list)):
            raise TypeError("not a tuple")
        args = typing.get_args(hint)
        if not args:  # bare tuple: nested literals as tuples
            return _tuples(list(value))
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_check(v, args[0]) for v in value)
        if len(args) != len(value):
            raise TypeError(f"needs {len(args)} items")
        return tuple(_check(v, a) for v, a in zip(value, args, strict=True))
    if hint is str:
        if not isinstance(value, str):
            raise TypeError("not a string")
        return value
    if hint is bool:
        if not isinstance(value, bool):
            raise TypeError("not a boolean")
        return value
    raise TypeError(f"cannot parse a {_name(hint)}")


def overrides_help(folder: str | os.PathLike) -> str:
    """Help text naming the config files of `folder` (with the first line of their
    docstrings) and explaining ``--config.FIELD=VALUE`` overrides."""
    lines = ["config files:"]
    for path in sorted(Path(folder).glob("*.py")):
        doc = ast.get_docstring(ast.parse(path.read_text())) or ""
        summary = " ".join(doc.split("\n\n")[0].split())  # the first paragraph, whole
        name = f"  {Path(folder).name}/{path.name}"
        lines += textwrap.wrap(
            summary, 88, initial_indent=f"{name:22s} ", subsequent_indent=" " * 23
        )
    lines += [
        "",
        "overrides: --config.FIELD=VALUE sets any field of the config, sections with dots",
        "  (--config.batch_size=32, --config.model.name=gcn3d, --config.data.n_input=2048,",
        "  --config.data.box='((-40,40),(-40,40),(-3,3))', --config.data.source.kind=directory",
        "  --config.data.source.path=DIR); values are parsed against the field's type and a",
        "  misspelt field is an error. Set JAXFAULT_DEBUG=1 for tracebacks instead of one-line",
        "  errors.",
    ]
    return "\n".join(lines)
