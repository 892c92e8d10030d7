"""The monitor's streams: every source of a stream yields :class:`StreamFrame` objects.

The readers of recordings (:func:`directory_frames`, :func:`rosbag_frames`, :func:`pcap_frames`)
live in :mod:`jaxfault.recordings`, the reading layer that training shares, and are named here
as the stream command knows them; :func:`sim_frames` adds a simulated drive with moving traffic,
faults injected by :mod:`jaxfault.monitor.inject` (the one place faults enter a stream).
"""

from __future__ import annotations

from collections.abc import Iterator

from jaxfault.monitor.inject import inject_faults
from jaxfault.recordings import (
    PCAP_MODELS,
    StreamFrame,
    directory_frames,
    pcap_frames,
    recording_frames,
    rosbag_frames,
)
from jaxfault.ros import pointcloud2_xyz, time_span

__all__ = [
    "PCAP_MODELS",
    "StreamFrame",
    "directory_frames",
    "pcap_frames",
    "pointcloud2_xyz",
    "recording_frames",
    "rosbag_frames",
    "sim_frames",
]


# --- simulated drive --------------------------------------------------------------------


def sim_frames(
    num_frames: int,
    *,
    faults: tuple[tuple[str, int, int | None], ...] = (),
    seed: int = 0,
    scene: str | tuple[str, ...] = "urban",
    rotation_hz: float = 10.0,
    segment: int = 100,
    sensor: str = "hdl32e",
) -> Iterator[StreamFrame]:
    """A simulated drive of `num_frames` sweeps with moving traffic: a new scene every
    `segment` frames (seeds ``seed``, ``seed + 1``, ...; families taken in turn from `scene`),
    with `faults` injected by :func:`inject_faults`. `sensor` is a preset of
    :data:`jaxfault.sim.PRESETS`, spun at `rotation_hz`."""
    return inject_faults(
        _drive(num_frames, seed, scene, rotation_hz, segment, sensor), faults, seed
    )


def _drive(num_frames, seed, scene, rotation_hz, segment, sensor) -> Iterator[StreamFrame]:
    from jaxfault.sim import PRESETS, at_rate, simulate_sequence

    unit = PRESETS[sensor]
    unit = unit if unit.rotation_hz == rotation_hz else at_rate(unit, rotation_hz)
    scenes = (scene,) if isinstance(scene, str) else tuple(scene)
    for first in range(0, num_frames, segment):
        count = min(segment, num_frames - first)
        family = scenes[first // segment % len(scenes)]
        drive = simulate_sequence(
            seed + first // segment, count, family, sensor=unit, start_time=first / rotation_hz
        )
        for sim_frame in drive:
            cloud = sim_frame.cloud
            yield StreamFrame(
                first + sim_frame.index, sim_frame.timestamp, cloud.xyz, time_span(cloud.time),
                label="normal", origin=f"sim/{family}/{seed + first // segment}", ring=cloud.ring,
            )  # fmt: skip
