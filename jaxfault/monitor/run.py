"""The detector loop: every frame of a stream through the verifier, one JSON line each.

:func:`run_stream` returns the stream's summary: levels, malformed frames, faults, latency
and, for a labelled (simulated or injected) stream, its fault episodes scored
(:mod:`jaxfault.monitor.scoring`).
"""

from __future__ import annotations

import json
import time

import numpy as np

from jaxfault.monitor import scoring
from jaxfault.monitor.core import Level
from jaxfault.monitor.diagnostics import dumps, to_diagnostic

__all__ = ["run_stream"]


def run_stream(
    frames, verifier, *, out=None, diagnostic: bool = False, drop_ring: bool = False
) -> dict:
    """Runs every frame through `verifier`, writing one JSON line per frame to `out` (a text
    file; None writes nothing), and returns the summary. A STALE line comes first when a
    frame arrives more than the verifier's ``stale_timeout`` after the previous one."""
    latencies, faults, malformed = [], [], 0
    levels = {level.name: 0 for level in Level}
    labels, latched, new_lidar, indices = [], [], [], []

    def emit(line: str):
        if out is not None:
            out.write(line + "\n")

    for frame in frames:
        if latencies and np.isfinite(frame.timestamp):  # not before the first frame
            stale = verifier.tick(frame.timestamp)
            if stale is not None:
                levels["STALE"] += 1
                emit(
                    json.dumps(to_diagnostic(stale, verifier.config))
                    if diagnostic
                    else dumps(stale)
                )
        start = time.perf_counter()
        ring = None if drop_ring else frame.ring
        verdict = verifier.observe(
            frame.xyz, frame.timestamp, duration=frame.duration, error=frame.error, ring=ring
        )
        latency = (time.perf_counter() - start) * 1e3
        latencies.append(latency)
        levels[verdict.level.name] += 1
        malformed += verdict.error is not None
        faults.extend(fault.to_dict() for fault in verdict.new_faults)
        labels.append(frame.label)
        latched.append(any(f.kind == "lidar_fault" for f in verdict.faults))
        new_lidar.append(any(f.kind == "lidar_fault" for f in verdict.new_faults))
        indices.append(frame.index)
        if diagnostic:
            emit(json.dumps(to_diagnostic(verdict, verifier.config)))
        else:
            emit(
                dumps(
                    verdict,
                    latency_ms=round(latency, 3),
                    duration=frame.duration,
                    origin=frame.origin,
                    rings=None if verifier.last_rings is None else verifier.last_rings.to_dict(),
                    rig=getattr(verifier, "rig_status", None),
                    **({"label": frame.label} if frame.label is not None else {}),
                )
            )
    lat = np.asarray(latencies) if latencies else np.zeros(1)
    summary = {
        "frames": len(latencies),
        "rig": getattr(verifier, "rig_status", None),
        "levels": levels,
        "malformed_frames": int(malformed),
        "faults": faults,
        "latency_ms": {
            "median": round(float(np.median(lat)), 3),
            "p95": round(float(np.percentile(lat, 95)), 3),
            "max": round(float(lat.max()), 3),
        },
    }
    if any(label is not None for label in labels):  # a labelled (simulated) stream
        onsets = []
        for episode in scoring.episodes(labels, latched):
            row = episode.to_dict()
            row["onset"] = indices[episode.onset]
            row["alarm"] = None if episode.alarm is None else indices[episode.alarm]
            onsets.append(row)
        summary["onsets"] = onsets
        summary["alarms_on_normal_frames"] = scoring.false_alarms(labels, new_lidar)
    return summary
