"""Checkpoints for inference: locate one, restore the weights alone.

Training saves orbax checkpoints with one ``state`` item (``params``, ``rest``, ``opt_state``,
``step``) and a ``meta`` item (:mod:`jaxfault.training`). Inference needs the first two only:
:func:`restore_weights` builds the model's abstract shape with ``nnx.eval_shape`` (no weights
are initialised) and restores ``params`` and ``rest`` against it with orbax's partial restore,
so the optimiser state is never read and the optimiser is never imported.
"""

from __future__ import annotations

import os
from pathlib import Path

import jax
import orbax.checkpoint as ocp
from flax import nnx

from jaxfault.config import ModelConfig
from jaxfault.models import create_model, split_model

__all__ = ["locate_checkpoint", "restore_weights", "step_folder"]


def locate_checkpoint(path: str | os.PathLike) -> tuple[Path, Path]:
    """``(config.json, checkpoint folder)`` of a run directory (its best checkpoint), a
    checkpoint manager folder, one step folder inside it, or a shipped model folder.

    Raises:
      FileNotFoundError: `path` does not exist or holds no config.json.
    """
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"no model at {path}: the path does not exist")
    if (path / "checkpoints" / "best").is_dir():
        return path / "config.json", path / "checkpoints" / "best"
    if (path / "checkpoint").is_dir():
        return path / "config.json", path / "checkpoint"
    for parent in (path, *path.parents[:3]):
        if (parent / "config.json").is_file():
            return parent / "config.json", path
    raise FileNotFoundError(f"no config.json found for the checkpoint at {path}")


def step_folder(checkpoint_dir: str | os.PathLike) -> Path:
    """The newest step folder of a manager folder, or the folder itself if it is a step."""
    path = Path(checkpoint_dir).resolve()
    if (path / "state").is_dir():
        return path
    steps = sorted((p for p in path.iterdir() if p.name.isdigit()), key=lambda p: int(p.name))
    if not steps:
        raise FileNotFoundError(f"no checkpoint in {path}")
    return steps[-1]


def restore_weights(checkpoint_dir: str | os.PathLike, model: ModelConfig):
    """``(graphdef, params, rest, meta)`` of the model `model` from a checkpoint; the
    optimiser state stays on disk.

    Raises:
      FileNotFoundError: no checkpoint in `checkpoint_dir`.
    """
    step_dir = step_folder(checkpoint_dir)
    abstract = nnx.eval_shape(lambda: create_model(model, rngs=nnx.Rngs(0)))
    graphdef, params, rest = split_model(abstract)
    target = {"params": params, "rest": rest}
    target = jax.tree.map(lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype), target)
    device = jax.sharding.SingleDeviceSharding(jax.local_devices()[0])
    restore_args = jax.tree.map(lambda _: ocp.ArrayRestoreArgs(sharding=device), target)
    with ocp.Checkpointer(ocp.CompositeCheckpointHandler()) as ckpt:
        restored = ckpt.restore(
            step_dir,
            args=ocp.args.Composite(
                state=ocp.args.PyTreeRestore(
                    item=target, restore_args=restore_args, partial_restore=True
                ),
                meta=ocp.args.JsonRestore(),
            ),
        )
    state = restored["state"]
    return graphdef, state["params"], state["rest"], restored["meta"]
