"""What the monitor reports: one JSON line per verdict, and ``diagnostic_msgs/DiagnosticStatus``.

:func:`dumps` writes a verdict as strict JSON (NaN and infinite floats become null, by
:func:`finite_json`, which the audit's summary uses too);
:func:`to_diagnostic` as a ``DiagnosticStatus`` dict (string values, as ROS carries them),
with a latched fault's location in the keys Autoware's ``blockage_diag`` uses.
"""

from __future__ import annotations

import json
import math

import numpy as np

from jaxfault.config import VerifierConfig
from jaxfault.monitor.core import Verdict, describe_location

__all__ = ["describe_location", "dumps", "finite_json", "to_diagnostic"]


def to_diagnostic(verdict: Verdict, config: VerifierConfig = VerifierConfig()) -> dict:
    """The verdict as a ``diagnostic_msgs/DiagnosticStatus`` (values are strings). A latched
    lidar fault's location comes as ``fault.location`` (text), and as
    ``fault.blockage_range_deg`` (``start,end`` of each blocked azimuth range, as
    Autoware's ``blockage_diag`` reports it) and ``fault.dead_rings`` where known."""
    stamp = verdict.timestamp
    stamp = None if stamp is None or not math.isfinite(stamp) else f"{stamp:.6f}"  # to the µs
    values = {"frame": verdict.frame, "timestamp": stamp, "n_points": verdict.n_points}
    for stage, result in verdict.stages.items():
        values[f"{stage}.flag"] = result["flag"]
        values[f"{stage}.value"] = result["value"]
    values.update({f"p.{k}": v for k, v in (verdict.probabilities or {}).items()})
    values.update({f"counter.{k}": v for k, v in verdict.counters.items()})
    if verdict.faults:
        fault = verdict.faults[0]
        values["fault.kind"] = fault.kind
        values["fault.class"] = fault.fault_class
        if fault.location:
            values["fault.location"] = describe_location(fault.location)
            ranges = fault.location.get("azimuth_deg")
            if ranges:
                values["fault.blockage_range_deg"] = ";".join(f"{a:g},{b:g}" for a, b in ranges)
            if fault.location.get("rings"):
                values["fault.dead_rings"] = ",".join(map(str, fault.location["rings"]))
    if verdict.error:
        values["error"] = verdict.error
    return {
        "level": int(verdict.level),
        "name": config.name,
        "message": verdict.message,
        "hardware_id": config.hardware_id,
        "values": [{"key": k, "value": _str(v)} for k, v in values.items()],
    }


def _str(value) -> str:
    if isinstance(value, float):
        return f"{value:.6g}"
    return "" if value is None else str(value)


def dumps(verdict: Verdict, **extra) -> str:
    """One JSON line for a verdict and the `extra` fields: NaN and infinite floats become
    null (at any depth, numpy scalars included), so the line is strict JSON."""
    return json.dumps(finite_json({**verdict.to_dict(), **extra}), allow_nan=False)


def finite_json(value):
    """`value` with dicts, lists and tuples walked, numpy scalars and arrays made Python
    values, and non-finite floats replaced by None."""
    if isinstance(value, dict):
        return {k: finite_json(x) for k, x in value.items()}
    if isinstance(value, (list, tuple)):
        return [finite_json(x) for x in value]
    if isinstance(value, np.ndarray):
        return finite_json(value.tolist())
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value
