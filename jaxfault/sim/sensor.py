"""The Velodyne HDL-32E sensor model: lasers, firing order and timing, range and intensity.

Sensor frame: x forward, y left, z up, origin at the optical centre. Laser ``i`` of the data
packet fires in slot ``i`` of each firing; its elevation is the HDL-32E table (interleaved banks:
laser 0 is -30.67 deg, laser 1 is -9.33 deg, laser 2 is -29.33 deg, ...). The point's ``ring`` is
the elevation order (0 = lowest beam), as in nuScenes.
"""

from __future__ import annotations

import dataclasses
import functools

import numpy as np

__all__ = ["HDL32E_10HZ", "HDL32E_20HZ", "LASER_ELEVATIONS_DEG", "SensorConfig", "sensor_preset"]

# HDL-32E manual: elevation of laser id 0..31 in firing order, degrees. Two interleaved banks:
# even ids -30.67 .. -10.67, odd ids -9.33 .. +10.67, steps of 4/3 degree.
LASER_ELEVATIONS_DEG = np.array([
    -30.67, -9.33, -29.33, -8.00, -28.00, -6.67, -26.67, -5.33,
    -25.33, -4.00, -24.00, -2.67, -22.67, -1.33, -21.33, 0.00,
    -20.00, 1.33, -18.67, 2.67, -17.33, 4.00, -16.00, 5.33,
    -14.67, 6.67, -13.33, 8.00, -12.00, 9.33, -10.67, 10.67,
])  # fmt: skip
# ring (elevation order) of each laser id.
LASER_RING = np.argsort(np.argsort(LASER_ELEVATIONS_DEG)).astype(np.int32)

LASER_PERIOD_S = 1.152e-6  # between consecutive lasers of a firing


@dataclasses.dataclass(frozen=True)
class SensorConfig:
    """HDL-32E parameters.

    Attributes:
      rotation_hz: spin rate, Hz.
      firings_per_rev: azimuth steps per sweep (nuScenes 20 Hz files hold 1,084 per ring).
      min_range: closest measurable return, m; nearer hits are no-returns.
      max_range: farthest return, m.
      range_noise: Gaussian range noise sigma, m.
      range_resolution: range quantisation step, m.
      height: optical centre above the ground under the vehicle, m.
      pitch_deg: mounting pitch (nose down positive), degrees.
      roll_deg: mounting roll, degrees.
      ego_body: whether the vehicle body occludes the lowest lasers.
      dropout_reflectivity: returns whose received intensity (0-1) falls below this are lost.
    """

    rotation_hz: float = 10.0
    firings_per_rev: int = 2168
    min_range: float = 1.0
    max_range: float = 100.0
    range_noise: float = 0.02
    range_resolution: float = 0.002
    height: float = 1.84
    pitch_deg: float = 0.0
    roll_deg: float = 0.0
    ego_body: bool = True
    dropout_reflectivity: float = 0.004

    def __post_init__(self):
        if self.firings_per_rev < 1 or self.rotation_hz <= 0:
            raise ValueError("rotation_hz and firings_per_rev must be positive")
        if not 0 < self.min_range < self.max_range:
            raise ValueError(
                f"need 0 < min_range < max_range, got {self.min_range}, {self.max_range}"
            )


HDL32E_10HZ = SensorConfig(rotation_hz=10.0, firings_per_rev=2168)
HDL32E_20HZ = SensorConfig(rotation_hz=20.0, firings_per_rev=1084)


def sensor_preset(rotation_hz: float) -> SensorConfig:
    """The 10 Hz or 20 Hz preset."""
    if rotation_hz == 10:
        return HDL32E_10HZ
    if rotation_hz == 20:
        return HDL32E_20HZ
    raise ValueError(f"presets exist for 10 and 20 Hz, got {rotation_hz}")


@functools.lru_cache(maxsize=8)
def ray_directions(sensor: SensorConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Unit ray directions of one sweep in the vehicle-aligned frame (cached, read-only).

    Returns:
      ``(directions[F, 32, 3], azimuth[F] radians, time[F, 32] seconds)`` with F firings;
      azimuth grows counter-clockwise from +x, as the HDL-32E spins.
    """
    f = sensor.firings_per_rev
    azimuth = np.arange(f) * (2 * np.pi / f)
    elevation = np.radians(LASER_ELEVATIONS_DEG)
    cos_e = np.cos(elevation)
    d = np.empty((f, 32, 3))
    d[..., 0] = np.cos(azimuth)[:, None] * cos_e[None, :]
    d[..., 1] = np.sin(azimuth)[:, None] * cos_e[None, :]
    d[..., 2] = np.broadcast_to(np.sin(elevation)[None, :], (f, 32))
    if sensor.pitch_deg or sensor.roll_deg:
        d = d @ _mount_rotation(sensor).T
    time = (
        np.arange(f)[:, None] * (1.0 / (sensor.rotation_hz * f))
        + np.arange(32)[None, :] * LASER_PERIOD_S
    )
    for array in (d, azimuth, time):
        array.flags.writeable = False
    return d, azimuth, time


def _mount_rotation(sensor: SensorConfig) -> np.ndarray:
    p, r = np.radians(sensor.pitch_deg), np.radians(sensor.roll_deg)
    pitch = np.array([[np.cos(p), 0, np.sin(p)], [0, 1, 0], [-np.sin(p), 0, np.cos(p)]])
    roll = np.array([[1, 0, 0], [0, np.cos(r), -np.sin(r)], [0, np.sin(r), np.cos(r)]])
    return pitch @ roll
