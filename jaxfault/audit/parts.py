"""One recording's results as one file: written whole or not at all, read back on resume.

A part is a Parquet file of the recording's frame rows (:data:`jaxfault.audit.tables.FRAME_SCHEMA`)
whose schema metadata, under the key ``jaxfault.audit``, holds the rest as JSON: the LOG, the
settings it was audited with, its error (None when it was read to the end), its summary and
its episodes. A worker (in this process, another one, or a Ray actor on another machine)
encodes a part to bytes (:func:`encode_part`); the audit's own process writes them under
``DIR/recordings/`` with :func:`write_atomic` (a temporary file beside, then a rename), so a
killed audit leaves whole parts only, and a part that exists is a recording done.
"""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq

from jaxfault.audit.tables import to_json

__all__ = ["META_KEY", "encode_part", "read_part", "read_part_meta", "write_atomic"]

META_KEY = b"jaxfault.audit"


def encode_part(frames: pa.Table, meta: dict) -> bytes:
    """A part's bytes: `frames` as Parquet (zstd), with `meta` in its schema metadata."""
    table = frames.replace_schema_metadata({META_KEY: to_json(meta).encode()})
    sink = pa.BufferOutputStream()
    pq.write_table(table, sink, compression="zstd")
    return sink.getvalue().to_pybytes()


def write_atomic(path: Path, data: bytes) -> None:
    """Writes `data` to `path` through a temporary file in the same folder and a rename, so
    that `path` is either absent or whole, whenever the process is killed."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def read_part_meta(path: Path) -> dict | None:
    """A part's metadata, or None when `path` is not a readable part (a file of something
    else: it is then audited again and replaced)."""
    try:
        metadata = pq.read_schema(path).metadata or {}
    except (OSError, pa.ArrowException):
        return None
    if META_KEY not in metadata:
        return None
    try:
        return json.loads(metadata[META_KEY])
    except ValueError:
        return None


def read_part(path: Path) -> tuple[pa.Table, dict]:
    """A part's frame rows (its metadata removed) and its metadata."""
    table = pq.read_table(path)
    meta = json.loads(table.schema.metadata[META_KEY])
    return table.replace_schema_metadata(None), meta
