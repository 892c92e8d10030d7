"""Simulated sweeps as Velodyne HDL-32E data packets in a pcap file.

Each UDP data packet (port 2368, 1,206 bytes) holds 12 firings: a block flag ``0xEEFF``, the
azimuth in hundredths of a degree and, for each of the 32 lasers in firing order, the distance
in 2 mm units and the reflectivity; then a timestamp (microseconds past the hour) and the return
mode and product bytes (strongest return, HDL-32E). Sweeps must come with every firing, as
``simulate_sequence(..., returns_only=False)`` gives them (no-returns have distance 0).

The simulator's azimuth grows counter-clockwise from +x; the packets' azimuth grows clockwise
from +x (the decoder's convention for an HDL-32E spinning clockwise seen from above). So each
sweep is written in the order that spins clockwise, starting at +x: the geometry of every point
is kept and the sweep boundaries stay at azimuth 0.
"""

from __future__ import annotations

import os
import struct
from collections.abc import Iterable

import dpkt
import numpy as np

from jaxfault.sim import Frame
from jaxfault.sim.sensor import SensorConfig

__all__ = ["DATA_PORT", "PACKET_SIZE", "encode_packets", "write_pcap"]

DATA_PORT = 2368
PACKET_SIZE = 1206
_FIRINGS_PER_PACKET = 12
_BLOCK = np.dtype([("flag", "<u2"), ("azimuth", "<u2"), ("laser", [("d", "<u2"), ("r", "u1")], 32)])


def _firings(frame: Frame, sensor: SensorConfig):
    """(azimuth centidegrees[F], distance units[F, 32], reflectivity[F, 32], time s[F])."""
    cloud = frame.cloud
    f = sensor.firings_per_rev
    if len(cloud.xyz) != f * 32:
        raise ValueError(
            f"frame {frame.index} has {len(cloud.xyz)} points; encoding needs every firing "
            f"({f} x 32): simulate with returns_only=False"
        )
    order = np.mod(-np.arange(f), f)  # clockwise: simulator firings 0, F-1, F-2, ..., 1
    xyz = cloud.xyz.reshape(f, 32, 3)[order].astype(np.float64)
    distance = np.linalg.norm(xyz, axis=-1)
    units = np.clip(np.round(distance / 0.002), 0, 65535).astype(np.uint16)
    azimuth = np.round(np.arange(f) * (36000.0 / f)).astype(np.uint16)
    intensity = np.zeros((f, 32)) if cloud.intensity is None else cloud.intensity
    intensity = np.asarray(intensity).reshape(f, 32)[order]
    reflectivity = np.clip(intensity, 0, 255).astype(np.uint8)
    time = frame.timestamp + np.arange(f) / (sensor.rotation_hz * f)
    return azimuth, units, reflectivity, time


def encode_packets(frames: Iterable[Frame], sensor: SensorConfig):
    """Yields ``(time s, payload bytes)`` for every data packet of the frames, in order;
    firings run on across sweeps as the sensor's do (the last partial packet is dropped)."""
    left = None
    for frame in frames:
        parts = _firings(frame, sensor)
        if left is not None:
            parts = tuple(np.concatenate([a, b]) for a, b in zip(left, parts, strict=True))
        azimuth, units, reflectivity, time = parts
        n = len(azimuth) // _FIRINGS_PER_PACKET * _FIRINGS_PER_PACKET
        blocks = np.zeros(n, _BLOCK)
        blocks["flag"] = 0xEEFF
        blocks["azimuth"] = azimuth[:n]
        blocks["laser"]["d"] = units[:n]
        blocks["laser"]["r"] = reflectivity[:n]
        raw = blocks.tobytes()
        size = _FIRINGS_PER_PACKET * _BLOCK.itemsize
        for start in range(0, n, _FIRINGS_PER_PACKET):
            stamp = float(time[start])
            micros = int(round((stamp % 3600.0) * 1e6))
            body = raw[start * _BLOCK.itemsize : start * _BLOCK.itemsize + size]
            yield stamp, body + struct.pack("<IBB", micros, 0x37, 0x21)
        left = tuple(a[n:] for a in parts)


def write_pcap(
    path: str | os.PathLike, frames: Iterable[Frame], sensor: SensorConfig, *, epoch: float = 0.0
) -> int:
    """Writes the frames as Ethernet/IPv4/UDP packets to `path`; returns the packet count.
    Capture times are ``epoch`` plus each packet's first firing time."""
    count = 0
    with open(path, "wb") as fh:
        writer = dpkt.pcap.Writer(fh)
        for stamp, payload in encode_packets(frames, sensor):
            writer.writepkt(_ethernet(payload), ts=epoch + stamp)
            count += 1
    return count


def _ethernet(payload: bytes) -> bytes:
    udp = dpkt.udp.UDP(sport=DATA_PORT, dport=DATA_PORT, data=payload)
    udp.ulen = len(udp)
    ip = dpkt.ip.IP(
        src=bytes([192, 168, 1, 201]), dst=bytes([255, 255, 255, 255]), p=dpkt.ip.IP_PROTO_UDP
    )
    ip.data = udp
    ip.len = len(ip)
    eth = dpkt.ethernet.Ethernet(
        src=b"\x60\x76\x88\x00\x00\x01", dst=b"\xff" * 6, type=dpkt.ethernet.ETH_TYPE_IP, data=ip
    )
    return bytes(eth)
