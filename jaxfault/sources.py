"""Sources of normal scans: the HDL-32E simulator (default) or a directory of real scans.

Both yield ``(scan_id, PointCloud)`` pairs and flow through identical code downstream. The scan
id is what the dataset split is keyed on, so every variant of a scan stays in one split.

* ``SourceConfig(kind="sim")``: scan ``i`` is ``simulate_scan(seed=i, scene=families[i % F])``;
  ids look like ``sim/urban/000042``.
* ``SourceConfig(kind="directory", path=...)``: every file below `path` (recursive, sorted by
  relative path) whose suffix :mod:`jaxfault.io` reads; the id is the relative path. Files that
  fail to read are reported (file and reason), skipped and counted; they never stop a build.
"""

from __future__ import annotations

import dataclasses
import hashlib
import logging
from collections.abc import Iterator
from pathlib import Path

from jaxfault.io import PointCloud, PointCloudError, infer_format, read_points
from jaxfault.sim import FAMILIES, sensor_preset, simulate_scan

__all__ = [
    "SkippedScan",
    "SourceConfig",
    "iter_scans",
    "list_scans",
    "load_scan",
    "scan_seed",
]

logger = logging.getLogger(__name__)

KINDS = ("sim", "directory")


@dataclasses.dataclass(frozen=True)
class SourceConfig:
    """Where normal scans come from.

    Attributes:
      kind: ``sim`` or ``directory``.
      path: the directory for ``directory``.
      families: scene families the simulator cycles through.
      rotation_hz: simulator spin rate (10 or 20 Hz preset).
    """

    kind: str = "sim"
    path: str | None = None
    families: tuple[str, ...] = FAMILIES
    rotation_hz: float = 10.0

    def __post_init__(self):
        if self.kind not in KINDS:
            raise ValueError(f"source kind must be one of {KINDS}, got {self.kind!r}")
        if self.kind == "directory" and not self.path:
            raise ValueError("a directory source needs a path")
        unknown = set(self.families) - set(FAMILIES)
        if unknown:
            raise ValueError(f"unknown scene families {sorted(unknown)}; known: {FAMILIES}")


@dataclasses.dataclass(frozen=True)
class SkippedScan:
    """A scan that could not be used, and why."""

    scan_id: str
    reason: str


def list_scans(config: SourceConfig, num_scans: int | None = None) -> list[str]:
    """Scan ids of the source, in order; the first `num_scans` of them when given.

    Raises:
      ValueError: the directory is missing, holds no readable suffix, or the simulator is asked
        for an unspecified number of scans.
    """
    if config.kind == "sim":
        if num_scans is None:
            raise ValueError("the simulator source needs num_scans")
        fams = config.families
        return [f"sim/{fams[i % len(fams)]}/{i:06d}" for i in range(num_scans)]
    root = Path(config.path)
    if not root.is_dir():
        raise ValueError(f"scan directory {root} does not exist")
    ids = []
    for path in sorted(p for p in root.rglob("*") if p.is_file()):
        try:
            infer_format(path)
        except PointCloudError:
            continue
        ids.append(path.relative_to(root).as_posix())
    if not ids:
        raise ValueError(f"no point-cloud files (.bin, .pcd.bin, .pcd, .npy, .npz) under {root}")
    return ids if num_scans is None else ids[:num_scans]


def load_scan(config: SourceConfig, scan_id: str) -> PointCloud:
    """Loads one scan by id.

    Raises:
      PointCloudError: the file is malformed or holds no finite point.
    """
    if config.kind == "sim":
        _, family, index = scan_id.split("/")
        return simulate_scan(int(index), family, sensor=sensor_preset(config.rotation_hz))
    path = Path(config.path) / scan_id
    cloud = read_points(path)
    if len(cloud) == 0:
        raise PointCloudError(path, "no finite points")
    return cloud


def iter_scans(
    config: SourceConfig, scan_ids: list[str], skipped: list[SkippedScan] | None = None
) -> Iterator[tuple[str, PointCloud]]:
    """Yields ``(scan_id, cloud)`` for each id, skipping unreadable scans.

    Each skipped scan is logged at WARNING level with its reason and appended to `skipped`.
    """
    for scan_id in scan_ids:
        try:
            cloud = load_scan(config, scan_id)
        except PointCloudError as error:
            logger.warning("skipping scan %s: %s", scan_id, error.reason)
            if skipped is not None:
                skipped.append(SkippedScan(scan_id, error.reason))
            continue
        yield scan_id, cloud


def scan_seed(scan_id: str) -> int:
    """A stable 32-bit integer from a scan id (for per-scan keys, independent of workers)."""
    return int.from_bytes(hashlib.sha256(scan_id.encode()).digest()[:4], "little")
