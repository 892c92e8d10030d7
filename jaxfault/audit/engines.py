"""Where an audit's recordings run: this machine (:func:`run_local`) or a Ray cluster
(:func:`run_ray`).

Both take the recordings still to audit as ``(position, LOG)`` pairs and hand each finished
part's bytes to ``on_part(position, data)`` in this process, in the order they finish; the
caller writes them (:func:`jaxfault.audit.parts.write_atomic`). Every worker is an
:class:`jaxfault.audit.worker.Auditor`: it loads the model once and audits recording after
recording.

* Local, one worker: this process, with a progress bar over frames. Local, N workers: a
  pool of spawned processes, each with its own Auditor (:func:`jaxfault.pool.spawn_pool`:
  Ctrl-C or SIGTERM terminate them, and they exit if the audit is killed outright), with a
  bar over recordings.
* Ray: ``ray.data`` over the list of recordings, one block each, ``map_batches`` on a fixed
  pool of N actors (``ActorPoolStrategy(size=N)``, one CPU each); the thread limit goes in
  the actors' ``runtime_env``, so it is set before they import JAX.

Held to one core (`one_core`), every worker also pins itself to a CPU no other worker holds
(:func:`jaxfault.audit.worker.pin_to_a_free_cpu`); a one-worker local audit gives this process
its CPUs back at the end.
"""

from __future__ import annotations

import inspect
import logging
import os
import warnings
from collections.abc import Callable, Sequence
from concurrent.futures import as_completed
from pathlib import Path

from jaxfault.audit.worker import (
    Auditor,
    AuditSettings,
    apply_thread_env,
    pin_to_a_free_cpu,
    thread_env,
    unpin,
)
from jaxfault.pool import spawn_pool

__all__ = ["RAY_MISSING", "RayAuditor", "run_local", "run_ray"]

logger = logging.getLogger(__name__)

RAY_MISSING = "--engine ray needs Ray: pip install -e '.[fleet]' (or pip install 'ray[data]>=2.9')"

OnPart = Callable[[int, bytes], None]


def _bar(total: int | None, unit: str, progress: bool):
    from tqdm import tqdm

    return tqdm(total=total, unit=unit, disable=not progress, dynamic_ncols=True, leave=True)


def run_local(
    todo: Sequence[tuple[int, str]],
    settings: AuditSettings,
    on_part: OnPart,
    *,
    workers: int = 1,
    one_core: bool = False,
    progress: bool = True,
) -> None:
    """Audits `todo` on this machine: in this process (`workers` 1) or in a pool of
    `workers` processes; `one_core` holds each to one core's threads."""
    if not todo:
        return
    if workers == 1:
        apply_thread_env(one_core)
        cpus = os.sched_getaffinity(0) if one_core and hasattr(os, "sched_getaffinity") else None
        if cpus is not None:
            pin_to_a_free_cpu()  # this process, for the audit only
        try:
            auditor = Auditor(settings)
            with _bar(None, "frame", progress) as bar:
                for number, (position, log) in enumerate(todo, 1):
                    bar.set_description(f"recording {number}/{len(todo)} {Path(log).name}")
                    on_part(position, auditor.audit(log, on_frame=bar.update))
        finally:
            if cpus is not None:
                unpin(cpus)
        return
    # Spawned (no JAX state inherited from a fork); Ctrl-C or SIGTERM stop the workers.
    with (
        spawn_pool(workers, _start_worker, (settings, one_core)) as pool,
        _bar(len(todo), "recording", progress) as bar,
    ):
        futures = {pool.submit(_audit_in_worker, log): position for position, log in todo}
        for future in as_completed(futures):
            on_part(futures[future], future.result())
            bar.update()


_WORKER: Auditor | None = None  # a pool process's Auditor


def _start_worker(settings: AuditSettings, one_core: bool) -> None:
    global _WORKER
    apply_thread_env(one_core)  # before the Auditor imports JAX
    if one_core:
        pin_to_a_free_cpu()
    _WORKER = Auditor(settings)


def _audit_in_worker(log: str) -> bytes:
    return _WORKER.audit(log)


class RayAuditor:
    """A Ray Data actor: an :class:`Auditor` made once, then a batch of ``(position, log)``
    rows in, a batch of ``(position, part)`` rows out."""

    def __init__(self, settings: AuditSettings, one_core: bool = False):
        if one_core:  # the thread limit is in the actor's environment already
            pin_to_a_free_cpu()
        self.auditor = Auditor(settings)

    def __call__(self, batch):
        import pyarrow as pa

        positions = batch["position"].to_pylist()
        parts = [self.auditor.audit(log) for log in batch["log"].to_pylist()]
        positions = pa.array(positions, pa.int64())
        return pa.table({"position": positions, "part": pa.array(parts, pa.large_binary())})


def run_ray(
    todo: Sequence[tuple[int, str]],
    settings: AuditSettings,
    on_part: OnPart,
    *,
    workers: int = 1,
    one_core: bool = False,
    progress: bool = True,
    address: str | None = None,
) -> None:
    """Audits `todo` on a Ray cluster: the one at `address` (``auto``,
    ``ray://host:10001``), else the session this process already has, else a local one
    started here (and stopped at the end). Each of the `workers` actors takes one CPU.

    The LOG paths must be readable where the actors run (a shared file system on a cluster)
    and ``jaxfault`` installed there; the parts come back to this process.

    Raises:
      ValueError: Ray is not installed (:data:`RAY_MISSING`).
    """
    if not todo:
        return
    try:
        import ray
        import ray.data
    except ImportError:
        raise ValueError(RAY_MISSING) from None
    started = False
    if not ray.is_initialized():
        options = {"address": address, "logging_level": logging.WARNING}
        if address is None:
            options["include_dashboard"] = False
        with warnings.catch_warnings():
            # JAX warns of any os.fork() once it is imported; Ray forks only to exec its own
            # processes, which run no JAX of this one.
            warnings.filterwarnings("ignore", "os.fork", RuntimeWarning)
            ray.init(**options)
        started = True
    elif address is not None:
        logger.info("Ray is already initialised here; --address %s is not used", address)
    try:
        context = ray.data.DataContext.get_current()
        context.enable_progress_bars = False  # ours counts recordings
        items = [{"position": position, "log": log} for position, log in todo]
        blocks = "override_num_blocks"  # Ray >= 2.10; "parallelism" before
        if blocks not in inspect.signature(ray.data.from_items).parameters:
            blocks = "parallelism"
        dataset = ray.data.from_items(items, **{blocks: len(items)})
        dataset = dataset.map_batches(
            RayAuditor, batch_size=1, batch_format="pyarrow",
            compute=ray.data.ActorPoolStrategy(size=workers), num_cpus=1,
            fn_constructor_kwargs={"settings": settings, "one_core": one_core},
            runtime_env={"env_vars": thread_env(one_core)},
        )  # fmt: skip
        with _bar(len(todo), "recording", progress) as bar:
            for batch in dataset.iter_batches(batch_size=None, batch_format="pyarrow"):
                for position, part in zip(
                    batch["position"].to_pylist(), batch["part"].to_pylist(), strict=True
                ):
                    on_part(position, part)
                    bar.update()
    finally:
        if started:
            ray.shutdown()
