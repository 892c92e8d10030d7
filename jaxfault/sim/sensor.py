"""Spinning-lidar sensor models as data: lasers, firing order and timing, range, mounting, the
imperfections of real units.

Sensor frame: x forward, y left, z up, origin at the optical centre. Laser ``i`` of a firing is
entry ``i`` of :attr:`SensorConfig.elevations_deg` (the firing order); a point's ``ring`` is
the elevation order (0 = lowest beam), as in nuScenes. Everything sensor-specific lives in a
:class:`SensorConfig`; :data:`PRESETS` holds a simulated unit of every entry of the sensor
catalogue (:mod:`jaxfault.sensors`: the published elevation tables and data sheets).
"""

from __future__ import annotations

import dataclasses
import functools

import numpy as np

from jaxfault import sensors

__all__ = [
    "HDL32E_10HZ",
    "HDL32E_20HZ",
    "LASER_ELEVATIONS_DEG",
    "PRESETS",
    "SensorConfig",
    "beam_profile",
    "from_catalogue",
    "ray_directions",
    "sensor_frame",
    "sensor_preset",
]

# HDL-32E laser elevations in firing order (the catalogue's), and each laser's ring.
LASER_ELEVATIONS_DEG = np.array(sensors.HDL32E)
LASER_RING = np.argsort(np.argsort(LASER_ELEVATIONS_DEG)).astype(np.int32)


@dataclasses.dataclass(frozen=True)
class SensorConfig:
    """One spinning lidar: geometry, timing, range model, mounting and imperfections.

    Attributes:
      name: the preset's name (informative).
      elevations_deg: elevation of each laser in firing order, degrees.
      rotation_hz: spin rate, Hz.
      firings_per_rev: azimuth steps per sweep (an HDL-32E gives 2,168 at 10 Hz, 1,084 at 20).
      firing_period_s: time between consecutive lasers of a firing, seconds.
      min_range: closest measurable return, m; nearer hits are no-returns.
      max_range: farthest return, m.
      range_noise: Gaussian range noise sigma, m.
      range_resolution: range quantisation step, m.
      height: optical centre above the ground under the vehicle, m.
      pitch_deg: mounting pitch (nose down positive), degrees.
      roll_deg: mounting roll, degrees.
      ego_body: whether the vehicle body occludes the lowest lasers.
      dropout_reflectivity: returns whose received intensity (0-1) falls below this are lost.
      beam_dropout: mean share of returns each beam loses at random; each beam's own rate is
        drawn around it (see :func:`beam_profile`) and is higher on dark surfaces.
      gap_rate: chance per firing that a beam starts a run of 2-8 missing slots.
      near_loss: share of returns lost at 1 m, falling linearly to none at 4 m (receiver
        saturation and parallax close to the sensor).
      weak_beams: beams whose detection threshold is 10 times higher and which lose a further
        30-60 % of their returns.
      unit_seed: fixes one physical unit's per-beam imperfections (the same over a drive).
      mount_block_deg: lasers at or below this elevation (degrees) hit the sensor's own mount
        (a table, tripod, roof rack or bracket) closer than the minimum range, within the
        azimuth window `mount_block_azimuth`: no return. None for a free view.
      mount_block_azimuth: (centre, width) of that window, degrees (360 = all round).
      blocks: the rig's own static occlusions, each ``(low, high, centre, width)``: lasers
        whose elevation lies in [low, high] degrees hit something of the rig closer than the
        minimum range within ``width`` degrees of azimuth around ``centre`` (a second unit, a
        mast, a bracket, the vehicle's body beside a low unit): no return there, every sweep.
      absent_lasers: lasers (firing-order indices) that never return on this unit.
      returns: the return mode, 1 (single) or 2 (dual: strongest and last, both reported for
        every firing, the same point twice where one surface took the beam, as Hesai and
        Velodyne units in dual mode do).
    """

    name: str = "HDL-32E"
    elevations_deg: tuple[float, ...] = sensors.HDL32E
    rotation_hz: float = 10.0
    firings_per_rev: int = 2168
    firing_period_s: float = 1.152e-6
    min_range: float = 1.0
    max_range: float = 100.0
    range_noise: float = 0.02
    range_resolution: float = 0.002
    height: float = 1.84
    pitch_deg: float = 0.0
    roll_deg: float = 0.0
    ego_body: bool = True
    dropout_reflectivity: float = 0.004
    beam_dropout: float = 0.0
    gap_rate: float = 0.0
    near_loss: float = 0.0
    weak_beams: int = 0
    unit_seed: int = 0
    mount_block_deg: float | None = None
    mount_block_azimuth: tuple[float, float] = (0.0, 360.0)
    blocks: tuple[tuple[float, float, float, float], ...] = ()
    absent_lasers: tuple[int, ...] = ()
    returns: int = 1

    def __post_init__(self):
        if self.firings_per_rev < 1 or self.rotation_hz <= 0:
            raise ValueError("rotation_hz and firings_per_rev must be positive")
        if not 0 < self.min_range < self.max_range:
            raise ValueError(
                f"need 0 < min_range < max_range, got {self.min_range}, {self.max_range}"
            )
        if len(self.elevations_deg) < 1:
            raise ValueError("a sensor needs at least one laser")
        if self.returns not in (1, 2):
            raise ValueError(f"returns must be 1 (single) or 2 (dual), got {self.returns}")
        if any(not 0 <= i < len(self.elevations_deg) for i in self.absent_lasers):
            raise ValueError(f"absent_lasers must be laser indices in [0, {self.n_lasers})")
        if any(len(b) != 4 or b[0] > b[1] for b in self.blocks):
            raise ValueError("each block is (low, high, centre, width) with low <= high")
        if not 0 <= self.weak_beams <= len(self.elevations_deg):
            raise ValueError(f"weak_beams must be in [0, {len(self.elevations_deg)}]")
        for name in ("beam_dropout", "gap_rate", "near_loss"):
            if not 0.0 <= getattr(self, name) < 1.0:
                raise ValueError(f"{name} must be in [0, 1), got {getattr(self, name)}")

    @property
    def n_lasers(self) -> int:
        return len(self.elevations_deg)

    @property
    def laser_ring(self) -> np.ndarray:
        """(L,) int32: the ring (elevation order, 0 = lowest) of each laser in firing order."""
        return np.argsort(np.argsort(self.elevations_deg, kind="stable"), kind="stable").astype(
            np.int32
        )

    @property
    def expected_returns(self) -> int:
        """Firing slots per sweep: the most returns the sensor can give."""
        return self.firings_per_rev * self.n_lasers


def from_catalogue(sensor: sensors.Sensor, **mount) -> SensorConfig:
    """The simulated unit of a catalogue entry (:mod:`jaxfault.sensors`): its datasheet facts,
    with `mount` and imperfection fields (``height``, ``pitch_deg``, ...) as given."""
    return SensorConfig(
        name=sensor.name,
        elevations_deg=sensor.elevations_deg,
        rotation_hz=sensor.rotation_hz,
        firings_per_rev=sensor.firings_per_rev,
        firing_period_s=sensor.firing_period_s,
        min_range=sensor.min_range,
        max_range=sensor.max_range,
        **mount,
    )


# The simulated units: every catalogue entry, at its rate; KITTI's HDL-64E sits 1.73 m up.
_MOUNTS = {"hdl64e": {"height": 1.73}}
PRESETS: dict[str, SensorConfig] = {
    key: from_catalogue(entry, **_MOUNTS.get(key, {})) for key, entry in sensors.CATALOGUE.items()
}
HDL32E_10HZ = PRESETS["hdl32e"]
HDL32E_20HZ = PRESETS["hdl32e_20hz"]


def at_rate(sensor: SensorConfig, rotation_hz: float) -> SensorConfig:
    """The same sensor spun at `rotation_hz`: the firing rate is fixed, so the firings per
    turn scale by ``sensor.rotation_hz / rotation_hz``."""
    firings = max(16, round(sensor.firings_per_rev * sensor.rotation_hz / rotation_hz))
    return dataclasses.replace(sensor, rotation_hz=float(rotation_hz), firings_per_rev=firings)


def sensor_preset(name: str | float) -> SensorConfig:
    """A preset by name (a key of :data:`PRESETS`), or the HDL-32E at 10 or 20 Hz by rate."""
    if isinstance(name, str):
        if name not in PRESETS:
            raise ValueError(f"unknown sensor preset {name!r}; known: {sorted(PRESETS)}")
        return PRESETS[name]
    if name == 10:
        return HDL32E_10HZ
    if name == 20:
        return HDL32E_20HZ
    raise ValueError(f"HDL-32E presets exist for 10 and 20 Hz, got {name}")


@functools.lru_cache(maxsize=16)
def ray_directions(sensor: SensorConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Unit ray directions of one sweep in the vehicle-aligned frame (cached, read-only).

    Returns:
      ``(directions[F, L, 3], azimuth[F] radians, time[F, L] seconds)`` with F firings and L
      lasers; azimuth grows counter-clockwise from +x.
    """
    f, n = sensor.firings_per_rev, sensor.n_lasers
    azimuth = np.arange(f) * (2 * np.pi / f)
    elevation = np.radians(np.asarray(sensor.elevations_deg))
    cos_e = np.cos(elevation)
    d = np.empty((f, n, 3))
    d[..., 0] = np.cos(azimuth)[:, None] * cos_e[None, :]
    d[..., 1] = np.sin(azimuth)[:, None] * cos_e[None, :]
    d[..., 2] = np.broadcast_to(np.sin(elevation)[None, :], (f, n))
    if sensor.pitch_deg or sensor.roll_deg:
        d = d @ _mount_rotation(sensor).T
    time = (
        np.arange(f)[:, None] * (1.0 / (sensor.rotation_hz * f))
        + np.arange(n)[None, :] * sensor.firing_period_s
    )
    for array in (d, azimuth, time):
        array.flags.writeable = False
    return d, azimuth, time


def beam_profile(sensor: SensorConfig) -> tuple[np.ndarray, np.ndarray]:
    """Per-laser imperfections of one unit, fixed by ``sensor.unit_seed``.

    Returns:
      ``(dropout[L], threshold_scale[L])``: each laser's random loss rate (the sensor's
      ``beam_dropout`` times a Gamma(2) draw of mean 1, so some beams lose several times more
      than others; weak beams add U[0.3, 0.6]) and the factor on its detection threshold (10
      for weak beams, else 1).
    """
    rng = np.random.default_rng(np.random.SeedSequence([int(sensor.unit_seed), 11]))
    n = sensor.n_lasers
    dropout = sensor.beam_dropout * rng.gamma(2.0, 0.5, n)
    scale = np.ones(n)
    weak = rng.permutation(n)[: sensor.weak_beams]
    dropout[weak] += rng.uniform(0.3, 0.6, len(weak))
    scale[weak] = 10.0
    return np.clip(dropout, 0.0, 0.95), scale


def sensor_frame(sensor: SensorConfig, directions: np.ndarray) -> np.ndarray:
    """`directions` (..., 3) of the vehicle-aligned frame (:func:`ray_directions`) in the
    sensor's own frame, where a driver reports its points (the mount's pitch and roll undone)."""
    if not (sensor.pitch_deg or sensor.roll_deg):
        return directions
    return directions @ _mount_rotation(sensor)


def _mount_rotation(sensor: SensorConfig) -> np.ndarray:
    p, r = np.radians(sensor.pitch_deg), np.radians(sensor.roll_deg)
    pitch = np.array([[np.cos(p), 0, np.sin(p)], [0, 1, 0], [-np.sin(p), 0, np.cos(p)]])
    roll = np.array([[1, 0, 0], [0, np.cos(r), -np.sin(r)], [0, np.sin(r), np.cos(r)]])
    return pitch @ roll
