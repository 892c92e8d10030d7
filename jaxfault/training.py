"""Training: config, train state, the jitted steps, data parallelism, checkpoints, resumption.

``train_and_evaluate(config, workdir)`` builds the dataset when the cache lacks it, trains with
Adam on all local devices (batch sharded over a one-axis ``data`` mesh, state replicated),
validates every epoch, keeps the latest and the best-by-validation-accuracy checkpoints with
orbax, and writes ``metrics.jsonl`` and TensorBoard event files. A run killed at any moment
restarts from its last checkpoint (end of an epoch) and reproduces the uninterrupted run's
metrics: the epoch order comes from ``(seed, epoch)`` and every step key from
``fold_in(key, step)``.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import logging
import os
import sys
import time
import typing
from pathlib import Path
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax
import orbax.checkpoint as ocp
from flax import nnx
from jax.sharding import Mesh, NamedSharding
from jax.sharding import PartitionSpec as P
from tqdm import tqdm

import jaxfault
from jaxfault.checkpoint import locate_checkpoint, restore_weights
from jaxfault.config import (
    RESUMABLE_FIELDS,
    AugmentConfig,
    TrainConfig,
    differing_text,
    load_config,
)
from jaxfault.data import build_dataset, load_split
from jaxfault.models import create_model, param_count, split_model

__all__ = [
    "AugmentConfig",
    "make_eval_logits",
    "make_train_step",
    "TrainConfig",
    "TrainState",
    "load_config",
    "train_and_evaluate",
    "train_step",
]

logger = logging.getLogger(__name__)


class TrainState(NamedTuple):
    params: typing.Any
    rest: typing.Any
    opt_state: typing.Any
    step: jax.Array


# --- the jitted steps -----------------------------------------------------------------------


def augment(points, valid, key, config: AugmentConfig):
    """Random rotation about z, translation and jitter of a batch (B, N, 3); padding stays 0."""
    b = points.shape[0]
    k_rot, k_shift, k_jit = jax.random.split(key, 3)
    angle = jnp.radians(config.rotation_deg) * jax.random.uniform(
        k_rot, (b,), minval=-1.0, maxval=1.0
    )
    c, s = jnp.cos(angle)[:, None], jnp.sin(angle)[:, None]
    x, y, z = points[..., 0], points[..., 1], points[..., 2]
    rotated = jnp.stack([c * x - s * y, s * x + c * y, z], axis=-1)
    shift = jax.random.normal(k_shift, (b, 1, 3)) * jnp.asarray(config.translation)[None, None]
    noise = config.jitter * jax.random.normal(k_jit, points.shape)
    return jnp.where(valid[..., None], rotated + shift + noise, 0.0)


def train_step(
    state: TrainState, batch: dict, key: jax.Array, *, graphdef, tx, augment_config: AugmentConfig
):
    """One Adam step on cross-entropy; returns the new state and flat scalar measurements."""
    step_key = jax.random.fold_in(key, state.step)
    k_aug, k_model = jax.random.split(step_key)
    points = augment(batch["points"], batch["valid"], k_aug, augment_config)

    def loss_fn(params, rest):
        model = nnx.merge(graphdef, params, rest, copy=True)  # copy: BatchNorm under jax.grad
        logits = model(points, batch["valid"], batch["grid"], key=k_model)
        loss = optax.softmax_cross_entropy_with_integer_labels(logits, batch["label"]).mean()
        return loss, (logits, nnx.state(model, nnx.Not(nnx.Param)))

    (loss, (logits, rest)), grads = jax.value_and_grad(loss_fn, has_aux=True)(
        state.params, state.rest
    )
    updates, opt_state = tx.update(grads, state.opt_state, state.params)
    params = optax.apply_updates(state.params, updates)
    accuracy = jnp.mean(jnp.argmax(logits, -1) == batch["label"])
    measurements = {"loss": loss, "accuracy": accuracy, "grad_norm": optax.tree.norm(grads)}
    return TrainState(params, rest, opt_state, state.step + 1), measurements


def eval_logits(params, rest, points, valid, grid, *, graphdef):
    return nnx.merge(graphdef, params, rest)(points, valid, grid)


# --- the loop -------------------------------------------------------------------------------


def _mesh() -> Mesh:
    return Mesh(np.array(jax.devices()), ("data",))


def _batches(n: int, batch: int, rng: np.random.Generator | None):
    order = np.arange(n) if rng is None else rng.permutation(n)
    usable = n - n % batch if rng is not None else n  # training drops the ragged tail
    for i in range(0, usable, batch):
        yield order[i : i + batch]


def predict_split(logits_fn, params, rest, data: dict, batch_size: int, sharding) -> np.ndarray:
    """Logits (M, 4) of every example, padding the last batch with invalid clouds."""
    n = len(data["label"])
    out = []
    for idx in _batches(n, batch_size, None):
        arrays = [data[k][idx] for k in ("points", "valid", "grid")]
        pad = batch_size - len(idx)
        if pad:
            arrays = [np.concatenate([a, np.zeros((pad, *a.shape[1:]), a.dtype)]) for a in arrays]
        logits = logits_fn(params, rest, *(jax.device_put(a, sharding) for a in arrays))
        out.append(np.asarray(logits)[: len(idx)])
    return np.concatenate(out)


def _check_workdir(workdir: Path, config: TrainConfig) -> None:
    """ValueError where `workdir` holds a run of another configuration; writes nothing."""
    record = workdir / "config.json"
    if record.exists():
        found = json.loads(record.read_text())
        strip = lambda c: {k: v for k, v in c.items() if k not in RESUMABLE_FIELDS}  # noqa: E731
        shown = differing_text(strip(found), strip(config.to_json()))
        if shown:
            raise ValueError(
                f"{workdir} holds a run with a different configuration (differing: {shown}); "
                f"resume it with the same config (only {', '.join(RESUMABLE_FIELDS)} may "
                f"change) or use another --workdir"
            )


def _record_config(workdir: Path, config: TrainConfig) -> None:
    """Writes the run's config.json, once its inputs are known good."""
    workdir.mkdir(parents=True, exist_ok=True)
    record = workdir / "config.json"
    tmp = record.with_suffix(".tmp")
    tmp.write_text(json.dumps(config.to_json(), indent=2, sort_keys=True))
    os.replace(tmp, record)


def checkpoint_managers(workdir: Path):
    options = ocp.CheckpointManagerOptions(max_to_keep=1, create=True)
    best = ocp.CheckpointManagerOptions(
        max_to_keep=1, create=True, best_fn=lambda m: m["val_accuracy"], best_mode="max"
    )
    root = workdir.resolve() / "checkpoints"
    return (
        ocp.CheckpointManager(root / "latest", options=options),
        ocp.CheckpointManager(root / "best", options=best),
    )


def init_state(config: TrainConfig, tx):
    model = create_model(config.model, rngs=nnx.Rngs(config.seed))
    graphdef, params, rest = split_model(model)
    state = TrainState(params, rest, tx.init(params), jnp.zeros((), jnp.int32))
    return graphdef, state, param_count(model)


def _read_metrics(path: Path, up_to_step: int) -> list[dict]:
    if not path.exists():
        return []
    rows = [json.loads(line) for line in path.read_text().splitlines() if line.strip()]
    return [r for r in rows if r["step"] <= up_to_step]


def make_train_step(graphdef, tx, config: TrainConfig, mesh: Mesh):
    """:func:`train_step` jitted for `mesh`: the batch sharded over its ``data`` axis, the
    state replicated and donated. ``step(state, batch, key) -> (state, measurements)``."""
    batch, replicated = NamedSharding(mesh, P("data")), NamedSharding(mesh, P())
    return jax.jit(
        functools.partial(train_step, graphdef=graphdef, tx=tx, augment_config=config.augment),
        in_shardings=(replicated, batch, replicated),
        out_shardings=(replicated, replicated),
        donate_argnums=(0,),
    )


def make_eval_logits(graphdef, mesh: Mesh):
    """:func:`eval_logits` jitted for `mesh`: ``(params, rest, points, valid, grid) ->
    logits``, batch sharded."""
    batch, replicated = NamedSharding(mesh, P("data")), NamedSharding(mesh, P())
    return jax.jit(
        functools.partial(eval_logits, graphdef=graphdef),
        in_shardings=(replicated, replicated, batch, batch, batch),
        out_shardings=batch,
    )


def _check_batches(config: TrainConfig, mesh: Mesh, n_train: int) -> int:
    """Steps per epoch, after checking that the batches fit the devices and the data."""
    n_dev = mesh.devices.size
    for name, size in (
        ("batch_size", config.batch_size),
        ("eval_batch_size", config.eval_batch_size),
    ):
        if size % n_dev:
            raise ValueError(f"{name} {size} is not divisible by the {n_dev} devices")
    steps_per_epoch = n_train // config.batch_size
    if steps_per_epoch == 0:
        raise ValueError(
            f"the train split has {n_train} examples, fewer than one batch of {config.batch_size}"
        )
    return steps_per_epoch


def _restore_or_init(config: TrainConfig, tx, latest, replicated):
    """``(graphdef, state, n_params, first epoch)``: the last checkpoint of the run if there
    is one, else fresh weights (or the weights of ``config.init``) and optimiser state."""
    graphdef, state, n_params = init_state(config, tx)
    state = jax.device_put(state, replicated)
    if latest.latest_step() is not None:
        abstract = jax.tree.map(ocp.utils.to_shape_dtype_struct, state)
        restored = latest.restore(
            latest.latest_step(),
            args=ocp.args.Composite(
                state=ocp.args.StandardRestore(dict(abstract._asdict())),
                meta=ocp.args.JsonRestore(),
            ),
        )
        state = jax.device_put(TrainState(**restored["state"]), replicated)
        start_epoch = restored["meta"]["epoch"] + 1
        logger.info("resumed from step %d (epoch %d)", int(state.step), start_epoch)
        return graphdef, state, n_params, start_epoch
    if config.init is not None:
        params, rest = init_weights(config.init, config)
        state = jax.device_put(state._replace(params=params, rest=rest), replicated)
        logger.info("fine-tuning from the weights of %s (fresh optimiser state)", config.init)
    return graphdef, state, n_params, 0


def _train_epoch(state, train, step_fn, key, epoch, config, total, sharding, bar):
    """One pass over the shuffled train split (stopping at `total` steps); returns
    ``(state, mean measurements, seconds per phase, finished)``, `finished` False when `total`
    cut it short. The phases: ``data`` (a batch gathered and put on the devices) and ``step``
    (the jitted step, until its measurements are on the host)."""
    rng = np.random.default_rng([config.seed, epoch])
    sums, count, seconds = {}, 0, {"data": 0.0, "step": 0.0}
    for idx in _batches(len(train["label"]), config.batch_size, rng):
        if int(state.step) >= total:
            return state, {}, seconds, False
        start = time.perf_counter()
        batch = {k: jax.device_put(train[k][idx], sharding) for k in ("points", "valid", "grid")}
        batch["label"] = jax.device_put(train["label"][idx].astype(np.int32), sharding)
        between = time.perf_counter()
        state, measured = step_fn(state, batch, key)
        for k, v in measured.items():
            sums[k] = sums.get(k, 0.0) + float(v)
        seconds["data"] += between - start
        seconds["step"] += time.perf_counter() - between
        count += 1
        bar.update(1)
        bar.set_postfix(loss=f"{float(measured['loss']):.3f}", epoch=epoch)
    return state, {k: v / max(count, 1) for k, v in sums.items()}, seconds, True


def _record(result: dict, metrics_path: Path, writer) -> None:
    with metrics_path.open("a") as f:
        f.write(json.dumps(result) + "\n")
    if writer is not None:
        for k, v in result.items():
            if k not in ("step", "epoch"):
                writer.add_scalar(k, v, result["step"])
        writer.flush()


def _save(latest, best, state, epoch: int, val_acc: float, n_params: int) -> None:
    host = jax.device_get(state)
    items = dict(
        state=ocp.args.StandardSave(dict(host._asdict())),
        meta=ocp.args.JsonSave(
            {
                "epoch": epoch,
                "val_accuracy": val_acc,
                "params": n_params,
                "version": jaxfault.__version__,
            }
        ),
    )
    latest.save(int(state.step), args=ocp.args.Composite(**items))
    best.save(int(state.step), args=ocp.args.Composite(**items), metrics={"val_accuracy": val_acc})
    latest.wait_until_finished()
    best.wait_until_finished()


def train_and_evaluate(
    config: TrainConfig, workdir: str | os.PathLike, *, progress: bool = True
) -> dict:
    """Trains (or resumes) a run in `workdir`; returns the final validation metrics.

    Phases: check the workdir, build (or resume) the dataset, record the config once the
    inputs are validated, restore or initialise the state, then per epoch: train, evaluate on
    the validation split, record, checkpoint.
    """
    if config.distributed:
        jax.distributed.initialize()
    workdir = Path(workdir)
    resuming = any((workdir / "checkpoints" / "latest").glob("[0-9]*"))
    if config.init is not None and not resuming:
        _init_checkpoint(config.init, config)  # before the dataset build, not after it
    _check_workdir(workdir, config)
    data_dir = Path(config.data_dir) if config.data_dir else workdir / "data"
    if not (data_dir / "manifest.json").exists():
        logger.info("building the dataset in %s", data_dir)
    build_dataset(data_dir, config.data, workers=config.build_workers, progress=progress)
    train, val = load_split(data_dir, "train"), load_split(data_dir, "val")

    mesh = _mesh()
    steps_per_epoch = _check_batches(config, mesh, len(train["label"]))
    _record_config(workdir, config)  # after the inputs are validated: a failed start leaves none
    batch_sharding = NamedSharding(mesh, P("data"))
    tx = make_optimizer(config, -(-len(train["label"]) // config.batch_size))
    latest, best = checkpoint_managers(workdir)
    graphdef, state, n_params, epoch = _restore_or_init(
        config, tx, latest, NamedSharding(mesh, P())
    )
    step_fn = make_train_step(graphdef, tx, config, mesh)
    logits_fn = make_eval_logits(graphdef, mesh)

    key = jax.random.key(config.seed)
    metrics_path = workdir / "metrics.jsonl"
    history = _read_metrics(metrics_path, int(state.step))
    metrics_path.write_text("".join(json.dumps(r) + "\n" for r in history))
    writer = _tensorboard(workdir)
    total = config.epochs * steps_per_epoch
    if config.max_steps is not None:
        total = min(total, config.max_steps)
    bar = tqdm(
        total=total,
        initial=int(state.step),
        unit="step",
        desc="train",
        disable=not progress,
        file=sys.stderr,
    )
    result = history[-1] if history else {}
    while epoch < config.epochs and int(state.step) < total:
        started = time.perf_counter()
        state, means, seconds, finished = _train_epoch(
            state, train, step_fn, key, epoch, config, total, batch_sharding, bar
        )
        if not finished:  # max_steps ended the run inside an epoch: nothing to record
            break
        evaluating = time.perf_counter()
        val_logits = predict_split(
            logits_fn, state.params, state.rest, val, config.eval_batch_size, batch_sharding
        )
        val_acc = float(np.mean(np.argmax(val_logits, -1) == val["label"]))
        result = {
            "step": int(state.step),
            "epoch": epoch,
            **{f"train_{k}": v for k, v in means.items()},
            "val_accuracy": val_acc,
            "epoch_seconds": time.perf_counter() - started,
            # Where the epoch went (wall seconds): batches to the devices, train steps,
            # validation; the first epoch's step time includes the compilation.
            "data_seconds": seconds["data"],
            "step_seconds": seconds["step"],
            "val_seconds": time.perf_counter() - evaluating,
        }
        _record(result, metrics_path, writer)
        _save(latest, best, state, epoch, val_acc, n_params)
        epoch += 1
    bar.close()
    if writer is not None:
        writer.close()
    latest.close()
    best.close()
    return result


def _tensorboard(workdir: Path):
    try:
        from tensorboardX import SummaryWriter
    except ImportError:  # optional: metrics.jsonl is always written
        return None
    return SummaryWriter(str(workdir / "tensorboard"))


def make_optimizer(config: TrainConfig, steps_per_epoch: int) -> optax.GradientTransformation:
    """Adam at ``learning_rate``: constant (the paper's), or ``cosine``: a linear warm-up over
    ``warmup_epochs`` then a cosine decay to 1 % of it at the end of ``epochs``."""
    if config.lr_schedule == "constant":
        return optax.adam(config.learning_rate)
    if config.lr_schedule != "cosine":
        raise ValueError(f"lr_schedule must be constant or cosine, got {config.lr_schedule!r}")
    total = max(1, config.epochs * steps_per_epoch)
    warmup = min(int(config.warmup_epochs * steps_per_epoch), total - 1)
    schedule = optax.warmup_cosine_decay_schedule(
        init_value=config.learning_rate * (0.1 if warmup else 1.0),
        peak_value=config.learning_rate,
        warmup_steps=warmup,
        decay_steps=total,
        end_value=config.learning_rate * 0.01,
    )
    return optax.adam(schedule)


def init_weights(path: str | os.PathLike, config: TrainConfig):
    """``(params, rest)`` of the checkpoint at `path` for fine-tuning a run of `config`.

    Raises:
      FileNotFoundError: nothing restorable at `path`.
      ValueError: the checkpoint's model config differs from ``config.model``.
    """
    _, params, rest, _ = restore_weights(_init_checkpoint(path, config), config.model)
    return params, rest


def _init_checkpoint(path: str | os.PathLike, config: TrainConfig) -> Path:
    """The checkpoint folder at `path` after checking, without reading weights, that it
    exists and holds the model of `config` (what :func:`init_weights` raises)."""
    try:
        config_path, checkpoint = locate_checkpoint(path)
    except FileNotFoundError as exc:
        raise FileNotFoundError(f"--init: {exc}") from exc
    found = json.loads(config_path.read_text()).get("model")
    wanted = json.loads(json.dumps(dataclasses.asdict(config.model)))
    if found != wanted:
        diff = sorted(k for k in wanted if found is None or found.get(k) != wanted.get(k))
        raise ValueError(
            f"--init {path}: its model config differs from this run's in {diff}; fine-tuning "
            "needs the same architecture"
        )
    return checkpoint
