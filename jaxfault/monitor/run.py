"""The detector loop: every frame of a stream through the verifier, one JSON line each.

:func:`steps` is the loop itself (a STALE tick before a late frame, the verdict and its
latency), shared by the stream command and the fleet audit (:mod:`jaxfault.audit`);
:class:`Tally` counts its steps into the stream's summary. :func:`run_stream` writes one JSON
line per step and returns the summary: levels, malformed frames, faults, latency and, for a
labelled (simulated or injected) stream, its fault episodes scored
(:mod:`jaxfault.monitor.scoring`).
"""

from __future__ import annotations

import json
import time
from collections.abc import Iterable, Iterator
from typing import NamedTuple

import numpy as np

from jaxfault.monitor import scoring
from jaxfault.monitor.core import Level, Verdict
from jaxfault.monitor.diagnostics import dumps, to_diagnostic
from jaxfault.monitor.frames import StreamFrame

__all__ = ["Step", "Tally", "run_stream", "steps"]


class Step(NamedTuple):
    """One frame through the verifier.

    Attributes:
      frame: the frame as the source gave it.
      stale: the STALE verdict of a tick before it (the frame came more than the verifier's
        ``stale_timeout`` after the previous one), else None.
      verdict: the frame's verdict.
      latency_ms: wall time of :meth:`Verifier.observe` on it, milliseconds.
    """

    frame: StreamFrame
    stale: Verdict | None
    verdict: Verdict
    latency_ms: float


def steps(frames: Iterable[StreamFrame], verifier, *, drop_ring: bool = False) -> Iterator[Step]:
    """Every frame of `frames` through `verifier`, in order. `drop_ring` withholds the frames'
    ring field (the verifier then recovers rings itself)."""
    first = True
    for frame in frames:
        stale = None
        if not first and np.isfinite(frame.timestamp):  # not before the first frame
            stale = verifier.tick(frame.timestamp)
        first = False
        start = time.perf_counter()
        ring = None if drop_ring else frame.ring
        verdict = verifier.observe(
            frame.xyz, frame.timestamp, duration=frame.duration, error=frame.error, ring=ring
        )
        yield Step(frame, stale, verdict, (time.perf_counter() - start) * 1e3)


class Tally:
    """Counts a stream's steps (:meth:`add`) into its summary (:meth:`summary`)."""

    def __init__(self):
        self.latencies: list[float] = []
        self.faults: list[dict] = []
        self.malformed = 0
        self.levels = {level.name: 0 for level in Level}
        self.labels, self.latched, self.new_lidar, self.indices = [], [], [], []

    def add(self, step: Step) -> None:
        verdict = step.verdict
        if step.stale is not None:
            self.levels["STALE"] += 1
        self.latencies.append(step.latency_ms)
        self.levels[verdict.level.name] += 1
        self.malformed += verdict.error is not None
        self.faults.extend(fault.to_dict() for fault in verdict.new_faults)
        self.labels.append(step.frame.label)
        self.latched.append(any(f.kind == "lidar_fault" for f in verdict.faults))
        self.new_lidar.append(any(f.kind == "lidar_fault" for f in verdict.new_faults))
        self.indices.append(step.frame.index)

    def summary(self, verifier) -> dict:
        """Frames, the rig's status, levels, malformed frames, concluded faults, latency
        (median, p95, max, milliseconds) and, for a labelled stream, each fault onset's frames
        to alarm (``onsets``) and the alarms raised on normal frames."""
        lat = np.asarray(self.latencies) if self.latencies else np.zeros(1)
        summary = {
            "frames": len(self.latencies),
            "rig": getattr(verifier, "rig_status", None),
            "levels": dict(self.levels),
            "malformed_frames": int(self.malformed),
            "faults": list(self.faults),
            "latency_ms": {
                "median": round(float(np.median(lat)), 3),
                "p95": round(float(np.percentile(lat, 95)), 3),
                "max": round(float(lat.max()), 3),
            },
        }
        if any(label is not None for label in self.labels):  # a labelled (simulated) stream
            onsets = []
            for episode in scoring.episodes(self.labels, self.latched):
                row = episode.to_dict()
                row["onset"] = self.indices[episode.onset]
                row["alarm"] = None if episode.alarm is None else self.indices[episode.alarm]
                onsets.append(row)
            summary["onsets"] = onsets
            summary["alarms_on_normal_frames"] = scoring.false_alarms(self.labels, self.new_lidar)
        return summary


def run_stream(
    frames, verifier, *, out=None, diagnostic: bool = False, drop_ring: bool = False
) -> dict:
    """Runs every frame through `verifier`, writing one JSON line per frame to `out` (a text
    file; None writes nothing), and returns the summary (:meth:`Tally.summary`). A STALE line
    comes first when a frame arrives more than the verifier's ``stale_timeout`` after the
    previous one."""
    tally = Tally()

    def emit(verdict: Verdict, **extra):
        if out is None:
            return
        if diagnostic:
            out.write(json.dumps(to_diagnostic(verdict, verifier.config)) + "\n")
        else:
            out.write(dumps(verdict, **extra) + "\n")

    for step in steps(frames, verifier, drop_ring=drop_ring):
        tally.add(step)
        frame = step.frame
        if step.stale is not None:
            emit(step.stale)
        emit(
            step.verdict,
            latency_ms=round(step.latency_ms, 3),
            duration=frame.duration,
            origin=frame.origin,
            rings=None if verifier.last_rings is None else verifier.last_rings.to_dict(),
            rig=getattr(verifier, "rig_status", None),
            **({"label": frame.label} if frame.label is not None else {}),
        )
    return tally.summary(verifier)
