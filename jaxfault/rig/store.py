"""A rig's file: versioned JSON, written atomically, read with every field checked.

The document is ``{"format": "jaxfault-rig", "version": 1, ...}`` with the fields of
:class:`jaxfault.rig.Rig` (arrays as nested lists, NaN as null). A reader refuses another
format, a newer version, a field of the wrong type or shape and non-finite tables, each with one
line (:class:`jaxfault.rig.RigError`).
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

from jaxfault.rig import FORMAT, VERSION, Mount, Rig
from jaxfault.rig.errors import RigError
from jaxfault.rings import OFFSET_SECTORS, RingLayout
from jaxfault.sensors import CATALOGUE

__all__ = ["from_json", "load", "save", "to_json"]


def to_json(rig: Rig) -> dict:
    """`rig` as a JSON-ready dict."""
    layout = None
    if rig.layout is not None:
        lay = rig.layout
        layout = {
            "source": lay.source,
            "centres": _floats(lay.centres),
            "period": int(lay.period),
            "slot_ring": None if lay.slot_ring is None else [int(v) for v in lay.slot_ring],
            "sensor": lay.sensor,
            "rotation": None if lay.rotation is None else _floats(lay.rotation),
            "origin_z": None if lay.origin_z is None else float(lay.origin_z),
            "sector_offsets": None if lay.sector_offsets is None else _floats(lay.sector_offsets),
        }
    mount = rig.mount
    return {
        "format": FORMAT,
        "version": VERSION,
        "sensor": rig.sensor,
        "n_rings": rig.n_rings,
        "sectors": rig.sectors,
        "firings": rig.firings,
        "sweeps": rig.sweeps,
        "ring_field": rig.ring_field,
        "layout": layout,
        "mount": {
            "rotation": None if mount.rotation is None else _floats(mount.rotation),
            "tilt_deg": mount.tilt_deg,
            "upside_down": mount.upside_down,
            "height": mount.height,
        },
        "mask": [[int(v) for v in row] for row in rig.mask],
        "baseline": _floats(rig.baseline),
        "spread": _floats(rig.spread),
        "level": _floats(rig.level),
    }


def save(rig: Rig, path: str | os.PathLike) -> None:
    """Writes `rig` to `path` (a temporary file first: a half-written file never replaces a
    rig)."""
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(to_json(rig)))
    os.replace(tmp, path)


def from_json(doc) -> Rig:
    """The rig of :func:`to_json`'s dict.

    Raises:
      RigError: another format, a newer (or no) version, a corrupt field.
    """
    if not isinstance(doc, dict) or doc.get("format") != FORMAT:
        raise RigError("not a jaxfault rig file")
    version = doc.get("version")
    if isinstance(version, bool) or not isinstance(version, int) or version < 1:
        raise RigError(f"a corrupt rig file (version {version!r})")
    if version > VERSION:
        raise RigError(
            f"rig format version {version}, this jaxfault reads up to {VERSION}: upgrade"
        )
    try:
        rig = _parse(doc)
    except (KeyError, TypeError, ValueError, AttributeError) as exc:
        raise RigError(f"a corrupt rig file ({type(exc).__name__}: {exc})") from None
    return rig


def _parse(doc: dict) -> Rig:
    n, s = _positive(doc["n_rings"], "n_rings"), _positive(doc["sectors"], "sectors")
    sensor = doc["sensor"]
    if sensor is not None and (not isinstance(sensor, str) or sensor not in CATALOGUE):
        raise ValueError(f"unknown sensor {sensor!r}")
    lay, layout = doc["layout"], None
    if lay is not None:
        layout = RingLayout(
            source=str(lay["source"]),
            centres=_array(lay["centres"], (-1,), finite=False),
            period=int(lay["period"]),
            slot_ring=None if lay["slot_ring"] is None else np.asarray(lay["slot_ring"], np.int32),
            sensor=None if lay["sensor"] is None else str(lay["sensor"]),
            rotation=None if lay["rotation"] is None else _array(lay["rotation"], (3, 3)),
            origin_z=None if lay["origin_z"] is None else float(lay["origin_z"]),
            # Optional: rig files written before the layout kept its sector offsets lack it.
            sector_offsets=None
            if lay.get("sector_offsets") is None
            else _array(lay["sector_offsets"], (OFFSET_SECTORS,)),
        )
    m = doc["mount"]
    mount = Mount(
        None if m["rotation"] is None else _array(m["rotation"], (3, 3)),
        float(m["tilt_deg"]),
        bool(m["upside_down"]),
        None if m["height"] is None else float(m["height"]),
    )
    mask = np.asarray(doc["mask"])
    if mask.shape != (n, s) or not np.isin(mask, (0, 1)).all():
        raise ValueError(f"mask must be {n} x {s} of 0 and 1")
    return Rig(
        sensor=sensor,
        n_rings=n,
        sectors=s,
        firings=_positive(doc["firings"], "firings"),
        layout=layout,
        mount=mount,
        mask=mask.astype(bool),
        baseline=_array(doc["baseline"], (n, s), np.float32),
        spread=_array(doc["spread"], (n, s), np.float32),
        level=_array(doc["level"], (n,), np.float32),
        sweeps=_positive(doc["sweeps"], "sweeps"),
        ring_field=bool(doc["ring_field"]),
    )


def load(path: str | os.PathLike, *, sensor: str | None = None) -> Rig:
    """Reads a rig file; with `sensor`, RigError unless the rig is of that sensor."""
    try:
        doc = json.loads(Path(path).read_text())
    except OSError as exc:
        raise RigError(f"cannot read the rig {path}: {exc.strerror or exc}") from None
    except (UnicodeDecodeError, json.JSONDecodeError):
        raise RigError(f"{path}: a corrupt rig file (not JSON)") from None
    try:
        rig = from_json(doc)
    except RigError as exc:
        raise RigError(f"{path}: {exc}") from None
    if sensor is not None and rig.sensor is not None and sensor != rig.sensor:
        raise RigError(f"{path} is a rig of {rig.sensor}, not of {sensor}")
    return rig


def _positive(value, name: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise ValueError(f"{name} must be a positive integer, got {value!r}")
    return value


def _floats(values) -> list:
    """A float array as nested lists, NaN as None (JSON has no NaN)."""
    array = np.asarray(values, np.float64)
    if array.ndim == 1:
        return [None if np.isnan(v) else round(float(v), 6) for v in array]
    return [_floats(row) for row in array]


def _array(values, shape, dtype=np.float64, *, finite: bool = True) -> np.ndarray:
    """`values` (nested lists, None for NaN) as an array of `shape` (-1: any length); with
    `finite`, ValueError for a missing or non-finite entry."""
    array = np.asarray(
        np.vectorize(lambda v: np.nan if v is None else float(v), otypes=[np.float64])(
            np.asarray(values, dtype=object)
        ),
        dtype,
    )
    fits = array.ndim == len(shape) and all(
        w in (-1, a) for w, a in zip(shape, array.shape, strict=True)
    )
    if not fits:
        raise ValueError(f"an array of shape {array.shape} where {shape} was expected")
    if finite and not np.isfinite(array).all():
        raise ValueError("a table holds a missing or non-finite value")
    return array
