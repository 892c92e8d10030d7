"""An audit worker: the model loaded once, then each recording through its own verifier.

:class:`Auditor` is what every engine runs, in this process, in a process pool or in a Ray
actor: :meth:`Auditor.audit` reads one recording frame by frame, in order, through a fresh
:class:`jaxfault.monitor.Verifier` (the detector loop of the stream command,
:func:`jaxfault.monitor.run.steps`), and returns the recording's part
(:mod:`jaxfault.audit.parts`) as bytes. Whatever the engine, the same settings give the same
frame rows (the latency aside): nothing here draws a random number, and a simulated drive
comes from its LOG's seed.

A worker held to one core (``--one-core``) is pinned to one CPU (:func:`pin_to_a_free_cpu`):
JAX runs a sweep's device work on its own threads while the host measures the sweep, so
thread counts alone leave a "one-core" worker on about 1.5 cores where one is free.
:func:`thread_env` is the environment that keeps its thread pools from crowding that CPU: XLA's
CPU client without its Eigen thread pool and one intra-op thread, and one OpenMP / OpenBLAS /
MKL thread. XLA reads it when JAX starts its backend, so it is set before a worker imports JAX
(a Ray actor's ``runtime_env``, a pool process's initializer, the audit command's start).
"""

from __future__ import annotations

import dataclasses
import hashlib
import logging
import os
import socket
import time
from collections.abc import Callable
from pathlib import Path

from jaxfault.audit.logs import (
    Recording,
    elevations_for,
    is_capture,
    open_frames,
    parse_log,
)
from jaxfault.config import VerifierConfig

__all__ = [
    "AuditSettings",
    "Auditor",
    "apply_thread_env",
    "pin_to_a_free_cpu",
    "thread_env",
    "unpin",
]

logger = logging.getLogger(__name__)

ONE_CORE_XLA_FLAGS = "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1"
BLAS_THREADS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")


@dataclasses.dataclass(frozen=True)
class AuditSettings:
    """What an audit judges its recordings with (the same for every recording).

    Attributes:
      model: the model folder, or None to skip the model stage.
      config: the verifier's thresholds.
      rig: a rig file (``python -m jaxfault.rig learn``) for every recording, or None (each
        verifier learns one from its first `learn_rig` frames called normal).
      sensor: a catalogue key: the sensor simulated or decoded from a pcap, and the elevation
        table for sweeps without rings (as the stream command's ``--sensor``); None:
        ``hdl32e`` for a pcap or a simulated drive.
      topic: a bag's PointCloud2 topic, for bags with several.
      learn_rig: without `rig`, how many frames called normal a verifier learns its rig from.
    """

    model: str | None
    config: VerifierConfig = VerifierConfig()
    rig: str | None = None
    sensor: str | None = None
    topic: str | None = None
    learn_rig: int = 10

    def fingerprint(self) -> dict:
        """What a part records of the settings it was made with (a resumed audit must use
        the same): the model's resolved path, every threshold, the rig file's hash."""
        rig = None
        if self.rig is not None:
            rig = hashlib.sha256(Path(self.rig).read_bytes()).hexdigest()[:16]
        return {
            "model": None if self.model is None else str(Path(self.model).resolve()),
            "config": dataclasses.asdict(self.config),
            "rig": rig,
            "sensor": self.sensor,
            "topic": self.topic,
            "learn_rig": self.learn_rig,
        }


def thread_env(one_core: bool) -> dict[str, str]:
    """The environment variables that hold a worker to one core's threads (none when
    `one_core` is false); XLA flags already set in this process's environment are kept."""
    if not one_core:
        return {}
    flags = os.environ.get("XLA_FLAGS", "")
    if ONE_CORE_XLA_FLAGS not in flags:
        flags = " ".join(f for f in (flags, ONE_CORE_XLA_FLAGS) if f)
    return {"XLA_FLAGS": flags, **dict.fromkeys(BLAS_THREADS, "1")}


def _thread_env_set() -> bool:
    return all(os.environ.get(key) == value for key, value in thread_env(True).items())


def apply_thread_env(one_core: bool) -> bool:
    """Sets :func:`thread_env` in this process's environment, if JAX has not started yet;
    returns whether the limit holds (False, with a warning, when it came too late)."""
    if not one_core:
        return True
    import sys

    if _thread_env_set():  # already, before JAX started (the audit command sets it first)
        return True
    if "jax" in sys.modules:
        logger.warning("JAX was imported before the thread limit was set: it is not applied")
        return False
    os.environ.update(thread_env(True))
    return True


_CPU_LOCKS: dict[int, object] = {}  # CPU -> the open lock file this process holds it by


def pin_to_a_free_cpu() -> int | None:
    """Pins every thread of this process (and the threads it starts later) to one CPU of
    those it may run on: the first that no other pinned audit worker on this machine holds
    (a lock file per CPU in the temporary folder, held while the process lives or until
    :func:`unpin`). Returns the CPU, or None (nothing changed) where every CPU is held or the
    platform cannot pin."""
    if not hasattr(os, "sched_setaffinity"):
        return None
    import fcntl
    import tempfile

    for cpu in sorted(os.sched_getaffinity(0)):
        if cpu in _CPU_LOCKS:
            return cpu
        handle = open(Path(tempfile.gettempdir()) / f"jaxfault-cpu-{cpu}.lock", "a")  # noqa: SIM115
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            handle.close()
            continue
        _CPU_LOCKS[cpu] = handle
        _set_affinity({cpu})
        return cpu
    logger.warning("every CPU is held by another pinned worker: this one is not pinned")
    return None


def unpin(cpus: set[int]) -> None:
    """Gives this process's threads `cpus` again and releases the CPUs it held."""
    _set_affinity(cpus)
    for handle in _CPU_LOCKS.values():
        handle.close()  # closing the file releases its lock
    _CPU_LOCKS.clear()


def _set_affinity(cpus: set[int]) -> None:
    for task in os.listdir("/proc/self/task"):  # the threads already started (JAX's pools)
        try:
            os.sched_setaffinity(int(task), cpus)
        except OSError:  # a thread that ended meanwhile
            pass


class Auditor:
    """Loads the model once (compiled for its input shape); :meth:`audit` runs recordings.

    Args:
      settings: the audit's settings.
    """

    def __init__(self, settings: AuditSettings):
        from jaxfault.memory import keep_freed_memory

        keep_freed_memory()  # as every jaxfault command does, in every worker process
        self.settings = settings
        self.fingerprint = settings.fingerprint()
        self.one_core = _thread_env_set()  # what the summary reports of this worker's threads
        self.predictor = None
        if settings.model is not None:
            from jaxfault.predict import load_predictor

            self.predictor = load_predictor(settings.model)
            self.predictor.warmup()

    def verifier(self, recording: Recording):
        """A fresh verifier for one recording (its own state, its own learnt rig)."""
        from jaxfault.monitor.verifier import Verifier

        settings = self.settings
        rig = None
        if settings.rig is not None:
            from jaxfault.rig import Rig

            sensor = settings.sensor if is_capture(recording) else None
            rig = Rig.load(settings.rig, sensor=sensor)
        return Verifier(
            self.predictor, settings.config, rig=rig, learn_rig=settings.learn_rig,
            elevations_deg=elevations_for(recording, settings.sensor),
        )  # fmt: skip

    def audit(self, log: str, on_frame: Callable[[], None] | None = None) -> bytes:
        """One recording, frame by frame, in order: its part's bytes.

        A recording that cannot be read, or stops being readable (a missing path, a corrupt
        or truncated file), is not an error of the audit: its part keeps the frames read
        before and names the error. With ``JAXFAULT_DEBUG=1`` the error is raised instead.

        Args:
          log: the LOG (:func:`jaxfault.audit.logs.parse_log`).
          on_frame: called after each frame (a progress bar).
        """
        from jaxfault.audit.parts import encode_part
        from jaxfault.audit.tables import (
            EpisodeTracker,
            WorstFrame,
            error_row,
            frame_row,
            frames_table,
        )
        from jaxfault.monitor.run import Tally, steps

        recording = parse_log(log)
        started_at, start = time.time(), time.perf_counter()
        rows, episodes, worst, tally = [], EpisodeTracker(), WorstFrame(), Tally()
        verifier, error = None, None
        try:
            verifier = self.verifier(recording)
            frames = open_frames(recording, sensor=self.settings.sensor, topic=self.settings.topic)
            for step in steps(frames, verifier):
                row = frame_row(step, verifier)
                rows.append(row)
                episodes.add(row, step)
                observation = verifier.last_observation
                worst.add(row, None if observation is None else observation.cells, verifier.rig)
                tally.add(step)
                if on_frame is not None:
                    on_frame()
        except Exception as exc:  # whatever a corrupt file makes a reader raise
            if os.environ.get("JAXFAULT_DEBUG"):
                raise
            error = f"{type(exc).__name__}: {exc}"
            if rows:
                error = f"after {len(rows)} frames: {error}"
            logger.warning("%s: %s", log, error)
        finally:
            if verifier is not None:
                verifier.close()  # its model thread, and the work in flight on it
        elapsed = time.perf_counter() - start
        summary = tally.summary(verifier)
        summary.pop("faults")  # the episodes hold them
        summary["elapsed_s"] = round(elapsed, 3)
        # Wall-clock span (Unix seconds) of the recording in its worker: what engines'
        # throughput is measured by, start-up excluded (benchmarks/audit.py).
        summary["started_at"], summary["finished_at"] = started_at, started_at + elapsed
        summary["worker"] = f"{socket.gethostname()}:{os.getpid()}"
        summary["one_core"] = self.one_core
        cpus = os.sched_getaffinity(0) if hasattr(os, "sched_getaffinity") else ()
        summary["cpu"] = next(iter(cpus)) if len(cpus) == 1 else None  # the CPU it is pinned to
        summary.update(worst.summary())
        if error is not None:
            rows.append(error_row(error))
        meta = {
            "recording": log,
            "identity": recording.identity,
            "settings": self.fingerprint,
            "error": error,
            "summary": summary,
            "episodes": episodes.rows(),
        }
        return encode_part(frames_table(rows), meta)
