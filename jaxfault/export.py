"""Export the predictor as a serialized ``jax.export`` artifact (StableHLO).

    python -m jaxfault.export [--model pretrained/default] [--out exported/default]

writes ``detector.jaxexport`` and ``detector.json`` into the output folder. The artifact is
``detect(xyz float32[N, 3], valid bool[N], ring int32[N]) -> probabilities float32[4]`` for
one raw sweep, with everything of :func:`jaxfault.sweep.measure` inside: the returns, the
firing-grid occupancy per ring and sector, the range filter, distance sampling and the
network, with the weights baked in. N is symbolic (any N >= 1: the artifact pads a small
sweep itself); `valid` marks the rows that are points (pad a stream's sweeps to a few fixed
sizes with false rows, so that a runtime compiles for a few shapes only). A model without an
occupancy branch exports ``detect(xyz, valid)``. It needs only ``jax`` to run, not this
package::

    import jax, numpy as np
    detect = jax.export.deserialize(open("detector.jaxexport", "rb").read())
    probs = detect.call(xyz.astype(np.float32), np.ones(len(xyz), bool), ring.astype(np.int32))

`ring` is each point's laser ring (0 = lowest beam, below 256): the sensor's ring field, or,
for a sweep without one, the rings :func:`jaxfault.rings.recover_rings` finds on the host
(recovery searches and matches tables; it is not traced). The kNN graph is computed in XLA
(the blocked method) because a serialized artifact cannot call back into Python; its answers
equal the CPU KD-tree's, up to the order of tied neighbours.

``--rig RIG.json`` bakes a rig (:mod:`jaxfault.rig`) into the artifact: its static mask, ring
scales and absent lasers (:meth:`jaxfault.rig.Rig.tables`) are constants of the traced grid,
which is then the one relative to the rig, as ``check --rig`` and the verifier judge it (ring
ids at or above the rig's ring count, which the host refuses as another sensor, are not counted
there). The
rig's summary is written into ``detector.json``; the `ring` input then carries the rig's ring
ids (the ring field, or ``Rig.load(path).rings(xyz).ring`` on the host for a sweep without one).
The rig's marks on a single sweep (:mod:`jaxfault.rig.against`) stay on the host.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from jaxfault import CLASSES, DEFAULT_MODEL, __version__
from jaxfault.cli import entry_point
from jaxfault.memory import keep_freed_memory

__all__ = ["export_predictor", "sampling_window"]

ARTIFACT = "detector.jaxexport"
METADATA = "detector.json"


def sampling_window(predictor) -> int:
    """The sampling window, ``n_input * stride`` points; the artifact takes sweeps of any
    size (it pads smaller ones with invalid rows itself)."""
    data = predictor.config.data
    return data.n_input * data.stride


def export_predictor(predictor, out, *, platforms=("cpu", "cuda"), rig=None) -> Path:
    """Serializes `predictor` (a :class:`jaxfault.predict.Predictor`) into folder `out`; returns
    the artifact's path. With `rig` (a :class:`jaxfault.rig.Rig`), its tables are baked in.

    Raises:
      ValueError: the predictor does not use distance sampling, or a rig is given for a model
        that reads no grid.
    """
    import jax  # here, not at import: the CLI's --help needs no JAX
    import jax.numpy as jnp

    from jaxfault.models import make_predict
    from jaxfault.sweep import traced

    data = predictor.config.data
    if data.sampling != "distance":
        raise ValueError("only distance-sampling models can be exported")

    uses_grid = predictor.uses_grid
    if rig is not None and not uses_grid:
        raise ValueError("a rig changes the firing grid, and this model reads none")
    if rig is not None and rig.sectors != data.grid.sectors:
        raise ValueError(f"the rig has {rig.sectors} sectors, the model's grid {data.grid.sectors}")
    tables = None if rig is None else rig.tables()

    # Its own jitted function with the XLA kNN: the predictor's (KD-tree callback, already
    # traced when the predictor has run) cannot be serialized.
    logits_fn = make_predict(predictor.graphdef, knn_method="blocked")

    def detect(xyz, valid, *ring):
        ring = ring[0] if ring else jnp.zeros(xyz.shape[:1], jnp.int32)
        points, sampled, grid = traced(xyz, valid, ring, data, tables)
        extra = (grid[None],) if uses_grid else ()
        logits = logits_fn(predictor.params, predictor.rest, points[None], sampled[None], *extra)
        return jax.nn.softmax(logits, axis=-1)[0]

    (n,) = jax.export.symbolic_shape("n")
    args = (jax.ShapeDtypeStruct((n, 3), jnp.float32), jax.ShapeDtypeStruct((n,), jnp.bool_))
    if uses_grid:
        args += (jax.ShapeDtypeStruct((n,), jnp.int32),)
    exported = jax.export.export(jax.jit(detect), platforms=tuple(platforms))(*args)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    artifact = out / ARTIFACT
    artifact.write_bytes(exported.serialize())
    inputs = {
        "xyz": {"shape": ["N", 3], "dtype": "float32", "unit": "m, sensor frame"},
        "valid": {"shape": ["N"], "dtype": "bool", "meaning": "false for padding rows"},
        "sampling_window": sampling_window(predictor),
    }
    if uses_grid:
        inputs["ring"] = {
            "shape": ["N"],
            "dtype": "int32",
            "meaning": "laser ring, 0 = lowest beam, below 256: the ring field, or "
            "jaxfault.rings.recover_rings(xyz).ring for a sweep without one (a unit tilted "
            "in its sweep's frame: xyz then as Rings.level(xyz) gives it)"
            + ("" if rig is None else " (with the rig baked in: Rig.load(path).rings(xyz).ring)"),
        }
    names = ["xyz", "valid"] + (["ring"] if uses_grid else [])
    meta = {
        "artifact": ARTIFACT,
        "function": f"detect({', '.join(names)}) -> probabilities",
        "inputs": inputs,
        "output": {"shape": [len(CLASSES)], "dtype": "float32", "classes": list(CLASSES)},
        "preprocessing": {
            "box": data.box,
            "min_range": data.min_range,
            "n_input": data.n_input,
            "stride": data.stride,
            "grid_min_range": data.grid_min_range,
            "grid": {"ring_groups": data.grid.ring_groups, "sectors": data.grid.sectors},
        },
        "platforms": list(exported.platforms),
        "calling_convention_version": exported.calling_convention_version,
        "jax_version": jax.__version__,
        "jaxfault_version": __version__,
        "model": predictor.config.model.name,
        "rig": None if rig is None else rig.summary(),
        "usage": f"jax.export.deserialize(open(artifact, 'rb').read()).call({', '.join(names)})",
    }
    (out / METADATA).write_text(json.dumps(meta, indent=2) + "\n")
    return artifact


@entry_point
def main(argv=None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m jaxfault.export",
        description="Export the predictor with jax.export: detect(xyz, valid, ring) -> "
        "probabilities, runnable with JAX alone.",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    parser.add_argument("--model", default=str(DEFAULT_MODEL), help="model or run folder")
    parser.add_argument("--out", default="exported/default", help="output folder")
    parser.add_argument(
        "--platforms", default="cpu,cuda", help="comma-separated lowering platforms"
    )
    parser.add_argument("--rig", help="bake this rig (python -m jaxfault.rig learn) into it")
    args = parser.parse_args(argv)
    keep_freed_memory()
    from jaxfault.predict import load_predictor
    from jaxfault.rig import Rig

    rig = None if args.rig is None else Rig.load(args.rig)
    predictor = load_predictor(args.model)
    path = export_predictor(predictor, args.out, platforms=args.platforms.split(","), rig=rig)
    print(f"wrote {path} ({path.stat().st_size / 1e3:.0f} kB) and {path.with_suffix('.json')}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
