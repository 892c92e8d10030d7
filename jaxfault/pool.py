"""A pool of spawned worker processes that stops with its parent.

:func:`spawn_pool` is a ``ProcessPoolExecutor`` whose workers are spawned (JAX is
multithreaded: never fork it). Inside it, SIGTERM raises ``SystemExit`` in the parent, so that
Ctrl-C or SIGTERM cancels the tasks not started and terminates the workers (left alone, the
pool would wait for every queued task, or SIGTERM would orphan them), and a worker whose parent
is gone (killed outright, say) exits by itself instead of finishing its task as an orphan.
"""

from __future__ import annotations

import contextlib
import multiprocessing
import os
import signal
import threading
import time
from collections.abc import Callable, Iterator
from concurrent.futures import ProcessPoolExecutor

__all__ = ["spawn_pool"]


@contextlib.contextmanager
def spawn_pool(
    workers: int, initializer: Callable[..., object] | None = None, initargs: tuple = ()
) -> Iterator[ProcessPoolExecutor]:
    """A process pool that stops with its parent (module docstring).

    Args:
      workers: the number of spawned processes.
      initializer: run first in each worker with `initargs`; a module-level function (a
        spawned worker gets it by pickling), or None.
      initargs: its arguments.

    Yields:
      The ``ProcessPoolExecutor``; leaving the block by Ctrl-C or SIGTERM cancels its queued
      tasks and terminates its workers.
    """
    context = multiprocessing.get_context("spawn")
    with (
        _exit_on_sigterm(),
        ProcessPoolExecutor(
            workers,
            mp_context=context,
            initializer=_init_worker,
            initargs=(os.getpid(), initializer, initargs),
        ) as pool,
    ):
        try:
            yield pool
        except (KeyboardInterrupt, SystemExit):
            _terminate_workers(pool)
            raise


@contextlib.contextmanager
def _exit_on_sigterm():
    """Inside, SIGTERM raises SystemExit(143) in this process, so that the pool's owner stops
    its workers on the way out. A no-op off the main thread, where no signal handler can be
    set."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def stop(signum, frame):
        raise SystemExit(128 + signum)

    previous = signal.signal(signal.SIGTERM, stop)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def _terminate_workers(pool: ProcessPoolExecutor) -> None:
    """Cancels the tasks not started and terminates the workers: leaving the pool would wait
    for every queued task."""
    # ProcessPoolExecutor has no public way to end running tasks before Python 3.14's
    # terminate_workers(); its processes are in _processes until shutdown.
    processes = list((getattr(pool, "_processes", None) or {}).values())
    pool.shutdown(wait=False, cancel_futures=True)
    for process in processes:
        process.terminate()


def _init_worker(parent: int, initializer: Callable[..., object] | None, initargs: tuple) -> None:
    """Worker initializer: a thread that exits the worker when `parent` is no longer its
    parent (started first: the caller's initializer may take seconds, loading a model), then
    the caller's."""

    def watch():
        while os.getppid() == parent:
            time.sleep(0.5)
        os._exit(1)

    threading.Thread(target=watch, daemon=True, name="exit-with-parent").start()
    if initializer is not None:
        initializer(*initargs)
