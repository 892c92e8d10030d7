"""Sources of normal scans: the lidar simulator (default) or a directory of real scans.

Both yield ``(scan_id, PointCloud)`` pairs and flow through identical code downstream. The scan
id is what the dataset split is keyed on, so every variant of a scan stays in one split.

* ``SourceConfig(kind="sim")``: scan ``i`` is ``simulate_scan(seed=i, scene=families[i % F])``
  with the sensor :func:`scan_sensor` gives it (one preset, or a randomised unit drawn from the
  scan id: preset, spin rate, mounting, ego body, noise and imperfections); ids look like
  ``sim/urban/000042``.
* ``SourceConfig(kind="directory", path=...)``: every file below `path` (recursive, sorted by
  relative path) whose suffix :mod:`jaxfault.io` reads; the id is the relative path. Files that
  fail to read are reported (file and reason), skipped and counted; they never stop a build.
* ``SourceConfig(kind="recording", path=...)``: the sweeps of a bag or a capture (ROS 1 / ROS 2
  bag incl. MCAP, Velodyne packets in a bag, Velodyne or Ouster pcap), read by
  :func:`jaxfault.recordings.recording_frames`, the readers the stream command and the audit
  use; the id is ``NAME/FRAME`` (``drive.mcap/000042``). A pcap's Velodyne preset is the first
  of ``sensors``. Sweeps that fail to decode are skipped and counted as files are. The sweeps
  carry their points and rings (the frame readers carry no intensity). Listing reads the
  recording once and each build shard once more; :func:`load_scan` of one id reads up to it.
"""

from __future__ import annotations

import dataclasses
import hashlib
import logging
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from jaxfault.config import SourceConfig
from jaxfault.io import PointCloud, PointCloudError, list_scan_files, read_points

__all__ = [
    "SkippedScan",
    "SourceConfig",
    "is_rig",
    "iter_scans",
    "list_scans",
    "load_scan",
    "load_sibling",
    "rig_blocks",
    "scan_seed",
    "scan_sensor",
]

logger = logging.getLogger(__name__)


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
    if config.kind == "recording":
        ids = [scan_id for scan_id, _ in _recording_scans(config)]
        if not ids:
            raise ValueError(f"{config.path}: holds no readable sweep")
    else:
        ids = list_scan_files(config.path)
    return ids if num_scans is None else ids[:num_scans]


def load_scan(config: SourceConfig, scan_id: str) -> PointCloud:
    """Loads one scan by id.

    Raises:
      PointCloudError: the file is malformed or holds no finite point.
    """
    if config.kind == "sim":
        _, _, index = scan_id.split("/")
        return _simulated(config, scan_id, int(index), scan_seed(scan_id))
    if config.kind == "recording":
        for found, frame in _recording_scans(config):
            if found == scan_id:
                return _frame_cloud(config, frame)
        raise PointCloudError(config.path, f"no sweep {scan_id!r}")
    path = Path(config.path) / scan_id
    cloud = read_points(path)
    if len(cloud) == 0:
        raise PointCloudError(path, "no finite points")
    return cloud


def load_sibling(config: SourceConfig, scan_id: str) -> PointCloud:
    """Another normal sweep of a simulated scan's unit, as the scan is read (ring field or
    not, shuffled or not): the same unit on the same rig in another scene of its family, the
    sweep a rig profile (``SourceConfig.rig_share``) is learnt from."""
    seed = scan_seed(f"{scan_id}/sibling")
    return _simulated(config, scan_id, seed % 2**31, seed)


def _simulated(config: SourceConfig, scan_id: str, seed: int, order_seed: int) -> PointCloud:
    """Scene `seed` seen by the scan's unit; `order_seed` shuffles a shuffled scan."""
    from jaxfault.sim import simulate_scan

    family = scan_id.split("/")[1]
    sensor, keep_ring = scan_sensor(config, scan_id)
    cloud = simulate_scan(seed, family, sensor=sensor)
    if keep_ring:
        return cloud
    if shuffles_points(config, scan_id):
        order = np.random.default_rng(order_seed).permutation(len(cloud))
        fields = {f: getattr(cloud, f) for f in ("intensity", "time")}
        cloud = dataclasses.replace(
            cloud,
            xyz=cloud.xyz[order],
            **{f: None if v is None else v[order] for f, v in fields.items()},
        )
    return dataclasses.replace(cloud, ring=None)


def iter_scans(
    config: SourceConfig, scan_ids: list[str], skipped: list[SkippedScan] | None = None
) -> Iterator[tuple[str, PointCloud]]:
    """Yields ``(scan_id, cloud)`` for each id, skipping unreadable scans.

    Each skipped scan is logged at WARNING level with its reason and appended to `skipped`.
    """
    if config.kind == "recording":
        yield from _iter_recording(config, scan_ids, skipped)
        return
    for scan_id in scan_ids:
        try:
            cloud = load_scan(config, scan_id)
        except PointCloudError as error:
            logger.warning("skipping scan %s: %s", scan_id, error.reason)
            if skipped is not None:
                skipped.append(SkippedScan(scan_id, error.reason))
            continue
        yield scan_id, cloud


def _recording_scans(config: SourceConfig):
    """``(scan_id, StreamFrame)`` of every frame of a recording source, in order."""
    from jaxfault.recordings import PCAP_SUFFIXES, recording_frames

    path = Path(config.path)
    sensor = config.sensors[0] if path.suffix.lower() in PCAP_SUFFIXES else None
    for frame in recording_frames(str(path), sensor=sensor):
        yield f"{path.name}/{frame.index:06d}", frame


def _frame_cloud(config: SourceConfig, frame) -> PointCloud:
    """A frame's sweep as a cloud; PointCloudError for a frame without a usable sweep."""
    if frame.error is not None or frame.xyz is None or len(frame.xyz) == 0:
        raise PointCloudError(config.path, f"frame {frame.index}: {frame.error or 'no points'}")
    return PointCloud(frame.xyz, ring=frame.ring)


def _iter_recording(config, scan_ids, skipped) -> Iterator[tuple[str, PointCloud]]:
    """The recording read once; its scans yielded in the order of `scan_ids`."""
    wanted, found = set(scan_ids), {}
    for scan_id, frame in _recording_scans(config):
        if scan_id in wanted:
            try:
                found[scan_id] = _frame_cloud(config, frame)
            except PointCloudError as error:
                found[scan_id] = error
    for scan_id in scan_ids:
        result = found.get(scan_id, PointCloudError(config.path, f"no sweep {scan_id!r}"))
        if isinstance(result, PointCloudError):
            logger.warning("skipping scan %s: %s", scan_id, result.reason)
            if skipped is not None:
                skipped.append(SkippedScan(scan_id, result.reason))
            continue
        yield scan_id, result


def scan_seed(scan_id: str) -> int:
    """A stable 32-bit integer from a scan id (for per-scan keys, independent of workers)."""
    return int.from_bytes(hashlib.sha256(scan_id.encode()).digest()[:4], "little")


def _mount_block(base, rng) -> float | None:
    """A third of the units stand on a mount that hides their lowest beams: up to the lowest
    40 % of the field of view."""
    if rng.random() >= 1 / 3:
        return None
    low, high = min(base.elevations_deg), max(base.elevations_deg)
    return float(low + rng.uniform(0.05, 0.4) * (high - low))


def scan_sensor(config: SourceConfig, scan_id: str):
    """The simulated unit (a :class:`jaxfault.sim.SensorConfig`) of one scan and whether its
    cloud keeps the ``ring`` field; a pure function of the config and the id."""
    from jaxfault.sim import PRESETS, at_rate

    rng = np.random.default_rng(np.random.SeedSequence([scan_seed(scan_id), 23]))
    base = PRESETS[config.sensors[int(rng.integers(len(config.sensors)))]]
    rig = is_rig(config, scan_id)
    # The rig's own draws come from their own stream, so that every other draw stays as it
    # was without rigs.
    rig_rng = np.random.default_rng(np.random.SeedSequence([scan_seed(scan_id), 31]))
    if rig and config.rig_sensors:
        base = PRESETS[config.rig_sensors[int(rig_rng.integers(len(config.rig_sensors)))]]
    if not config.randomize:
        if config.rotation_hz != base.rotation_hz:
            base = at_rate(base, config.rotation_hz)
        return base, True
    height = float(rng.uniform(*config.height_range))
    sensor = dataclasses.replace(
        at_rate(base, float(rng.uniform(*config.rotation_hz_range))),
        height=height,
        pitch_deg=float(rng.uniform(-config.tilt_deg, config.tilt_deg)),
        roll_deg=float(rng.uniform(-config.tilt_deg, config.tilt_deg)),
        ego_body=bool(height >= 1.2 and rng.random() < 0.5),
        range_noise=float(rng.uniform(0.01, 0.04)),
        beam_dropout=float(rng.uniform(0.0, 0.05)),
        gap_rate=float(rng.uniform(0.0, 0.005)),
        near_loss=float(rng.uniform(0.0, 0.5)),
        weak_beams=int(rng.choice([0, 0, 1, 2, 3])),
        unit_seed=int(rng.integers(2**31)),
        mount_block_deg=_mount_block(base, rng),
        mount_block_azimuth=(float(rng.uniform(0, 360)), float(rng.uniform(60, 360))),
    )
    keeps_ring = bool(rng.random() < 0.5)
    # A quarter of the units report dual returns (strongest and last), as many run.
    sensor = dataclasses.replace(sensor, returns=2 if rng.random() < 0.25 else 1)
    if config.mounts:  # drawn after the rest, so that the other draws stay as they were
        kind, tilt = rng.random(), rng.uniform(-30.0, 30.0, 2)
        if kind < 0.1:  # upside down, under a bumper or a bracket
            sensor = dataclasses.replace(sensor, roll_deg=180.0 + sensor.roll_deg, ego_body=False)
        elif kind < 0.2:  # aimed at the road or a corner
            sensor = dataclasses.replace(sensor, pitch_deg=float(tilt[0]), roll_deg=float(tilt[1]))
        elif kind < 0.3:  # high on a truck
            sensor = dataclasses.replace(sensor, height=float(rng.uniform(2.5, 4.0)))
    if rig:
        absent = rig_rng.permutation(sensor.n_lasers)[: rig_rng.choice([0, 0, 1, 2])]
        sensor = dataclasses.replace(
            sensor,
            blocks=rig_blocks(sensor.elevations_deg, rig_rng),
            absent_lasers=tuple(int(i) for i in sorted(absent)),
        )
    return sensor, keeps_ring


def is_rig(config: SourceConfig, scan_id: str) -> bool:
    """Whether a simulated scan's unit is a rig with a profile (``SourceConfig.rig_share``)."""
    if not (config.kind == "sim" and config.randomize and config.rig_share):
        return False
    rng = np.random.default_rng(np.random.SeedSequence([scan_seed(scan_id), 37]))
    return bool(rng.random() < config.rig_share)


# What hides part of a rig's view in every sweep, as (share of the field of view from its
# bottom, to share, azimuth width range in degrees): a second unit or a roof edge over the
# upper lasers, a mast over all of them, a bracket or the vehicle's body over the lower ones.
_RIG_PARTS = {
    "unit": ((0.5, 0.85), (1.0, 1.0), (30.0, 120.0)),
    "mast": ((0.0, 0.0), (1.0, 1.0), (2.0, 8.0)),
    "bracket": ((0.0, 0.0), (0.1, 0.6), (5.0, 30.0)),
    "body": ((0.0, 0.0), (0.3, 0.8), (40.0, 150.0)),
}


def rig_blocks(elevations_deg, rng: np.random.Generator) -> tuple:
    """One to three of a rig's static occlusions (``SensorConfig.blocks``) for a unit with
    these lasers' elevations: parts of :data:`_RIG_PARTS` at random azimuths."""
    low = min(elevations_deg)
    span = max(elevations_deg) - low
    blocks = []
    for _ in range(int(rng.integers(1, 4))):
        bottom, top, width = _RIG_PARTS[str(rng.choice(list(_RIG_PARTS)))]
        band = (low + rng.uniform(*bottom) * span, low + rng.uniform(*top) * span)
        blocks.append((*map(float, band), float(rng.uniform(0, 360)), float(rng.uniform(*width))))
    return tuple(blocks)


def shuffles_points(config: SourceConfig, scan_id: str) -> bool:
    """Whether a simulated scan's points are shuffled (see ``SourceConfig.shuffle_share``)."""
    if not (config.randomize and config.shuffle_share):
        return False
    rng = np.random.default_rng(np.random.SeedSequence([scan_seed(scan_id), 29]))
    return bool(rng.random() < config.shuffle_share)
