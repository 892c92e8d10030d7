"""The audit's tables: one row per frame, one row per concluded fault, as Arrow tables.

:data:`FRAME_SCHEMA` and :data:`EPISODE_SCHEMA` are the columns of ``frames.parquet`` and
``episodes.parquet`` (each after a first ``recording`` column, added when the recordings'
parts are put together). :func:`frame_row` turns one step of the detector loop
(:func:`jaxfault.monitor.run.steps`) into a frame row, :func:`error_row` is the last row of a
recording that could not be read (further), and :class:`EpisodeTracker` follows the concluded
faults of one recording from the flagged run that led to each to the frame it cleared;
:class:`WorstFrame` keeps its most suspect frame for the report.
"""

from __future__ import annotations

import json

import numpy as np
import pyarrow as pa

from jaxfault import CLASSES
from jaxfault.monitor.diagnostics import describe_location, finite_json

__all__ = [
    "EPISODE_SCHEMA",
    "FRAME_SCHEMA",
    "STAGE_NAMES",
    "EpisodeTracker",
    "WorstFrame",
    "episodes_table",
    "error_row",
    "frame_row",
    "frames_table",
    "to_json",
    "with_recording",
]

# The verifier's stages (jaxfault.monitor.stages.STAGES, whose module needs no JAX), in order.
STAGE_NAMES = ("point_count", "acquisition_time", "model_confidence", "occupancy")

_LOCATION = [
    ("fault_location", pa.string()),  # in words: "rings 3, 7; azimuth 120-160 deg"
    ("fault_location_kind", pa.string()),  # rings, sectors or whole_sweep
    ("fault_rings", pa.list_(pa.int32())),
    ("fault_azimuth_deg", pa.list_(pa.list_(pa.float64()))),  # [[start, end], ...] degrees
]

FRAME_SCHEMA = pa.schema(
    [
        ("frame", pa.int64()),  # position in the recording, from 0
        ("timestamp", pa.float64()),  # seconds; null when the frame's is not finite
        ("origin", pa.string()),  # file name, topic or packet range
        ("label", pa.string()),  # a simulated frame's true class, else null
        ("level", pa.string()),  # OK, WARN, ERROR
        ("stale", pa.bool_()),  # a STALE tick came before the frame (a gap in the stream)
        ("message", pa.string()),
        ("n_points", pa.int64()),  # points in range
        ("frame_error", pa.string()),  # why the frame is malformed, else null
        *[(f"p_{name}", pa.float64()) for name in CLASSES],  # null when the model did not run
        ("c_model", pa.float64()),  # 1 - p(normal); null when the model did not run
        *[(f"flag_{name}", pa.bool_()) for name in STAGE_NAMES],  # null: did not judge
        ("fault_kind", pa.string()),  # the latched fault: lidar_fault, acquisition_error
        ("fault_class", pa.string()),
        *_LOCATION,
        ("concluded", pa.bool_()),  # a fault was concluded at this frame
        ("cleared", pa.bool_()),  # the latched faults cleared at this frame
        ("ring_source", pa.string()),  # field, table, layout, recovered ...
        ("n_rings", pa.int32()),
        ("rig", pa.string()),  # given, learning, learnt; null without a model
        ("latency_ms", pa.float64()),  # the verifier's wall time on the frame, ms
        # A recording that could not be read (further): one last row with only this set.
        ("error", pa.string()),
    ]
)

EPISODE_SCHEMA = pa.schema(
    [
        ("kind", pa.string()),  # lidar_fault or acquisition_error
        ("class", pa.string()),  # null for an acquisition error or too few points
        *[(name.removeprefix("fault_"), kind) for name, kind in _LOCATION],
        ("start_frame", pa.int64()),  # the first flagged frame of the run that concluded it
        ("start_time", pa.float64()),  # seconds
        ("concluded_frame", pa.int64()),
        ("concluded_time", pa.float64()),
        ("end_frame", pa.int64()),  # the last frame it was latched
        ("end_time", pa.float64()),
        ("cleared", pa.bool_()),  # False: still latched when the recording ended
        ("frames", pa.int64()),  # end_frame - start_frame + 1
        ("peak_c_model", pa.float64()),  # over start..end; null when the model never ran
        ("message", pa.string()),
    ]
)


def _location_columns(location: dict | None, prefix: str) -> dict:
    if not location:
        return {f"{prefix}location": None, f"{prefix}location_kind": None,
                f"{prefix}rings": None, f"{prefix}azimuth_deg": None}  # fmt: skip
    return {
        f"{prefix}location": describe_location(location),
        f"{prefix}location_kind": location.get("kind"),
        f"{prefix}rings": [int(r) for r in location.get("rings") or ()],
        f"{prefix}azimuth_deg": _ranges(location),
    }


def _ranges(location: dict) -> list[list[float]]:
    return [[float(a), float(b)] for a, b in location.get("azimuth_deg") or ()]


def _finite(value):
    return finite_json(None if value is None else float(value))


def frame_row(step, verifier) -> dict:
    """A :data:`FRAME_SCHEMA` row of one step (:class:`jaxfault.monitor.run.Step`) of
    `verifier` (a :class:`jaxfault.monitor.Verifier`, as it stands after the step)."""
    verdict, frame = step.verdict, step.frame
    probabilities = verdict.probabilities or {}
    fault = verdict.faults[0] if verdict.faults else None
    model = verdict.stages.get("model_confidence", {})
    rings = verifier.last_rings if frame.xyz is not None else None
    rig = verifier.rig_status
    return {
        "frame": verdict.frame,
        "timestamp": _finite(verdict.timestamp),
        "origin": frame.origin,
        "label": frame.label,
        "level": verdict.level.name,
        "stale": step.stale is not None,
        "message": verdict.message,
        "n_points": verdict.n_points,
        "frame_error": verdict.error,
        **{f"p_{name}": _finite(probabilities.get(name)) for name in CLASSES},
        "c_model": _finite(model.get("value")) if verdict.probabilities else None,
        **{f"flag_{name}": verdict.stages.get(name, {}).get("flag") for name in STAGE_NAMES},
        "fault_kind": fault.kind if fault else None,
        "fault_class": fault.fault_class if fault else None,
        **_location_columns(fault.location if fault else None, "fault_"),
        "concluded": bool(verdict.new_faults),
        "cleared": bool(verdict.cleared),
        "ring_source": rings.source if rings is not None else None,
        "n_rings": int(rings.n_rings) if rings is not None else None,
        "rig": rig["source"] if rig else None,
        "latency_ms": step.latency_ms,
        "error": None,
    }


def error_row(error: str) -> dict:
    """The :data:`FRAME_SCHEMA` row that closes a recording that could not be read (further):
    no frame, only the error."""
    return {"error": error}


class EpisodeTracker:
    """The concluded faults of one recording, followed step by step (:meth:`add`) from the
    flagged run that led to each to the frame it cleared; :meth:`rows` closes those still
    latched at the end of the recording."""

    def __init__(self):
        self._times: list[float | None] = []
        self._c_model: list[float | None] = []
        self._open: list[dict] = []
        self._closed: list[dict] = []

    def add(self, row: dict, step) -> None:
        """Takes a step and its :func:`frame_row`."""
        verdict = step.verdict
        frame = verdict.frame
        self._times.append(row["timestamp"])
        self._c_model.append(row["c_model"])
        if verdict.cleared:
            for episode in self._open:
                self._close(episode, frame - 1, cleared=True)
            self._open = []
        for fault in verdict.new_faults:
            # The counter that concluded it counts the run of flagged frames behind it.
            counter = verdict.counters["lidar" if fault.kind == "lidar_fault" else "timer"]
            start = max(0, frame - max(int(counter), 1) + 1)
            self._open.append(
                {
                    "kind": fault.kind,
                    "class": fault.fault_class,
                    **_location_columns(fault.location, ""),
                    "start_frame": start,
                    "start_time": self._times[start],
                    "concluded_frame": frame,
                    "concluded_time": row["timestamp"],
                    "message": fault.message,
                }
            )

    def _close(self, episode: dict, end: int, *, cleared: bool) -> None:
        start = episode["start_frame"]
        end = max(end, episode["concluded_frame"])
        peaks = [c for c in self._c_model[start : end + 1] if c is not None]
        self._closed.append(
            {
                **episode,
                "end_frame": end,
                "end_time": self._times[end],
                "cleared": cleared,
                "frames": end - start + 1,
                "peak_c_model": max(peaks) if peaks else None,
            }
        )

    def rows(self) -> list[dict]:
        """The :data:`EPISODE_SCHEMA` rows, in the order the faults were concluded."""
        for episode in self._open:
            self._close(episode, len(self._times) - 1, cleared=False)
        self._open = []
        return sorted(self._closed, key=lambda e: (e["concluded_frame"], e["kind"]))


_LEVEL_RANK = {"OK": 0, "WARN": 1, "ERROR": 2}


class WorstFrame:
    """A recording's most suspect frame, followed step by step (:meth:`add`): the highest
    ``c_model``, else (the model did not run) the first of the highest level; its firing grid,
    and the static mask of the rig it was judged against, are kept for the report's picture."""

    def __init__(self):
        self._key = None
        self._row: dict | None = None
        self._cells = None
        self._rig = None

    def add(self, row: dict, cells, rig=None) -> None:
        """Takes a :func:`frame_row`, its sweep's cells (a :class:`jaxfault.grid.RingCells`,
        None when not measured) and the :class:`jaxfault.rig.Rig` it was judged against
        (given or learnt by then; None without one)."""
        c = row["c_model"]
        key = (-1.0 if c is None else c, _LEVEL_RANK.get(row["level"], 0))
        if self._key is None or key > self._key:
            self._key, self._row, self._cells, self._rig = key, row, cells, rig

    def summary(self) -> dict:
        """``worst_frame`` (None without frames), ``worst_location`` (the fault latched then:
        ``kind``, ``rings``, ``azimuth_deg``), ``worst_grid`` (rings x sectors share of
        firing slots returned, nested lists, on the rig's rings where there is a rig; None
        when the sweep's cells are unknown) and ``worst_mask`` (the rig's static mask on the
        same cells, 1 masked, nested lists; None without a rig)."""
        row = self._row
        if row is None:
            return {"worst_frame": None, "worst_location": None, "worst_grid": None,
                    "worst_mask": None}  # fmt: skip
        location = None
        if row["fault_location_kind"] is not None:
            location = {"kind": row["fault_location_kind"], "rings": row["fault_rings"],
                        "azimuth_deg": row["fault_azimuth_deg"]}  # fmt: skip
        grid = mask = None
        cells, rig = self._cells, self._rig
        if callable(getattr(cells, "occupancy", None)) and cells.n_rings:
            fits = rig is not None and rig.n_rings >= len(cells.counts)
            occupancy = cells.occupancy(rig.n_rings if fits else None)
            grid = [[round(float(v), 4) for v in ring] for ring in occupancy]
            if fits and np.shape(rig.mask) == occupancy.shape:
                mask = np.asarray(rig.mask, int).tolist()
        return {"worst_frame": row["frame"], "worst_location": location, "worst_grid": grid,
                "worst_mask": mask}  # fmt: skip


def frames_table(rows: list[dict]) -> pa.Table:
    """:data:`FRAME_SCHEMA` rows as a table."""
    return pa.Table.from_pylist(rows, schema=FRAME_SCHEMA)


def episodes_table(rows: list[dict]) -> pa.Table:
    """:data:`EPISODE_SCHEMA` rows as a table (columns in schema order, extra keys dropped)."""
    return pa.Table.from_pylist(
        [{name: row.get(name) for name in EPISODE_SCHEMA.names} for row in rows],
        schema=EPISODE_SCHEMA,
    )


def with_recording(table: pa.Table, recording: str) -> pa.Table:
    """`table` with a first ``recording`` column holding `recording` on every row."""
    column = pa.array([recording] * table.num_rows, pa.string())
    return table.add_column(0, pa.field("recording", pa.string()), column)


def to_json(value, indent: int | None = None) -> str:
    """Strict JSON of `value` (numpy values made Python ones, NaN and infinities null)."""
    return json.dumps(finite_json(value), allow_nan=False, indent=indent)
