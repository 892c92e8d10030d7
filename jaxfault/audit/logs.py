"""What an audit's LOG is: a recording on disk or a simulated drive, and its frames.

A LOG is one of:

* a directory of sweeps (every file :mod:`jaxfault.io` reads, sorted; timestamps from a
  ``times.txt`` / ``timestamps.txt`` beside them, else 10 Hz);
* a ROS bag: a ``.bag`` (ROS 1), ``.mcap`` or ``.db3`` file, or a ROS 2 bag folder (one
  holding ``metadata.yaml``), of PointCloud2 messages or Velodyne packets;
* a capture (``.pcap``, ``.pcapng``): Velodyne packets decoded as ``--sensor`` says, or an
  Ouster capture with its metadata JSON beside it;
* ``sim:SEED[:FRAMES]``: a simulated drive of FRAMES sweeps (100 by default) from scene seed
  SEED, for tests and benchmarks.

:func:`open_frames` is the one place that maps a LOG to frames: the readers of
:mod:`jaxfault.recordings` (the reading layer that training and the stream share), so that a
format they learn to read is audited too.
"""

from __future__ import annotations

import dataclasses
import hashlib
import re
from collections.abc import Iterator
from pathlib import Path

from jaxfault.recordings import PCAP_SUFFIXES

__all__ = ["SIM_FRAMES", "Recording", "elevations_for", "is_capture", "open_frames", "parse_log"]

SIM_FRAMES = 100  # a sim:SEED drive's length without :FRAMES

_SIM = re.compile(r"sim:(?P<seed>-?\d+)(?::(?P<frames>\d+))?")


@dataclasses.dataclass(frozen=True)
class Recording:
    """One LOG of an audit.

    Attributes:
      log: the LOG as the user wrote it (the ``recording`` column of every table).
      identity: what makes two LOGs the same recording: the resolved path, or the simulated
        drive's canonical spec (``sim:SEED:FRAMES``).
      seed: a simulated drive's scene seed (None for a file).
      frames: a simulated drive's length in sweeps (None for a file).
    """

    log: str
    identity: str
    seed: int | None = None
    frames: int | None = None

    @property
    def part_name(self) -> str:
        """The file name of the recording's results in ``DIR/recordings/``: its name made
        safe, and a hash of its identity (two files of one name in two folders differ)."""
        stem = f"sim-{self.seed}-{self.frames}" if self.seed is not None else None
        stem = stem or Path(self.identity).name or "recording"
        stem = re.sub(r"[^A-Za-z0-9._-]+", "_", stem)[:48]
        digest = hashlib.sha1(self.identity.encode()).hexdigest()[:12]
        return f"{stem}-{digest}.parquet"


def parse_log(log: str) -> Recording:
    """A LOG as a :class:`Recording`. A path need not exist yet (a missing one is that
    recording's error when it is read, not the audit's).

    Raises:
      ValueError: a ``sim:`` spec that is not ``sim:SEED[:FRAMES]`` with FRAMES > 0.
    """
    if log.startswith("sim:"):
        match = _SIM.fullmatch(log)
        if match is None or (match["frames"] is not None and int(match["frames"]) == 0):
            raise ValueError(f"a simulated drive is sim:SEED[:FRAMES] with FRAMES > 0, got {log!r}")
        seed = int(match["seed"])
        frames = int(match["frames"]) if match["frames"] else SIM_FRAMES
        return Recording(log, f"sim:{seed}:{frames}", seed, frames)
    return Recording(log, str(Path(log).expanduser().resolve()))


def is_capture(recording: Recording) -> bool:
    """Whether a LOG is a packet capture (a pcap, whose sensor decodes it)."""
    return recording.seed is None and Path(recording.identity).suffix.lower() in PCAP_SUFFIXES


def open_frames(
    recording: Recording, *, sensor: str | None = None, topic: str | None = None
) -> Iterator:
    """The :class:`jaxfault.recordings.StreamFrame` objects of a recording, in order: a
    simulated drive from :func:`jaxfault.monitor.frames.sim_frames`, a folder of sweeps from
    :func:`jaxfault.recordings.directory_frames`, a bag or a capture from
    :func:`jaxfault.recordings.recording_frames`.

    Args:
      recording: the LOG.
      sensor: a catalogue key: the sensor simulated or decoded from a capture (``hdl32e`` by
        default), and the model byte of a bag of Velodyne packets where it is one of
        :data:`jaxfault.recordings.PCAP_MODELS` (the verifier takes its elevation table for
        the other kinds, :func:`elevations_for`).
      topic: a bag's topic of sweeps (needed when it has several).

    Raises:
      FileNotFoundError, ValueError: no such file, a file of a kind no reader takes; the
        readers raise theirs (a corrupt bag, a capture cut short) as the frames are read.
    """
    from jaxfault import recordings

    if recording.seed is not None:
        from jaxfault.monitor.frames import sim_frames

        return sim_frames(recording.frames, seed=recording.seed, sensor=sensor or "hdl32e")
    path = Path(recording.identity)
    if path.is_dir() and not (path / "metadata.yaml").is_file():
        return recordings.directory_frames(recording.identity)
    if not is_capture(recording) and sensor not in recordings.PCAP_MODELS:
        sensor = None  # a bag's sensor only names its packets' model byte
    return recordings.recording_frames(recording.identity, sensor=sensor, topic=topic)


def elevations_for(recording: Recording, sensor: str | None):
    """The elevation table that numbers the rings of a recording's sweeps that come without
    any: ``sensor``'s, except for a simulated drive (its sweeps carry rings) or without a
    sensor, as the stream command does."""
    if sensor is None:
        return None
    from jaxfault.sensors import get_sensor

    table = get_sensor(sensor).elevations_deg  # an unknown key fails for every kind
    return None if recording.seed is not None else table
