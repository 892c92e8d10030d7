"""An audit from start to end: resume, run the engine, put the parts together, report.

:func:`run_audit` writes, in the output folder:

* ``recordings/<name>-<hash>.parquet``: one part per recording (:mod:`jaxfault.audit.parts`),
  written atomically as each finishes; a part already there with the same settings is a
  recording done, and is not audited again (so a killed audit resumes);
* ``frames.parquet`` and ``episodes.parquet``: every part's rows, recording by recording in
  the order of the LOGs given, each row led by its ``recording``;
* ``summary.json``: the run (engine, workers, what was audited now and what was already
  done, frames per second), each recording's counts or error, the totals, the settings;
* ``report.html`` (:func:`jaxfault.audit.report.write_report`).
"""

from __future__ import annotations

import logging
import os
import re
import time
from collections import Counter
from collections.abc import Sequence
from pathlib import Path

from jaxfault.audit.logs import Recording, parse_log
from jaxfault.audit.worker import AuditSettings

__all__ = ["ENGINES", "PARTS", "run_audit"]

logger = logging.getLogger(__name__)

ENGINES = ("local", "ray")
PARTS = "recordings"  # the parts' folder in the output folder


def _differing(old: dict, new: dict, prefix: str = "") -> list[str]:
    """The keys (dotted) whose values differ between two settings fingerprints."""
    names = []
    for key in sorted(set(old) | set(new)):
        a, b = old.get(key), new.get(key)
        if isinstance(a, dict) and isinstance(b, dict):
            names += _differing(a, b, f"{prefix}{key}.")
        elif a != b:
            names.append(prefix + key)
    return names


def _done(recordings: Sequence[Recording], parts: Path, fingerprint: dict, retry_errors: bool):
    """Which recordings have a part already.

    Raises:
      ValueError: a part made with other settings (the folder holds another audit).
    """
    from jaxfault.audit.parts import read_part_meta

    done = []
    for recording in recordings:
        path = parts / recording.part_name
        meta = read_part_meta(path) if path.is_file() else None
        if meta is not None and meta.get("identity") != recording.identity:
            meta = None  # a hash collision or a stray file: audited again, replaced
        if meta is not None and meta.get("settings") != fingerprint:
            fields = ", ".join(_differing(meta.get("settings") or {}, fingerprint))
            raise ValueError(
                f"{parts.parent} holds an audit made with other settings ({fields}); "
                "give another --out, or remove it"
            )
        done.append(meta is not None and not (retry_errors and meta.get("error")))
    return done


def run_audit(
    logs: Sequence[str],
    out_dir: str | os.PathLike,
    settings: AuditSettings,
    *,
    engine: str = "local",
    workers: int = 1,
    address: str | None = None,
    one_core: bool = False,
    progress: bool = True,
    retry_errors: bool = False,
    report: bool = True,
) -> dict:
    """Audits every recording of `logs` into `out_dir`; returns the summary (also written to
    ``summary.json``).

    Args:
      logs: the LOGs (:func:`jaxfault.audit.logs.parse_log`), each once.
      out_dir: the output folder (made if missing; an earlier audit's parts in it resume).
      settings: the model, thresholds, rig and sensor.
      engine: ``local`` or ``ray`` (:mod:`jaxfault.audit.engines`).
      workers: processes or actors that audit recordings side by side.
      address: the Ray cluster (``auto``, ``ray://host:10001``); None starts a local one.
      one_core: hold each worker to one core's threads
        (:func:`jaxfault.audit.worker.thread_env`).
      progress: show a progress bar on stderr.
      retry_errors: audit again the recordings whose part holds an error.
      report: write ``report.html`` (False: the tables and the summary only).

    Raises:
      ValueError: no LOG, a LOG given twice, a bad ``sim:`` spec, a bad engine or worker
        count, or an output folder holding an audit made with other settings.
    """
    if not logs:
        raise ValueError("give at least one LOG to audit")
    if engine not in ENGINES:
        raise ValueError(f"--engine must be one of {', '.join(ENGINES)}, got {engine!r}")
    if workers < 1:
        raise ValueError(f"--workers must be 1 or more, got {workers}")
    recordings = [parse_log(log) for log in logs]
    seen: dict[str, str] = {}
    for recording in recordings:
        if recording.identity in seen:
            raise ValueError(f"{recording.log} is {seen[recording.identity]} given twice")
        seen[recording.identity] = recording.log
    out = Path(out_dir)
    parts = out / PARTS
    fingerprint = settings.fingerprint()
    done = _done(recordings, parts, fingerprint, retry_errors)
    todo = [(i, r.log) for i, r in enumerate(recordings) if not done[i]]
    if any(done):
        logger.info(
            "%d of %d recordings already audited in %s; %d to go",
            sum(done), len(recordings), out, len(todo),
        )  # fmt: skip

    from jaxfault.audit.parts import write_atomic

    def on_part(position: int, data: bytes) -> None:
        write_atomic(parts / recordings[position].part_name, data)

    start = time.perf_counter()
    if todo:
        parts.mkdir(parents=True, exist_ok=True)
        options = {"workers": min(workers, len(todo)), "one_core": one_core, "progress": progress}
        if engine == "ray":
            from jaxfault.audit.engines import run_ray

            run_ray(todo, settings, on_part, address=address, **options)
        else:
            from jaxfault.audit.engines import run_local

            run_local(todo, settings, on_part, **options)
    elapsed = time.perf_counter() - start
    tables = _assemble(out, recordings)
    audited = {recordings[i].log for i, _ in todo}
    frames_run = sum(r["frames"] for r in tables["recordings"] if r["recording"] in audited)
    # The run's own fields first, as scalars (the report shows them as the run).
    summary = {
        "engine": engine,
        "workers": workers,
        "one_core": one_core,
        "model": fingerprint["model"],
        "c_thresh": settings.config.c_thresh,
        "audited": len(todo),
        "already_done": len(recordings) - len(todo),
        "frames_audited": frames_run,
        "elapsed_s": round(elapsed, 3),
        "frames_per_s": round(frames_run / elapsed, 3) if todo and elapsed > 0 else None,
        **tables,
        "settings": fingerprint,
    }
    _write_outputs(out, summary, report)
    return summary


def _assemble(out: Path, recordings: Sequence[Recording]) -> dict:
    """Writes ``frames.parquet`` and ``episodes.parquet`` from the parts, in the order of
    `recordings`, one part in memory at a time; returns the summary's recordings and totals."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    from jaxfault.audit.parts import read_part
    from jaxfault.audit.tables import FRAME_SCHEMA, episodes_table, with_recording

    rows, episodes = [], []
    frames_path = out / "frames.parquet"
    tmp = out / ".frames.parquet.tmp"
    schema = with_recording(FRAME_SCHEMA.empty_table(), "").schema
    with pq.ParquetWriter(tmp, schema, compression="zstd") as writer:
        for recording in recordings:
            part = out / PARTS / recording.part_name
            table, meta = read_part(part)
            writer.write_table(with_recording(table, recording.log))
            found = [{"recording": recording.log, **e} for e in meta["episodes"]]
            episodes += found
            error = meta["error"]
            rows.append(
                {
                    "recording": recording.log,
                    "part": f"{PARTS}/{recording.part_name}",
                    "status": "error" if error else "ok",
                    "error": error,
                    **meta["summary"],
                    "episodes": len(found),
                }
            )
    os.replace(tmp, frames_path)
    table = episodes_table(episodes)
    names = pa.array([e["recording"] for e in episodes], pa.string())
    table = table.add_column(0, pa.field("recording", pa.string()), names)
    pq.write_table(table, out / ".episodes.parquet.tmp", compression="zstd")
    os.replace(out / ".episodes.parquet.tmp", out / "episodes.parquet")
    levels = Counter()
    for row in rows:
        levels.update(row["levels"])
    totals = {
        "recordings": len(rows),
        "ok": sum(r["status"] == "ok" for r in rows),
        "errors": sum(r["status"] == "error" for r in rows),
        "frames": sum(r["frames"] for r in rows),
        "levels": dict(levels),
        "malformed_frames": sum(r["malformed_frames"] for r in rows),
        "episodes": len(episodes),
        "episodes_by_class": dict(Counter(e["class"] or e["kind"] for e in episodes).most_common()),
    }
    errors = [{"recording": r["recording"], "error": r["error"]} for r in rows if r["error"]]
    return {"recordings": rows, "errors": errors, "totals": totals}


def _write_outputs(out: Path, summary: dict, report: bool) -> None:
    import pyarrow.parquet as pq

    from jaxfault.audit.parts import write_atomic
    from jaxfault.audit.report import write_report
    from jaxfault.audit.tables import to_json

    text = to_json(summary, indent=1)
    # A list of numbers on one line (a worst frame's grid: one line per ring).
    text = re.sub(
        r"\[\s+([-+.\deE,\s]+?|null)\s+\]", lambda m: "[" + " ".join(m[1].split()) + "]", text
    )
    write_atomic(out / "summary.json", (text + "\n").encode())
    if not report:
        return
    frames = pq.read_table(out / "frames.parquet")
    episodes = pq.read_table(out / "episodes.parquet")
    page = write_report(out, frames, episodes, summary)
    logger.info("%d recordings audited into %s (%s)", len(summary["recordings"]), out, page.name)
