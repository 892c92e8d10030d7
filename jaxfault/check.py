"""The first command to run on your own sweeps: ``python -m jaxfault.check FILE [FILE ...]``.

For each sweep (any format :func:`jaxfault.io.read_points` reads) it prints the verdict of the
shipped model (or ``--model``), the class probabilities, where the rings came from (the file's
ring field, the point order, a sensor's table or geometry) with what confidence, and the
sensor model when its published elevation table matched. A sweep whose rings cannot be
recovered is not judged: the model reads the firing grid, which needs them.

``--drop-ring`` withholds a file's ring field, to see what a ring-less export of the same
sweep gives; ``--json`` prints one JSON object per sweep instead of text. ``--rig`` judges
against a rig, and also names the dead rings, blocked sectors and whole-sweep thinning that
the verifier's occupancy stage finds against the rig's normal sweeps; where the model calls
the sweep normal, dead rings or a thinned sweep decide the verdict
(:mod:`jaxfault.rig.against`; ``decided_by: rig``), and a blocked sector does where the
model's most likely class is partial occlusion too (``decided_by: model and rig``). Without
``--rig``, a partial occlusion or channel failure verdict comes with a note: a single sweep of an
unknown rig cannot tell its vehicle's body or its absent lasers from a fault.
``--plot OUT.png`` draws each sweep's firing grid (with those marks and the rig's static
mask) beside a top view of its points (:func:`jaxfault.plots.sweep_figure`;
docs/pictures.md).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

import numpy as np

from jaxfault import C_THRESH, CLASSES, DEFAULT_MODEL, c_model
from jaxfault.cli import entry_point
from jaxfault.io import SUFFIX_TEXT, SUFFIXES, PointCloudError, read_points
from jaxfault.memory import keep_freed_memory

# Where a sweep's rings came from (:class:`jaxfault.rings.Rings`), for people.
RING_SOURCES = {
    "field": "ring field",
    "blocks": "point order (firing blocks)",
    "scanlines": "point order (scan lines)",
    "firings": "firing order",
    "table": "sensor's published table",
    "geometry": "sweep's geometry",
}

__all__ = ["check_file", "main", "plot_paths"]


def check_file(
    predictor,
    path,
    *,
    drop_ring: bool = False,
    c_thresh: float | None = None,
    rig=None,
    plot: str | os.PathLike | None = None,
) -> dict:
    """The check of one file as a dict: ``verdict`` (``normal``, a fault class, ``not judged``
    or ``unreadable``), ``decided_by`` (``model``, ``rig`` or ``model and rig``:
    :func:`jaxfault.rig.against.judge`), ``probabilities``, ``c_model``,
    ``rings`` and ``reason``; judged against `rig` (a :class:`jaxfault.rig.Rig`) where given,
    with ``against_rig``: the dead rings, blocked sectors and whole-sweep thinning found
    against it (:func:`jaxfault.rig.against.against_rig`), whose ``fault_class`` is the
    verdict where the model calls the sweep normal (and a blocked sector partial occlusion
    where that is the model's most likely class). Without a rig, a partial occlusion or
    channel failure verdict has a ``hint``: what a rig's own nature does alike, and how a rig
    learnt from its normal sweeps tells (:data:`RIG_NATURE`). With `plot`, the sweep's
    picture is written there as a PNG (any file that was read; ``plot`` in the dict)."""
    c_thresh = C_THRESH if c_thresh is None else c_thresh
    row, cloud, sweep = _check(predictor, path, drop_ring, c_thresh, rig)
    if plot is not None and cloud is not None:
        from jaxfault.plots import save_png

        save_png(_figure(row, cloud, sweep, rig, c_thresh), plot)
        row["plot"] = str(plot)
    return row


def _check(predictor, path, drop_ring: bool, c_thresh: float, rig):
    """``(row, cloud, sweep)``: :func:`check_file`'s dict, the cloud read (None where it
    could not be) and its :class:`jaxfault.sweep.Sweep` (None where it was not measured)."""
    from jaxfault.rig import RigError  # here: scipy.signal is slow to import (--help)
    from jaxfault.rig.against import against_rig, judge
    from jaxfault.sweep import measure

    out = {"file": str(path)}
    try:
        cloud = read_points(path)
    except PointCloudError as exc:
        return {**out, "verdict": "unreadable", "reason": exc.reason}, None, None
    if len(cloud) == 0:
        return {**out, "verdict": "unreadable", "reason": "no finite points"}, None, None
    out["points"] = len(cloud)
    try:
        # Rings and cells whatever the model reads: the trust rule needs the rings.
        sweep = measure(cloud.xyz, None if drop_ring else cloud.ring, predictor.data, rig=rig)
    except RigError as exc:
        return (
            {**out, "verdict": "not judged", "reason": f"the rig does not fit: {exc}"},
            cloud,
            None,
        )
    rings = sweep.rings
    out["rings"] = {**rings.to_dict(), **_lasers(cloud.xyz, rings)}
    if rig is not None:
        out["rig"] = rig.sensor or "given"
    if not sweep.judged:
        reason = "the rings could not be recovered, and the model reads the firing grid"
        return {**out, "verdict": "not judged", "reason": reason}, cloud, sweep
    marks = None
    if rig is not None:
        marks = out["against_rig"] = against_rig(sweep.cells, rig)
    probs = predictor.predict_measured(sweep)
    # The verifier's rule (flagged or normal, and a flagged sweep's most likely fault), then
    # what the rig's normal sweeps alone say is missing.
    verdict, decided_by = judge(probs, marks, c_thresh)
    out = {
        **out,
        "verdict": verdict,
        "decided_by": decided_by,
        "probabilities": {name: round(float(p), 4) for name, p in zip(CLASSES, probs, strict=True)},
        "c_model": round(c_model(probs), 4),
    }
    if rig is None and verdict in RIG_NATURE:
        out["hint"] = RIG_NATURE[verdict]
    return out, cloud, sweep


# What a rig's own nature looks like to a single sweep judged without a rig: the same marks in
# every normal sweep of that rig. Said beside such a verdict, with the way to tell.
_LEARN = (
    "; if the rig's normal sweeps show it too, it is the rig's: learn the rig from them "
    "(python -m jaxfault.rig learn NORMAL ... --out RIG.json) and check against it (--rig RIG.json)"
)
RIG_NATURE = {
    "partial_occlusion": "judged without a rig: the vehicle's own body, a second unit, a mast or "
    "a bracket hide sectors as a blockage does" + _LEARN,
    "channel_failure": "judged without a rig: lasers absent or weak on this unit, or a sparse "
    "scene, leave rings dark as dead lasers do" + _LEARN,
}


def _figure(row: dict, cloud, sweep, rig, c_thresh: float):
    """The picture of one checked sweep (:func:`jaxfault.plots.sweep_figure`)."""
    from jaxfault.plots import sweep_figure

    title = f"{Path(row['file']).name}: {row['verdict'].upper()}"
    if "probabilities" in row:
        title += f"   c_model {row['c_model']:.3f} (flags at {c_thresh:g} or more)\n"
        title += "   ".join(f"{k} {v:.3f}" for k, v in row["probabilities"].items())
    elif row.get("reason"):
        title += f"\n{row['reason']}"
    occupancy = mask = model_grid = None
    marks = row.get("against_rig", {})
    if sweep is not None and sweep.cells is not None and sweep.cells.firings:
        n_rings = rig.n_rings if rig is not None else sweep.cells.n_rings
        occupancy = sweep.cells.occupancy(n_rings)
        model_grid = sweep.grid[..., 0]
        mask = None if rig is None else rig.mask
    if rig is not None:
        sweeps = f"{rig.sweeps} normal sweep{'s' * (rig.sweeps != 1)}"
        note = f"Marked against the rig's {sweeps} (the occupancy stage): "
        note += "; ".join(_marks_text(marks)) if marks else "nothing, the sweep is not judged"
    else:
        note = ("No rig: dead rings and blocked sectors are judged against a rig's normal sweeps "
                "(--rig), so none are marked; a dark row or column is not yet a fault")  # fmt: skip
    if "rings" in row:
        r = row["rings"]
        note = f"Rings from the {RING_SOURCES.get(r['source'], r['source'])}. " + note
    return sweep_figure(
        occupancy, cloud.xyz, title=title, mask=mask, dead_rings=marks.get("dead_rings", ()),
        azimuth_deg=marks.get("azimuth_deg", ()), whole_sweep=marks.get("whole_sweep", False),
        model_grid=model_grid, note=note,
    )  # fmt: skip


def _marks_text(marks: dict) -> list[str]:
    parts = []
    if marks["dead_rings"]:
        parts.append(f"dead rings {', '.join(map(str, marks['dead_rings']))}")
    if marks["azimuth_deg"]:
        ranges = ", ".join(f"{a:g}-{b:g}" for a, b in marks["azimuth_deg"])
        parts.append(f"blocked azimuth {ranges} deg")
    if marks["whole_sweep"]:
        how = "evenly" if marks["evenly"] else "unevenly"
        parts.append(f"the whole sweep thinned, {how} over the rings")
    return parts or ["nothing missing"]


def plot_paths(out: str | os.PathLike, files) -> list[Path]:
    """Where ``--plot OUT`` writes each file's picture: OUT itself for one file; for several,
    ``OUT-<name>.png`` beside it, ``<name>`` the file's name without its format suffix.

    Raises:
      ValueError: two files would share a picture (the same name in two folders).
    """
    out = Path(out)
    if len(files) == 1:
        return [out]
    suffix = out.suffix or ".png"
    paths = [out.with_name(f"{out.stem}-{_stem(f)}{suffix}") for f in files]
    seen = {}
    for f, p in zip(files, paths, strict=True):
        if p in seen:
            raise ValueError(
                f"--plot: {seen[p]} and {f} would both be drawn to {p}; plot them apart"
            )
        seen[p] = f
    return paths


def _stem(path) -> str:
    name = Path(path).name
    for suffix in SUFFIXES:  # the longer suffix first
        if name.lower().endswith(suffix) and len(name) > len(suffix):
            return name[: -len(suffix)]
    return Path(path).stem


def _lasers(xyz, rings) -> dict:
    """The lasers the sensor has (its published table's, where one matched: on a ring field
    too) and the ones seen (rings with a return)."""
    from jaxfault.rings import field_table, off_z_deg

    returns = np.linalg.norm(xyz, axis=1) > 0
    seen = len(np.unique(rings.ring[returns]))
    level = rings.level(np.asarray(xyz, np.float64))
    tilt = {}
    if rings.turn is not None:  # a unit tilted in the file's frame: judged in its own
        tilt = {"tilt_deg": round(off_z_deg(rings.turn[2][2]), 1)}
    if rings.source == "field":
        sensor, lasers = field_table(level, rings.ring)
        return {"sensor": sensor, "lasers": lasers, "seen": seen, **tilt}
    return {"lasers": rings.n_rings if rings.sensor else None, "seen": seen, **tilt}


def _text(row: dict) -> str:
    lines = [f"{row['file']}: {row['verdict'].upper()}"]
    if "probabilities" in row:
        probs = "  ".join(f"{k} {v:.3f}" for k, v in row["probabilities"].items())
        lines.append(f"  probabilities: {probs}  (c_model {row['c_model']:.3f})")
    if "rings" in row:
        r = row["rings"]
        of = f" of the sensor's {r['lasers']}" if r.get("lasers") else ""
        text = (
            f"  rings: {r['seen']} seen{of}, from the {RING_SOURCES.get(r['source'], r['source'])}"
        )
        text += f", confidence {r['confidence']:.2f}" if r["source"] != "field" else ""
        lines.append(text + ("" if r["trusted"] else " (not trusted)"))
        lines.append(f"  sensor: {r['sensor'] or 'no published elevation table matched'}")
        if "tilt_deg" in r:
            lines.append(
                f"  mount: spin axis {r['tilt_deg']:g} deg off the file's z: judged in the "
                "unit's own frame"
            )
    if "rig" in row:
        lines.append(f"  judged against the rig ({row['rig']})")
    if "against_rig" in row:
        lines.append(f"  against the rig: {'; '.join(_marks_text(row['against_rig']))}")
        if row.get("decided_by") == "rig":
            lines.append("  verdict from the rig's marks: the model alone calls the sweep normal")
        elif row.get("decided_by") == "model and rig":
            lines.append(
                "  verdict from a blocked sector against the rig and the model's most likely "
                f"class (below its threshold, c_model {row['c_model']:.2f})"
            )
    if "hint" in row:
        lines.append(f"  note: {row['hint']}")
    if "plot" in row:
        lines.append(f"  picture: {row['plot']}")
    if row.get("reason"):
        lines.append(f"  why: {row['reason']}")
    return "\n".join(lines)


@entry_point
def main(argv=None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m jaxfault.check", description=__doc__.split("\n\n")[0]
    )
    parser.add_argument("files", nargs="+", help=f"sweeps: {SUFFIX_TEXT}")
    parser.add_argument(
        "--model", default=str(DEFAULT_MODEL), help="model folder (default: shipped)"
    )
    parser.add_argument("--drop-ring", action="store_true", help="withhold the files' ring field")
    parser.add_argument("--c-thresh", type=float, default=C_THRESH,
                        help="a sweep is normal when 1 - p(normal) is below this")  # fmt: skip
    parser.add_argument("--json", action="store_true", help="one JSON object per sweep")
    parser.add_argument(
        "--rig", help="judge against this rig (python -m jaxfault.rig learn ... --out RIG.json)"
    )
    parser.add_argument(
        "--plot", metavar="OUT.png",
        help="draw each sweep's firing grid and a top view of its points to this PNG "
        "(several files: OUT-<name>.png each, <name> the file's name without its suffix)",
    )  # fmt: skip
    args = parser.parse_args(argv)
    if not 0.0 < args.c_thresh <= 1.0:
        parser.error(f"--c-thresh must be in (0, 1], got {args.c_thresh}")
    plots = [None] * len(args.files)
    if args.plot is not None:
        plots = plot_paths(args.plot, args.files)
    keep_freed_memory()
    from jaxfault.predict import load_predictor  # once the arguments are read: JAX is slow

    try:
        predictor = load_predictor(args.model)
    except (OSError, ValueError) as exc:
        raise ValueError(f"cannot load the model {args.model}: {exc}") from exc
    rig = None
    if args.rig is not None:
        from jaxfault.rig import Rig

        rig = Rig.load(args.rig)
    failed = 0
    for path, plot in zip(args.files, plots, strict=True):
        row = check_file(
            predictor, path, drop_ring=args.drop_ring, c_thresh=args.c_thresh, rig=rig, plot=plot
        )
        failed += row["verdict"] == "unreadable"
        print(json.dumps(row) if args.json else _text(row), flush=True)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
