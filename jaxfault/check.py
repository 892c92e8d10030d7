"""The first command to run on your own sweeps: ``python -m jaxfault.check FILE [FILE ...]``.

For each sweep (any format :func:`jaxfault.io.read_points` reads) it prints the verdict of the
shipped model (or ``--model``), the class probabilities, where the rings came from (the file's
ring field, the point order, a sensor's table or geometry) with what confidence, and the
sensor model when its published elevation table matched. A sweep whose rings cannot be
recovered is not judged: the model reads the firing grid, which needs them.

``--drop-ring`` withholds a file's ring field, to see what a ring-less export of the same
sweep gives; ``--json`` prints one JSON object per sweep instead of text.
"""

from __future__ import annotations

import argparse
import json
import sys

import numpy as np

from jaxfault import C_THRESH, CLASSES, DEFAULT_MODEL, c_model, flags_fault
from jaxfault.cli import entry_point
from jaxfault.io import SUFFIX_TEXT, PointCloudError, read_points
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

__all__ = ["check_file", "main"]


def check_file(
    predictor, path, *, drop_ring: bool = False, c_thresh: float | None = None, rig=None
) -> dict:
    """The check of one file as a dict: ``verdict`` (``normal``, a fault class, ``not judged``
    or ``unreadable``), ``probabilities``, ``c_model``, ``rings`` and ``reason``; judged
    against `rig` (a :class:`jaxfault.rig.Rig`) where given."""
    from jaxfault.rig import RigError  # here: scipy.signal is slow to import (--help)
    from jaxfault.sweep import measure

    c_thresh = C_THRESH if c_thresh is None else c_thresh
    out = {"file": str(path)}
    try:
        cloud = read_points(path)
    except PointCloudError as exc:
        return {**out, "verdict": "unreadable", "reason": exc.reason}
    if len(cloud) == 0:
        return {**out, "verdict": "unreadable", "reason": "no finite points"}
    out["points"] = len(cloud)
    try:
        # Rings and cells whatever the model reads: the trust rule needs the rings.
        sweep = measure(cloud.xyz, None if drop_ring else cloud.ring, predictor.data, rig=rig)
    except RigError as exc:
        return {**out, "verdict": "not judged", "reason": f"the rig does not fit: {exc}"}
    rings = sweep.rings
    out["rings"] = {**rings.to_dict(), **_lasers(cloud.xyz, rings)}
    if rig is not None:
        out["rig"] = rig.sensor or "given"
    if not sweep.judged:
        reason = "the rings could not be recovered, and the model reads the firing grid"
        return {**out, "verdict": "not judged", "reason": reason}
    probs = predictor.predict_measured(sweep)
    # The verifier's rule: flagged or normal, and a flagged sweep's most likely fault.
    flagged = flags_fault(probs, c_thresh)
    verdict = CLASSES[int(np.argmax(probs[1:])) + 1] if flagged else "normal"
    return {
        **out,
        "verdict": verdict,
        "probabilities": {name: round(float(p), 4) for name, p in zip(CLASSES, probs, strict=True)},
        "c_model": round(c_model(probs), 4),
    }


def _lasers(xyz, rings) -> dict:
    """The lasers the sensor has (its published table's, where one matched: on a ring field
    too) and the ones seen (rings with a return)."""
    from jaxfault.rings import field_table

    returns = np.linalg.norm(xyz, axis=1) > 0
    seen = len(np.unique(rings.ring[returns]))
    if rings.source == "field":
        sensor, lasers = field_table(xyz, rings.ring)
        return {"sensor": sensor, "lasers": lasers, "seen": seen}
    return {"lasers": rings.n_rings if rings.sensor else None, "seen": seen}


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
    if "rig" in row:
        lines.append(f"  judged against the rig ({row['rig']})")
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
    args = parser.parse_args(argv)
    if not 0.0 < args.c_thresh <= 1.0:
        parser.error(f"--c-thresh must be in (0, 1], got {args.c_thresh}")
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
    for path in args.files:
        row = check_file(predictor, path, drop_ring=args.drop_ring, c_thresh=args.c_thresh, rig=rig)
        failed += row["verdict"] == "unreadable"
        print(json.dumps(row) if args.json else _text(row), flush=True)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
