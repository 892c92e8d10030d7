"""Ouster lidar packets to sweeps, with the sensor's metadata JSON; next to :mod:`jaxfault.io`.

An Ouster pcap holds raw UDP lidar packets; what turns them into points (each beam's elevation
and azimuth offset, the beam origin's offset from the lidar axis, the lidar-to-sensor
transform, the packet layout) lives only in the metadata JSON the sensor reports, recorded
beside the capture. Both metadata layouts are read: firmware 2.x's flat one
(``beam_altitude_angles`` at the top) and the nested one of later SDKs (``beam_intrinsics``,
``lidar_data_format``, ``config_params``, ``lidar_intrinsics``).

Packet layouts (``udp_profile_lidar``): ``LEGACY``, ``RNG19_RFL8_SIG16_NIR16``,
``RNG15_RFL8_NIR8`` (low bandwidth) and ``RNG19_RFL8_SIG16_NIR16_DUAL`` (both returns become
points). A pixel with range 0 (no return) gives no point; every other pixel of a valid column
gives one, in the sensor frame (metres), placed as the sensor's own manual defines it:
``(r - n) * direction(encoder + beam azimuth, beam altitude) + n * (cos encoder, sin encoder, 0)``,
``n`` the beam-origin offset, the encoder angle ``2 pi (1 - measurement_id / columns)``.

The ring of a point is its beam's rank by elevation, 0 the lowest (Ouster numbers its channels
from the top; the rank keeps the project's one convention, see :mod:`jaxfault.rings`).
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np

__all__ = ["OusterMetadata", "decode_columns", "is_metadata", "read_metadata", "sweep_points"]

# Per profile: (pixel bytes, has a packet header and footer, [(range offset, mask, unit mm)]).
_PROFILES = {
    "LEGACY": (12, False, [(0, 0xFFFFF, 1)]),
    "RNG19_RFL8_SIG16_NIR16": (12, True, [(0, 0x7FFFF, 1)]),
    "RNG15_RFL8_NIR8": (4, True, [(0, 0x7FFF, 8)]),
    "RNG19_RFL8_SIG16_NIR16_DUAL": (16, True, [(0, 0x7FFFF, 1), (4, 0x7FFFF, 1)]),
}
_HEADER = _FOOTER = 32  # packet header and footer of the non-legacy profiles, bytes


@dataclasses.dataclass(frozen=True)
class OusterMetadata:
    """What decoding needs from an Ouster metadata JSON.

    Attributes:
      path: the JSON file.
      product: the product line, e.g. ``OS-1-128``.
      profile: the lidar packet layout (a key of the profiles above).
      port: the UDP port of the lidar packets.
      columns: columns per sweep (the lidar mode's horizontal resolution).
      columns_per_packet: columns in one lidar packet.
      pixels: pixels per column (beams).
      altitude_deg: (pixels,) beam elevations, degrees.
      azimuth_deg: (pixels,) beam azimuth offsets, degrees.
      beam_to_lidar: 4x4 beam-to-lidar transform, translation in millimetres.
      lidar_to_sensor: 4x4 lidar-to-sensor transform, translation in millimetres.
    """

    path: str
    product: str
    profile: str
    port: int
    columns: int
    columns_per_packet: int
    pixels: int
    altitude_deg: np.ndarray
    azimuth_deg: np.ndarray
    beam_to_lidar: np.ndarray
    lidar_to_sensor: np.ndarray

    @property
    def packet_size(self) -> int:
        """Bytes of one lidar packet."""
        pixel, framed, _ = _PROFILES[self.profile]
        column = 12 + self.pixels * pixel if framed else 16 + self.pixels * pixel + 4
        return self.columns_per_packet * column + (_HEADER + _FOOTER if framed else 0)

    @property
    def ring(self) -> np.ndarray:
        """(pixels,) int32 ring of each beam: its rank by elevation, 0 the lowest."""
        order = np.argsort(self.altitude_deg, kind="stable")
        ring = np.empty(self.pixels, np.int32)
        ring[order] = np.arange(self.pixels, dtype=np.int32)
        return ring


def is_metadata(path: str | Path) -> bool:
    """Whether the file at `path` means to be Ouster metadata (it names the beams' altitude
    angles), whether or not it then reads: a broken one is reported by :func:`read_metadata`,
    not mistaken for no metadata."""
    try:
        return b"beam_altitude_angles" in Path(path).read_bytes()
    except OSError:
        return False


def read_metadata(path: str | Path) -> OusterMetadata:
    """Reads an Ouster metadata JSON (either layout).

    Raises:
      ValueError: not JSON, not Ouster metadata, an unknown packet profile or inconsistent
        beam tables; the message names the file.
    """
    try:
        raw = json.loads(Path(path).read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ValueError(f"{path}: cannot read the Ouster metadata JSON ({exc})") from None
    if not isinstance(raw, dict):
        raise ValueError(f"{path}: not Ouster metadata (a JSON object is expected)")
    nested = "beam_intrinsics" in raw
    beams = raw.get("beam_intrinsics", raw)
    fmt = raw.get("lidar_data_format", raw.get("data_format"))
    config = raw.get("config_params", raw)
    intrinsics = raw.get("lidar_intrinsics", raw)
    info = raw.get("sensor_info", raw)
    try:
        altitude = np.asarray(beams["beam_altitude_angles"], np.float64)
        azimuth = np.asarray(beams["beam_azimuth_angles"], np.float64)
        columns = int(fmt["columns_per_frame"])
        per_packet = int(fmt["columns_per_packet"])
        pixels = int(fmt["pixels_per_column"])
        profile = str(fmt.get("udp_profile_lidar", config.get("udp_profile_lidar", "LEGACY")))
        port = int(config.get("udp_port_lidar") or 7502)
        sensor = np.asarray(intrinsics["lidar_to_sensor_transform"], np.float64).reshape(4, 4)
        if nested and "beam_to_lidar_transform" in beams:
            beam = np.asarray(beams["beam_to_lidar_transform"], np.float64).reshape(4, 4)
        else:
            beam = np.eye(4)
            beam[0, 3] = float(beams["lidar_origin_to_beam_origin_mm"])
    except (KeyError, TypeError, ValueError) as exc:
        raise ValueError(f"{path}: not Ouster metadata (missing or bad {exc})") from None
    if profile not in _PROFILES:
        raise ValueError(
            f"{path}: unknown Ouster lidar profile {profile!r}; read: {sorted(_PROFILES)}"
        )
    if not (len(altitude) == len(azimuth) == pixels) or per_packet < 1 or columns < per_packet:
        raise ValueError(
            f"{path}: {len(altitude)} altitude and {len(azimuth)} azimuth angles for {pixels} "
            f"pixels per column, {per_packet} of {columns} columns per packet"
        )
    return OusterMetadata(
        str(path), str(info.get("prod_line", "")), profile, port, columns, per_packet, pixels,
        altitude, azimuth, beam, sensor,
    )  # fmt: skip


def decode_columns(meta: OusterMetadata, payload: bytes):
    """One lidar packet's valid columns.

    Returns:
      ``(frame_id or None, measurement_id (C,) int, timestamp ns (C,) uint64,
      range mm (C, R, pixels) uint32)`` for the packet's C valid columns and R returns
      (2 for the dual profile, else 1); the legacy profile carries the frame id per column
      and gives the first valid one's.

    Raises:
      ValueError: the payload is not `meta.packet_size` bytes long.
    """
    if len(payload) != meta.packet_size:
        raise ValueError(f"{len(payload)} bytes, a {meta.profile} packet has {meta.packet_size}")
    pixel, framed, returns = _PROFILES[meta.profile]
    buf = np.frombuffer(payload, np.uint8)
    if framed:
        frame_id = int(buf[2]) | int(buf[3]) << 8
        body = buf[_HEADER : len(buf) - _FOOTER].reshape(meta.columns_per_packet, -1)
        head, pixels = body[:, :12], body[:, 12:]
        status_ok = (head[:, 10].astype(np.uint16) | head[:, 11].astype(np.uint16) << 8) & 1 == 1
    else:
        body = buf.reshape(meta.columns_per_packet, -1)
        head, pixels = body[:, :16], body[:, 16:-4]
        status_ok = np.all(body[:, -4:] == 0xFF, axis=1)
        ids = head[:, 10].astype(np.int64) | head[:, 11].astype(np.int64) << 8
        frame_id = int(ids[status_ok][0]) if status_ok.any() else None
    stamp = np.ascontiguousarray(head[:, :8]).view("<u8").reshape(-1)
    measurement = head[:, 8].astype(np.int64) | head[:, 9].astype(np.int64) << 8
    pixels = pixels.reshape(meta.columns_per_packet, meta.pixels, pixel)
    ranges = []
    for offset, mask, unit in returns:
        word = np.ascontiguousarray(pixels[:, :, offset : offset + 4]).view("<u4")[..., 0]
        ranges.append((word & mask) * np.uint32(unit))
    ok = status_ok & (measurement < meta.columns)
    return frame_id, measurement[ok], stamp[ok], np.stack(ranges, axis=1)[ok]


def sweep_points(meta: OusterMetadata, measurement, range_mm):
    """Points of a sweep's columns.

    Args:
      meta: the sensor's metadata.
      measurement: (C,) measurement id (encoder column) of each column.
      range_mm: (C, R, pixels) range of each return, millimetres; 0 is no return.

    Returns:
      ``(xyz float32 (N, 3) metres in the sensor frame, ring int32 (N,))`` for the N returns
      with a non-zero range, column by column, return by return, beam by beam.
    """
    encoder = 2 * np.pi * (1.0 - np.asarray(measurement, np.float64) / meta.columns)[:, None]
    azimuth = encoder - np.deg2rad(meta.azimuth_deg)[None, :]
    altitude = np.deg2rad(meta.altitude_deg)[None, :]
    direction = np.stack(
        [np.cos(azimuth) * np.cos(altitude), np.sin(azimuth) * np.cos(altitude),
         np.broadcast_to(np.sin(altitude), azimuth.shape)], axis=-1,
    )  # fmt: skip
    n = float(np.hypot(meta.beam_to_lidar[0, 3], meta.beam_to_lidar[2, 3]))
    offset = np.stack(
        [np.cos(encoder) * meta.beam_to_lidar[0, 3], np.sin(encoder) * meta.beam_to_lidar[0, 3],
         np.full_like(encoder, meta.beam_to_lidar[2, 3])], axis=-1,
    )  # fmt: skip
    r = np.asarray(range_mm, np.float64)  # (C, R, pixels)
    valid = r > 0
    lidar = (r - n)[..., None] * direction[:, None] + np.broadcast_to(
        offset[:, None], r.shape + (3,)
    )
    rotation, shift = meta.lidar_to_sensor[:3, :3], meta.lidar_to_sensor[:3, 3]
    xyz = (lidar[valid] @ rotation.T + shift) * 1e-3
    ring = np.broadcast_to(meta.ring, r.shape)[valid]
    return xyz.astype(np.float32), ring.astype(np.int32)
