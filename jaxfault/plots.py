"""Pictures for people: a sweep's firing grid beside a top view of its points, and a
recording's verdicts over time.

* :func:`sweep_figure`: the ring x azimuth-sector occupancy (the share of each cell's firing
  slots that came back, :meth:`jaxfault.grid.RingCells.occupancy`), a rig's static mask
  shaded, the dead rings and blocked azimuth ranges that the verifier's occupancy stage found
  (:func:`jaxfault.occupancy.analyse_occupancy`) outlined, the model's own input grid
  (occupancy per ring group) under it, and a top view of the points with the blocked ranges
  drawn as wedges. ``python -m jaxfault.check --plot`` and the audit's report draw it.
* :func:`timeline_figure`: ``c_model`` and the verifier's level of every frame of a
  recording, its concluded fault episodes shaded (the audit's report).
* :func:`png_bytes` / :func:`save_png`: a figure as PNG bytes or a file, through the Agg
  canvas.

Nothing here computes a verdict or a mark: every number drawn is given. matplotlib is imported
inside the functions (``python -m jaxfault.check --help`` stays fast), and only its
:class:`matplotlib.figure.Figure` is used, never pyplot: a library must not choose or switch
its caller's backend.
"""

from __future__ import annotations

import io
import os
from collections.abc import Mapping, Sequence

import numpy as np

__all__ = [
    "EPISODE_COLOURS",
    "LEVELS",
    "draw_grid",
    "draw_top_view",
    "png_bytes",
    "save_png",
    "sweep_figure",
    "timeline_figure",
]

# The verifier's levels (jaxfault.monitor.core.Level), lowest row first, and their colours.
LEVELS = ("OK", "WARN", "ERROR", "STALE")
_LEVEL_COLOURS = {"OK": "#4caf50", "WARN": "#ff9800", "ERROR": "#e53935", "STALE": "#9e9e9e"}
# A concluded episode's shade by its class (acquisition errors have none).
EPISODE_COLOURS = {
    "channel_failure": "#8e24aa",
    "global_occlusion": "#1e88e5",
    "partial_occlusion": "#e53935",
}
_OTHER_EPISODE = "#757575"
_MARK = "#ff1744"  # dead rings and blocked sectors
_TOP_VIEW_POINTS = 40_000  # more points only slow the drawing; a stride keeps the pattern


def png_bytes(fig, dpi: int = 100) -> bytes:
    """The PNG of a :class:`matplotlib.figure.Figure`, drawn on the Agg canvas."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    FigureCanvasAgg(fig)
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=dpi)
    return buffer.getvalue()


def save_png(fig, path: str | os.PathLike, dpi: int = 100) -> None:
    """Writes `fig` as a PNG to `path` (a temporary file first: a failed drawing never leaves
    half a picture)."""
    path = os.fspath(path)
    tmp = path + ".tmp"
    with open(tmp, "wb") as out:
        out.write(png_bytes(fig, dpi))
    os.replace(tmp, path)


def _ranges(azimuth_deg: Sequence[Sequence[float]]) -> list[tuple[float, float]]:
    """Azimuth ranges ``[start, end]`` (degrees, counter-clockwise from +x; one that wraps
    past 360 has end < start) as non-wrapping pieces."""
    pieces = []
    for start, end in azimuth_deg:
        start, end = float(start), float(end)
        if end > start:
            pieces.append((start, end))
        else:  # wraps at 360
            pieces += [(start, 360.0), (0.0, end)]
    return [(a, b) for a, b in pieces if b > a]


def draw_grid(
    ax,
    occupancy,
    *,
    mask=None,
    dead_rings: Sequence[int] = (),
    azimuth_deg: Sequence[Sequence[float]] = (),
    whole_sweep: bool = False,
):
    """Draws a firing grid on `ax` and returns its image (for a colour bar).

    Args:
      ax: a matplotlib Axes.
      occupancy: (R, S) share of each ring's firing slots that returned per azimuth sector,
        in [0, 1]; ring 0 (the lowest beam) at the bottom, sector 0 starting at +x.
      mask: bool (R, S), a rig's static mask (cells that return on none of its normal
        sweeps): shaded.
      dead_rings: ring ids to outline as dead.
      azimuth_deg: ``[start, end]`` ranges in degrees (counter-clockwise from +x) to outline
        as blocked.
      whole_sweep: the whole sweep thinned: the grid is outlined.
    """
    from matplotlib.patches import Patch

    occupancy = np.asarray(occupancy, np.float64)
    n_rings = occupancy.shape[0]
    extent = (0.0, 360.0, -0.5, n_rings - 0.5)
    image = ax.imshow(
        occupancy, origin="lower", aspect="auto", extent=extent, cmap="viridis",
        vmin=0.0, vmax=1.0, interpolation="nearest",
    )  # fmt: skip
    legend = []
    if mask is not None and np.asarray(mask).any():
        shade = np.zeros((*occupancy.shape, 4))
        shade[np.asarray(mask, bool)] = (1.0, 1.0, 1.0, 0.6)
        ax.imshow(shade, origin="lower", aspect="auto", extent=extent, interpolation="nearest")
        legend.append(Patch(facecolor="white", edgecolor="grey", label="rig's static mask"))
    for ring in dead_rings:
        ax.axhspan(ring - 0.5, ring + 0.5, fill=False, edgecolor=_MARK, linewidth=1.8)
    if dead_rings:
        legend.append(Patch(fill=False, edgecolor=_MARK, label=f"dead rings {list(dead_rings)}"))
    for start, end in _ranges(azimuth_deg):
        ax.axvspan(start, end, fill=False, edgecolor=_MARK, linewidth=1.8, linestyle="--")
    if azimuth_deg:
        text = ", ".join(f"{a:g}-{b:g}" for a, b in azimuth_deg)
        legend.append(Patch(fill=False, edgecolor=_MARK, linestyle="--", label=f"blocked {text}°"))
    if whole_sweep:
        ax.axvspan(0.0, 360.0, fill=False, edgecolor=_MARK, linewidth=3.0)
        legend.append(Patch(fill=False, edgecolor=_MARK, linewidth=3.0, label="whole sweep thin"))
    ax.set_xlim(0.0, 360.0)
    ax.set_xticks(np.arange(0, 361, 45))
    ax.set_xlabel("azimuth (degrees, counter-clockwise from +x)")
    ax.set_ylabel("ring (0: lowest beam)")
    if legend:
        ax.legend(handles=legend, loc="upper right", fontsize=8, framealpha=0.85)
    return image


def draw_top_view(ax, xyz, *, azimuth_deg: Sequence[Sequence[float]] = ()) -> None:
    """Draws the points seen from above (x right, y up, metres, coloured by height) on `ax`,
    with the blocked azimuth ranges (degrees, counter-clockwise from +x) as wedges from the
    sensor. No-return placeholders at the origin are left out; the view reaches the 98th
    percentile of the horizontal range, so that a few far returns do not shrink it."""
    from matplotlib.patches import Wedge

    xyz = np.asarray(xyz, np.float64).reshape(-1, 3)
    xyz = xyz[np.isfinite(xyz).all(axis=1) & (np.linalg.norm(xyz, axis=1) > 0)]
    step = max(1, -(-len(xyz) // _TOP_VIEW_POINTS))
    shown = xyz[::step]
    horizontal = np.hypot(shown[:, 0], shown[:, 1])
    reach = float(np.percentile(horizontal, 98)) * 1.05 if len(shown) else 10.0
    reach = max(reach, 1.0)
    if len(shown):
        low, high = np.percentile(shown[:, 2], [2, 98])
        points = ax.scatter(
            shown[:, 0], shown[:, 1], c=shown[:, 2], s=0.3, cmap="turbo", vmin=low,
            vmax=max(high, low + 1e-3), linewidths=0, rasterized=True,
        )  # fmt: skip
        ax.figure.colorbar(points, ax=ax, label="height z (m)", shrink=0.8, pad=0.01)
    for start, end in azimuth_deg:
        ax.add_patch(
            Wedge((0.0, 0.0), reach, float(start), float(end), facecolor=_MARK, alpha=0.15,
                  edgecolor=_MARK, linestyle="--")
        )  # fmt: skip
    ax.plot([0.0], [0.0], marker="+", color="black", markersize=10)
    ax.set_xlim(-reach, reach)
    ax.set_ylim(-reach, reach)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    drawn = f" (one in {step} drawn)" if step > 1 else ""
    ax.set_title(f"top view, {len(xyz):,} returns{drawn}", fontsize=10)


def sweep_figure(
    occupancy,
    xyz=None,
    *,
    title: str,
    mask=None,
    dead_rings: Sequence[int] = (),
    azimuth_deg: Sequence[Sequence[float]] = (),
    whole_sweep: bool = False,
    model_grid=None,
    note: str | None = None,
):
    """One sweep's picture: its firing grid (:func:`draw_grid`), the model's input grid under
    it, and a top view of its points beside them (:func:`draw_top_view`).

    Args:
      occupancy: (R, S) occupancy per ring and sector in [0, 1], or None where the sweep has
        no grid (its rings or its firing step unknown, or it does not fit the rig): the panel
        then says so.
      xyz: (N, 3) the sweep's points in metres, or None for the grid alone.
      title: the figure's title (the verdict and probabilities).
      mask, dead_rings, azimuth_deg, whole_sweep: as :func:`draw_grid`.
      model_grid: (G, S) the occupancy channel of the grid the model reads (ring groups), or
        None.
      note: a line under the figure (where the marks come from).

    Returns:
      A :class:`matplotlib.figure.Figure`.
    """
    from matplotlib.figure import Figure

    top = xyz is not None
    fig = Figure(figsize=(15.0, 6.2) if top else (8.5, 4.8), layout="constrained")
    columns = fig.add_gridspec(1, 2, width_ratios=(1.55, 1.0)) if top else fig.add_gridspec(1, 1)
    rows = (
        columns[0].subgridspec(2, 1, height_ratios=(4.0, 1.0)) if model_grid is not None else None
    )
    grid_ax = fig.add_subplot(rows[0] if rows is not None else columns[0])
    if occupancy is None:
        grid_ax.text(0.5, 0.5, "no firing grid: its rings or firing step are unknown",
                     ha="center", va="center", transform=grid_ax.transAxes)  # fmt: skip
        grid_ax.set_axis_off()
    else:
        image = draw_grid(
            grid_ax, occupancy, mask=mask, dead_rings=dead_rings, azimuth_deg=azimuth_deg,
            whole_sweep=whole_sweep,
        )  # fmt: skip
        fig.colorbar(image, ax=grid_ax, label="share of firing slots returned", pad=0.01)
        n_rings = np.asarray(occupancy).shape[0]
        grid_ax.set_title(f"firing grid: {n_rings} rings x {np.asarray(occupancy).shape[1]} "
                          "sectors", fontsize=10)  # fmt: skip
    if rows is not None:
        model_ax = fig.add_subplot(rows[1], sharex=grid_ax if occupancy is not None else None)
        groups = np.asarray(model_grid, np.float64)
        model_ax.imshow(
            groups, origin="lower", aspect="auto", extent=(0.0, 360.0, -0.5, len(groups) - 0.5),
            cmap="viridis", vmin=0.0, vmax=1.0, interpolation="nearest",
        )  # fmt: skip
        model_ax.set_ylabel("ring group")
        model_ax.set_xlabel("azimuth (degrees)")
        model_ax.set_title("what the model reads: occupancy per ring group", fontsize=9)
        if occupancy is not None:
            grid_ax.set_xlabel("")
    if top:
        draw_top_view(fig.add_subplot(columns[1]), xyz, azimuth_deg=azimuth_deg)
    fig.suptitle(title, fontsize=11)
    if note:
        fig.supxlabel(note, fontsize=8.5)
    return fig


def _runs(values: Sequence[str]) -> list[tuple[int, int, str]]:
    """``(first, last, value)`` of each run of equal values."""
    runs, start = [], 0
    for i in range(1, len(values) + 1):
        if i == len(values) or values[i] != values[start]:
            runs.append((start, i - 1, values[start]))
            start = i
    return runs


def timeline_figure(
    time_s,
    c_model,
    levels: Sequence[str],
    *,
    episodes: Sequence[Mapping] = (),
    c_thresh: float | None = None,
    title: str = "",
    time_label: str = "time (s)",
):
    """A recording's verdicts over time: ``c_model`` of each frame (gaps where the model did
    not run), the threshold, the concluded fault episodes shaded by class, and the verifier's
    level of each frame as a coloured strip under it.

    Args:
      time_s: (T,) each frame's time, seconds from the recording's start (or frame numbers,
        with `time_label` saying so).
      c_model: (T,) ``1 - p(normal)``, NaN where the model did not run.
      levels: (T,) the level names (:data:`LEVELS`; others drawn grey).
      episodes: mappings with ``start`` and ``end`` (in `time_s`'s units) and ``class`` (str
        or None).
      c_thresh: the threshold line, if given.
      title: the panel's title.
      time_label: the x axis' label.

    Returns:
      A :class:`matplotlib.figure.Figure`.
    """
    from matplotlib.figure import Figure
    from matplotlib.patches import Patch

    t = np.asarray(time_s, np.float64)
    c = np.asarray(c_model, np.float64)
    levels = [str(level).upper() for level in levels]
    fig = Figure(figsize=(11.0, 3.4), layout="constrained")
    top, strip = fig.subplots(2, 1, sharex=True, height_ratios=(4.0, 0.7))
    shown = set()
    for episode in episodes:
        kind = episode.get("class") or "other"
        colour = EPISODE_COLOURS.get(kind, _OTHER_EPISODE)
        start, end = float(episode["start"]), float(episode["end"])
        if end <= start:  # a one-frame episode still shows
            end = start + (float(np.median(np.diff(t))) if len(t) > 1 else 1.0)
        top.axvspan(start, end, color=colour, alpha=0.18, linewidth=0,
                    label=None if kind in shown else f"episode: {kind}")  # fmt: skip
        shown.add(kind)
    top.plot(t, c, color="black", linewidth=1.0, label="c_model")
    if len(t) and np.isnan(c).all():
        top.text(0.5, 0.5, "the model ran on no frame", ha="center", va="center",
                 transform=top.transAxes)  # fmt: skip
    if c_thresh is not None:
        top.axhline(c_thresh, color="grey", linestyle="--", linewidth=0.8, label="c_thresh")
    top.set_ylim(-0.02, 1.02)
    top.set_ylabel("c_model")
    top.set_title(title, fontsize=10)
    top.legend(loc="upper left", bbox_to_anchor=(1.0, 1.0), fontsize=7, frameon=False)
    half = float(np.median(np.diff(t))) / 2 if len(t) > 1 else 0.5
    spans: dict[str, list[tuple[float, float]]] = {}
    for first, last, level in _runs(levels):  # one artist per level: long drives stay quick
        spans.setdefault(level, []).append((t[first] - half, t[last] - t[first] + 2 * half))
    for level, pieces in spans.items():
        strip.broken_barh(pieces, (0.0, 1.0), color=_LEVEL_COLOURS.get(level, "#bdbdbd"))
    strip.set_ylim(0.0, 1.0)
    strip.set_yticks([])
    strip.set_ylabel("level", rotation=0, ha="right", va="center")
    strip.set_xlabel(time_label)
    present = [level for level in LEVELS if level in levels] + sorted(set(levels) - set(LEVELS))
    strip.legend(
        handles=[Patch(color=_LEVEL_COLOURS.get(v, "#bdbdbd"), label=v) for v in present],
        loc="center left", bbox_to_anchor=(1.0, 0.5), fontsize=7, frameon=False,
    )  # fmt: skip
    if len(t):
        strip.set_xlim(t[0] - half, t[-1] + half)
    return fig
