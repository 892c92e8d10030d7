"""The audit's ``report.html``: what a person looks at after an audit.

:func:`write_report` writes one self-contained page from the audit's tables: its pictures are
inline PNGs (``data:`` URIs), its style is inline, and it has no script and no link out of the
page, so it opens offline, from a mail attachment or a copied folder. It holds:

* the run (the summary's own scalar fields) and an overview table, one row per recording;
* per recording, a section (``<section class="recording">``) with its timeline
  (``<figure class="timeline">``: ``c_model`` and the verifier's level of every frame, the
  concluded episodes shaded; :func:`jaxfault.plots.timeline_figure`), its episodes, and the
  firing grid of its worst frame (``<figure class="worst-grid">``:
  :func:`jaxfault.plots.sweep_figure`) where the summary holds one;
* a recording that could not be read: its section with the error where the timeline would be.

The tables are the audit's ``frames.parquet`` and ``episodes.parquet`` rows (columns in
:func:`write_report`); nothing here judges a frame, it only draws what the audit found.
"""

from __future__ import annotations

import base64
import html
import math
import os
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from jaxfault import C_THRESH

__all__ = ["write_report"]

_STYLE = """
body { font-family: system-ui, sans-serif; margin: 1.5em auto; max-width: 1150px;
       color: #212121; padding: 0 1em; }
h1 { margin-bottom: 0.2em; } h2 { margin-top: 1.8em; border-bottom: 1px solid #ddd; }
table { border-collapse: collapse; margin: 0.6em 0; font-size: 0.9em; }
th, td { border: 1px solid #ddd; padding: 0.25em 0.6em; text-align: left; }
th { background: #f5f5f5; }
td.number { text-align: right; font-variant-numeric: tabular-nums; }
figure { margin: 0.8em 0; } figure img { max-width: 100%; height: auto; }
figcaption { font-size: 0.85em; color: #555; }
.error { color: #b71c1c; font-weight: 600; }
.none { color: #555; font-style: italic; }
"""


def write_report(out_dir: Path, frames, episodes, summary: Mapping, *, dpi: int = 90) -> Path:
    """Writes ``out_dir/report.html`` (atomically: a temporary file first).

    Args:
      out_dir: the audit's output folder (created if missing).
      frames: a ``pyarrow.Table``, one row per frame, with at least the columns
        ``recording`` (str), ``frame`` (int), ``timestamp`` (float, seconds), ``level``
        (str: ``OK``, ``WARN``, ``ERROR``, ``STALE``), ``c_model`` (float, NaN where the model
        did not run), ``fault_class`` and ``fault_location`` (str or null) and ``error`` (str
        or null; a recording that could not be read has one row with it set). Other columns
        (the four probabilities, ``ring_source``, ``latency_ms``, stage flags) are not drawn.
      episodes: a ``pyarrow.Table`` of the concluded faults: ``recording``, ``start_frame``,
        ``end_frame``, ``start_time``, ``end_time`` (seconds), ``class``, ``location`` (str or
        null), ``peak_c_model``.
      summary: the audit's summary. Its scalar top-level fields are shown as the run;
        ``c_thresh`` (default :data:`jaxfault.C_THRESH`) is drawn on every timeline;
        ``summary["recordings"]``: a list of mappings, each named by its ``recording`` key
        (by position where none has one), that may hold ``worst_grid`` (rings x sectors
        occupancy in [0, 1], nested lists), ``worst_frame`` (int; default the frame of the
        highest ``c_model``), ``worst_mask`` (bool rings x sectors, a rig's static mask) and
        ``worst_location`` (the occupancy stage's location: ``rings``, ``azimuth_deg``,
        ``kind``) to mark on it.
      dpi: the pictures' resolution.

    Returns:
      The report's path.
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    recordings = _by_recording(frames)
    spans = _episodes_by_recording(episodes)
    extra = _summary_by_recording(summary, list(recordings))
    c_thresh = summary.get("c_thresh", C_THRESH)
    c_thresh = float(c_thresh) if _is_number(c_thresh) else C_THRESH
    sections = [
        _section(i, name, rows, spans.get(name, []), extra.get(name, {}), c_thresh, dpi)
        for i, (name, rows) in enumerate(recordings.items())
    ]
    body = [
        "<h1>jaxfault audit</h1>",
        f"<p>{_totals(recordings, spans)}</p>",
        _run_table(summary),
        _overview(recordings, spans),
        *sections,
    ]
    page = (
        '<!DOCTYPE html>\n<html lang="en">\n<head>\n<meta charset="utf-8">\n'
        "<title>jaxfault audit</title>\n"
        f"<style>{_STYLE}</style>\n</head>\n<body>\n" + "\n".join(body) + "\n</body>\n</html>\n"
    )
    path = out_dir / "report.html"
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(page, encoding="utf-8")
    os.replace(tmp, path)
    return path


# --- the tables -------------------------------------------------------------------------------


def _column(table, name: str, default=None) -> list:
    return table.column(name).to_pylist() if name in table.column_names else [default] * len(table)


def _by_recording(frames) -> dict[str, dict[str, list]]:
    """recording -> its rows as columns (lists), in the table's order of first appearance,
    each sorted by frame."""
    names = ("frame", "timestamp", "level", "c_model", "fault_class", "fault_location", "error")
    columns = {name: _column(frames, name) for name in names}
    out: dict[str, dict[str, list]] = {}
    for i, recording in enumerate(_column(frames, "recording")):
        rows = out.setdefault(str(recording), {name: [] for name in names})
        for name in names:
            rows[name].append(columns[name][i])
    for rows in out.values():
        order = sorted(range(len(rows["frame"])), key=lambda k: _sort_key(rows["frame"][k]))
        for name in names:
            rows[name] = [rows[name][k] for k in order]
    return out


def _sort_key(frame) -> float:
    return float(frame) if _is_number(frame) else -math.inf


def _episodes_by_recording(episodes) -> dict[str, list[dict]]:
    out: dict[str, list[dict]] = {}
    if episodes is None:
        return out
    for row in episodes.to_pylist():
        out.setdefault(str(row.get("recording")), []).append(row)
    return out


def _summary_by_recording(summary: Mapping, names: Sequence[str]) -> dict[str, Mapping]:
    items = [r for r in summary.get("recordings") or () if isinstance(r, Mapping)]
    if any("recording" in r for r in items):
        return {str(r["recording"]): r for r in items if "recording" in r}
    return dict(zip(names, items, strict=False))


def _is_number(value) -> bool:
    return isinstance(value, int | float | np.number) and not isinstance(value, bool)


def _finite(value) -> bool:
    return _is_number(value) and math.isfinite(float(value))


# --- one recording ----------------------------------------------------------------------------


def _frame_rows(rows: Mapping[str, list]) -> list[int]:
    """Indices of the rows that are frames (not a reader's error row)."""
    return [i for i, e in enumerate(rows["error"]) if e is None and _is_number(rows["frame"][i])]


def _section(i, name, rows, spans, extra, c_thresh, dpi) -> str:
    framed = _frame_rows(rows)
    errors = [e for e in rows["error"] if e is not None]
    parts = [
        f'<section class="recording" id="recording-{i}" data-recording="{_e(name)}">',
        f"<h2>{_e(name)}</h2>",
    ]
    for error in dict.fromkeys(errors):
        parts.append(f'<p class="error">could not be read: {_e(error)}</p>')
    if framed:
        parts.append(f"<p>{_recording_line(rows, framed, spans)}</p>")
        parts.append(_timeline(name, rows, framed, spans, c_thresh, dpi))
    else:
        parts.append(
            f'<figure class="timeline" data-recording="{_e(name)}">'
            '<p class="none">no frames were read, so there is no timeline</p></figure>'
        )
    parts.append(_episode_table(spans, _times(rows, framed)[1] if framed else None))
    if framed:
        parts.append(_worst_grid(name, rows, framed, extra, dpi))
    parts.append("</section>")
    return "\n".join(parts)


def _times(rows, framed) -> tuple[np.ndarray, float | None, str]:
    """Each frame's time from the recording's first (s), its start, and the axis label. A
    frame without a finite timestamp is placed by its frame number between its neighbours
    (the label says how many); with fewer than two timestamps, the axis is frame numbers."""
    stamps = np.asarray(
        [float(rows["timestamp"][i]) if _finite(rows["timestamp"][i]) else np.nan for i in framed]
    )
    numbers = np.asarray([rows["frame"][i] for i in framed], np.float64)
    known = np.isfinite(stamps)
    if known.sum() < 2:
        return numbers, None, "frame"
    label = "time from the recording's start (s)"
    if not known.all():
        stamps = np.interp(numbers, numbers[known], stamps[known])
        missing = int((~known).sum())
        label += f"; {missing} frame{'s' * (missing != 1)} without a timestamp placed by number"
    t0 = float(stamps.min())
    return stamps - t0, t0, label


def _c_models(rows, framed) -> np.ndarray:
    return np.asarray(
        [float(rows["c_model"][i]) if _finite(rows["c_model"][i]) else np.nan for i in framed],
        np.float64,
    )


def _recording_line(rows, framed, spans) -> str:
    t, t0, _ = _times(rows, framed)
    c = _c_models(rows, framed)
    levels = [str(rows["level"][i]).upper() for i in framed]
    counts = {level: levels.count(level) for level in dict.fromkeys(levels)}
    text = f"{len(framed):,} frames"
    if t0 is not None and len(t) > 1:
        text += f" over {t[-1]:.1f} s"
    text += "; levels: " + ", ".join(f"{_e(k)} {v:,}" for k, v in counts.items())
    judged = np.isfinite(c)
    text += f"; model ran on {int(judged.sum()):,}"
    if judged.any():
        text += f", highest c_model {np.nanmax(c):.3f}"
    episodes = len(spans)
    return text + f"; {episodes} episode{'s' * (episodes != 1)}"


def _timeline(name, rows, framed, spans, c_thresh, dpi) -> str:
    from jaxfault.plots import png_bytes, timeline_figure

    t, t0, label = _times(rows, framed)
    shaded = []
    for episode in spans:
        if t0 is not None and _finite(episode.get("start_time")):
            start = float(episode["start_time"]) - t0
            end = float(episode["end_time"]) - t0 if _finite(episode.get("end_time")) else t[-1]
        elif t0 is None and _finite(episode.get("start_frame")):
            start = float(episode["start_frame"])
            end = float(episode["end_frame"]) if _finite(episode.get("end_frame")) else t[-1]
        else:
            continue
        kind = episode.get("class") or episode.get("kind")
        shaded.append({"start": start, "end": end, "class": kind})
    fig = timeline_figure(
        t,
        _c_models(rows, framed),
        [str(rows["level"][i]) for i in framed],
        episodes=shaded,
        c_thresh=c_thresh,
        title=f"{name}: c_model and level per frame",
        time_label=label,
    )
    alt = f"timeline of {name}"
    return (
        f'<figure class="timeline" data-recording="{_e(name)}">{_img(png_bytes(fig, dpi), alt)}'
        "<figcaption>c_model = 1 - p(normal) of each frame (gaps: the model did not run), the "
        "dashed line its threshold; shaded: the concluded fault episodes by class; the strip: "
        "the verifier's level.</figcaption></figure>"
    )


def _episode_table(spans, t0: float | None) -> str:
    """The episodes, their times in seconds from `t0` (the recording's first frame; absolute
    where it has none)."""
    if not spans:
        return '<p class="none">no fault episode was concluded</p>'
    since = "from the start" if t0 is not None else "timestamp"
    head = (
        "<tr><th>class</th><th>location</th><th>start frame</th><th>end frame</th>"
        f"<th>start (s, {since})</th><th>end (s, {since})</th><th>peak c_model</th></tr>"
    )

    def when(value) -> str:
        return _number(float(value) - (t0 or 0.0) if _finite(value) else None, 3)

    body = [
        "<tr>"
        f"<td>{_e(e.get('class') or e.get('kind') or '-')}</td>"
        f"<td>{_e(e.get('location') or '-')}</td>"
        f'<td class="number">{_e(e.get("start_frame"))}</td>'
        f'<td class="number">{_e(e.get("end_frame"))}</td>'
        f'<td class="number">{when(e.get("start_time"))}</td>'
        f'<td class="number">{when(e.get("end_time"))}</td>'
        f'<td class="number">{_number(e.get("peak_c_model"), 3)}</td>'
        "</tr>"
        for e in spans
    ]
    return f'<table class="episodes">{head}{"".join(body)}</table>'


def _worst_grid(name, rows, framed, extra: Mapping, dpi) -> str:
    grid = extra.get("worst_grid")
    if grid is None:
        return ""
    from jaxfault.plots import png_bytes, sweep_figure

    occupancy = np.clip(np.asarray(grid, np.float64), 0.0, 1.0)
    if occupancy.ndim != 2 or occupancy.size == 0:
        return '<p class="none">the worst frame\'s grid is malformed: not drawn</p>'
    frame = extra.get("worst_frame")
    c = _c_models(rows, framed)
    if not _is_number(frame) and np.isfinite(c).any():
        frame = rows["frame"][framed[int(np.nanargmax(c))]]
    at = [i for i in framed if rows["frame"][i] == frame]
    title = f"{name}: worst frame" + (f" {frame}" if frame is not None else "")
    caption = []
    if at:
        row = at[0]
        if _finite(rows["c_model"][row]):
            title += f", c_model {float(rows['c_model'][row]):.3f}"
        caption.append(f"level {rows['level'][row]}")
        if rows["fault_class"][row]:
            caption.append(f"latched: {rows['fault_class'][row]}")
        if rows["fault_location"][row]:
            caption.append(f"at {rows['fault_location'][row]}")
    location = extra.get("worst_location") or {}
    mask = extra.get("worst_mask")
    mask = None if mask is None else np.asarray(mask, bool)
    if mask is not None and mask.shape != occupancy.shape:
        mask = None
    fig = sweep_figure(
        occupancy,
        title=title,
        mask=mask,
        dead_rings=list(location.get("rings") or ()),
        azimuth_deg=list(location.get("azimuth_deg") or ()),
        whole_sweep=location.get("kind") == "whole_sweep",
    )
    caption.append("ring x azimuth-sector share of firing slots returned")
    if mask is not None and mask.any():
        caption.append(f"shaded: the rig's static mask ({100 * mask.mean():.1f} % of cells)")
    if location.get("rings") or location.get("azimuth_deg") or location.get("kind"):
        caption.append("outlined: where the occupancy stage found the returns missing")
    return (
        f'<figure class="worst-grid" data-recording="{_e(name)}">'
        f"{_img(png_bytes(fig, dpi), f'worst frame of {name}')}"
        f"<figcaption>{_e('; '.join(caption))}</figcaption></figure>"
    )


# --- the page's head --------------------------------------------------------------------------


def _totals(recordings, spans) -> str:
    frames = sum(len(_frame_rows(rows)) for rows in recordings.values())
    unread = sum(not _frame_rows(rows) for rows in recordings.values())
    episodes = sum(len(v) for k, v in spans.items() if k in recordings)
    text = f"{len(recordings)} recording{'s' * (len(recordings) != 1)}, {frames:,} frames, "
    text += f"{episodes} fault episode{'s' * (episodes != 1)}"
    return text + (f"; {unread} could not be read" if unread else "")


def _run_table(summary: Mapping) -> str:
    """The summary's own fields: scalars, and a row per field of a mapping (``totals /
    frames``; deeper ones in brackets); lists (the recordings, the errors) are the rest of
    the page."""
    fields = []
    for key, value in summary.items():
        if isinstance(value, Mapping):
            fields += [(f"{key} / {k}", _plain(v)) for k, v in value.items()]
        elif not isinstance(value, list | tuple):
            fields.append((key, _plain(value)))
    fields = [(k, v or "none") for k, v in fields if v is not None]
    if not fields:
        return ""
    rows = "".join(f"<tr><th>{_e(k)}</th><td>{_e(v)}</td></tr>" for k, v in fields)
    return f'<table class="run">{rows}</table>'


def _plain(value, depth: int = 0) -> str | None:
    if value is None or isinstance(value, str | bool) or _is_number(value):
        return "-" if value is None else str(value)
    if isinstance(value, Mapping) and depth < 3:
        parts = [(k, _plain(v, depth + 1)) for k, v in value.items()]
        text = ", ".join(f"{k}: {v}" for k, v in parts if v is not None)
        return text if depth == 0 else f"({text})"
    return None


def _overview(recordings, spans) -> str:
    if not recordings:
        return '<p class="none">no recording was audited</p>'
    head = (
        "<tr><th>recording</th><th>frames</th><th>not OK</th><th>episodes</th>"
        "<th>highest c_model</th><th>error</th></tr>"
    )
    body = []
    for i, (name, rows) in enumerate(recordings.items()):
        framed = _frame_rows(rows)
        c = _c_models(rows, framed)
        flagged = sum(str(rows["level"][k]).upper() != "OK" for k in framed)
        error = next((e for e in rows["error"] if e is not None), None)
        body.append(
            f'<tr><td><a href="#recording-{i}">{_e(name)}</a></td>'
            f'<td class="number">{len(framed):,}</td><td class="number">{flagged:,}</td>'
            f'<td class="number">{len(spans.get(name, []))}</td>'
            f'<td class="number">{_number(np.nanmax(c) if np.isfinite(c).any() else None, 3)}'
            f'</td><td class="error">{_e(error or "")}</td></tr>'
        )
    return f'<table class="overview">{head}{"".join(body)}</table>'


# --- HTML pieces ------------------------------------------------------------------------------


def _e(value) -> str:
    return html.escape("" if value is None else str(value))


def _number(value, digits: int) -> str:
    return f"{float(value):.{digits}f}" if _finite(value) else "-"


def _img(png: bytes, alt: str) -> str:
    data = base64.b64encode(png).decode("ascii")
    return f'<img alt="{_e(alt)}" src="data:image/png;base64,{data}">'
