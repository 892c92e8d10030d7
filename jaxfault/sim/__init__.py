"""Spinning-lidar scan simulator: the built-in source of normal scans.

``simulate_scan(seed, scene="urban", sensor=...)`` ray-casts one sweep of a sensor preset
(:data:`PRESETS`; the Velodyne HDL-32E by default) through a
procedural scene (:mod:`jaxfault.sim.scene`) with the sensor model of
:mod:`jaxfault.sim.sensor`. ``simulate_sequence(seed, n_frames)`` drives the ego vehicle through
one scene. The same seed gives a bit-identical result in any process.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from jaxfault.io import PointCloud
from jaxfault.sim.raycast import Scene, cast
from jaxfault.sim.scene import FAMILIES, make_scene, on_ground
from jaxfault.sim.sensor import (
    HDL32E_10HZ,
    HDL32E_20HZ,
    LASER_ELEVATIONS_DEG,
    PRESETS,
    SensorConfig,
    at_rate,
    beam_profile,
    ray_directions,
    sensor_frame,
    sensor_preset,
)
from jaxfault.sim.traffic import Path, Traffic, make_path, make_traffic, with_cross_street

__all__ = [
    "FAMILIES",
    "HDL32E_10HZ",
    "HDL32E_20HZ",
    "LASER_ELEVATIONS_DEG",
    "PRESETS",
    "Frame",
    "Path",
    "Traffic",
    "SensorConfig",
    "at_rate",
    "make_scene",
    "sensor_preset",
    "simulate_scan",
    "simulate_sequence",
]

_NOISE_STREAM = 1_000  # SeedSequence branch for per-sweep measurement noise

# Typical speeds per scene family, m/s.
_SPEED = {"urban": 8.0, "highway": 25.0, "rural": 15.0}


@dataclasses.dataclass(frozen=True)
class Frame:
    """One sweep of a simulated drive: index, timestamp (s), distance driven (m), cloud, and
    the ego's pose ``(x, y, yaw)`` in the scene (metres, radians)."""

    index: int
    timestamp: float
    position: float
    cloud: PointCloud
    pose: tuple[float, float, float] = (0.0, 0.0, 0.0)


def _sweep(
    scene: Scene,
    sensor: SensorConfig,
    rng: np.random.Generator,
    position: tuple[float, float],
    returns_only: bool,
    night: bool,
    yaw: float = 0.0,
) -> PointCloud:
    directions, _, time = ray_directions(sensor)
    origin = np.array([position[0], position[1], sensor.height])
    origin[2] += scene.ground.height(np.array(position[0]), np.array(position[1]))
    t, reflectivity, cos_inc = cast(
        scene, directions, origin, rng, ego_body=sensor.ego_body, yaw=yaw
    )
    n_f, n_l = t.shape
    measured = t + rng.normal(0.0, sensor.range_noise, t.shape)
    measured = np.round(measured / sensor.range_resolution) * sensor.range_resolution
    received = reflectivity * cos_inc
    # Dark or grazing targets far away return too little light to trigger a detection.
    with np.errstate(invalid="ignore", divide="ignore"):
        signal = received * np.minimum(1.0, (40.0 / measured) ** 2)
    ok = (
        np.isfinite(measured)
        & (measured >= sensor.min_range)
        & (measured <= sensor.max_range)
        & (signal >= sensor.dropout_reflectivity)
    )
    noise = 0.25 if night else 0.08
    intensity = np.clip(np.round(255.0 * received * (1 + rng.normal(0, noise, t.shape))), 0, 255)
    ok &= ~_imperfect_losses(sensor, rng, signal, reflectivity, measured)
    ok &= ~_mount_blocked(sensor)
    # The sensor reports points in its own frame, whatever its mounting: a tilted unit sees a
    # tilted world, its lasers' cones stay where they are.
    xyz = sensor_frame(sensor, directions) * np.where(ok, measured, 0.0)[..., None]
    ring = np.broadcast_to(sensor.laser_ring[None, :], (n_f, n_l))
    intensity = np.where(ok, intensity, 0.0)
    keep = ok.reshape(-1) if returns_only else np.ones(n_f * n_l, bool)
    fields = [xyz.reshape(-1, 3), intensity.reshape(-1), ring.reshape(-1), time.reshape(-1)]
    fields = [np.compress(keep, f, axis=0) for f in fields]  # quicker than a boolean mask
    if sensor.returns == 2:
        # Dual return (strongest and last): one surface took the whole beam, so the unit
        # reports the same point twice, next to each other as drivers order them.
        fields = [np.repeat(f, 2, axis=0) for f in fields]
    return PointCloud(xyz=fields[0], intensity=fields[1], ring=fields[2], time=fields[3])


def _imperfect_losses(sensor, rng, signal, reflectivity, measured) -> np.ndarray:
    """(F, L) returns a real unit loses that an ideal one would give: weak beams' higher
    threshold, per-beam random loss (more on dark surfaces), runs of 2-8 missing slots, and
    near-range losses. Draws nothing when the sensor has no imperfections, so clean presets
    give the same sweeps as before these existed."""
    lost = np.zeros(signal.shape, bool)
    if sensor.beam_dropout or sensor.weak_beams:
        dropout, scale = beam_profile(sensor)
        with np.errstate(invalid="ignore"):
            lost |= signal < sensor.dropout_reflectivity * scale[None, :]
        dark = 1.5 - np.clip(np.nan_to_num(reflectivity), 0.0, 1.0)
        lost |= rng.random(signal.shape) < dropout[None, :] * dark
    if sensor.gap_rate:
        firing, laser = np.nonzero(rng.random(signal.shape) < sensor.gap_rate)
        length = rng.integers(2, 9, len(firing))
        for j in range(8):
            sel = length > j
            lost[(firing[sel] + j) % signal.shape[0], laser[sel]] = True
    if sensor.near_loss:
        with np.errstate(invalid="ignore"):
            p = sensor.near_loss * np.clip((4.0 - np.nan_to_num(measured, nan=99.0)) / 3.0, 0, 1)
        lost |= rng.random(signal.shape) < p
    return lost


def _mount_blocked(sensor: SensorConfig) -> np.ndarray:
    """(F, L) rays that hit the sensor's own mount or rig (``SensorConfig.mount_block_deg``,
    ``blocks``) or come from a laser the unit lacks (``absent_lasers``)."""
    _, azimuth, _ = ray_directions(sensor)
    blocked = np.zeros((len(azimuth), sensor.n_lasers), bool)
    elevation = np.asarray(sensor.elevations_deg)
    windows = list(sensor.blocks)
    if sensor.mount_block_deg is not None:
        windows.append((-np.inf, sensor.mount_block_deg, *sensor.mount_block_azimuth))
    for low, high, centre, width in windows:
        offset = np.abs((np.degrees(azimuth) - centre + 180.0) % 360.0 - 180.0)
        blocked |= (offset <= width / 2.0)[:, None] & ((elevation >= low) & (elevation <= high))
    blocked[:, list(sensor.absent_lasers)] = True
    return blocked


def _is_night(seed: int, night: bool | None) -> bool:
    if night is not None:
        return night
    return bool(np.random.default_rng(np.random.SeedSequence([int(seed), 7])).random() < 0.3)


def simulate_scan(
    seed: int,
    scene: str | Scene = "urban",
    *,
    sensor: SensorConfig = HDL32E_10HZ,
    returns_only: bool = True,
    night: bool | None = None,
) -> PointCloud:
    """One normal sweep of `sensor`.

    Args:
      seed: fixes the scene (when `scene` is a family name), day or night, and the noise.
      scene: a family in :data:`FAMILIES` or a prebuilt :class:`~jaxfault.sim.raycast.Scene`.
      sensor: any :class:`SensorConfig`; :data:`HDL32E_10HZ` by default, see :data:`PRESETS`.
      returns_only: keep only returns (default), or one point per firing and laser with
        no-returns at the origin (the nuScenes convention).
      night: intensity noise of night driving; drawn from the seed (30 % of scans) when None.

    Returns:
      A :class:`~jaxfault.io.PointCloud` in the sensor frame (x forward, y left, z up) with
      intensity 0-255, ring (0 = lowest laser) and time (s since the sweep start) filled.
    """
    if isinstance(scene, str):
        scene = make_scene(seed, scene)
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), _NOISE_STREAM]))
    return _sweep(scene, sensor, rng, (0.0, 0.0), returns_only, _is_night(seed, night))


def simulate_sequence(
    seed: int,
    n_frames: int,
    scene: str = "urban",
    *,
    sensor: SensorConfig = HDL32E_10HZ,
    speed: float | None = None,
    returns_only: bool = True,
    start_time: float = 0.0,
    traffic: bool = True,
    turn: bool | None = None,
) -> list[Frame]:
    """A drive through one scene at `speed` m/s, with moving traffic.

    The ego drives along +x (highway drives keep to a lane); an urban drive turns left at a
    junction with probability 1/2 (`turn` None; True or False forces it), onto a cross street
    cut through the scene. With `traffic`, vehicles overtake and oncome (some within a metre
    or two of the ego's side), a bus or truck may keep pace alongside, cyclists ride by and
    pedestrians cross ahead (:mod:`jaxfault.sim.traffic`); the scene itself stays put, its
    objects set on the sloping ground (:func:`jaxfault.sim.scene.on_ground`).
    Frame ``i`` is taken at ``start_time + i / sensor.rotation_hz`` seconds, with noise seeded by
    ``(seed, i)``, so any frame can be regenerated alone.
    """
    if n_frames < 1:
        raise ValueError(f"n_frames must be at least 1, got {n_frames}")
    speed = _SPEED.get(scene, 10.0) if speed is None else float(speed)
    period = 1.0 / sensor.rotation_hz
    travel = speed * period * (n_frames - 1)
    path = make_path(seed, scene, travel, turn=turn)
    straight = travel if path.turn_at is None else path.cross_street
    world = make_scene(seed, scene, x_range=(-70.0, 70.0 + travel), ego_path=(0.0, straight))
    world = on_ground(with_cross_street(world, path))
    duration = period * (n_frames - 1)
    actors = (
        make_traffic(seed, scene, path, duration, speed, world.ground.road_half_width)
        if traffic
        else None
    )
    night = _is_night(seed, None)
    frames = []
    for i in range(n_frames):
        rng = np.random.default_rng(np.random.SeedSequence([int(seed), _NOISE_STREAM, i]))
        s = speed * period * i
        x, y, yaw = path.pose(s)
        now = world if actors is None else actors.scene_at(world, i * period)
        cloud = _sweep(now, sensor, rng, (x, y), returns_only, night, yaw)
        frames.append(Frame(i, start_time + i * period, s, cloud, (x, y, yaw)))
    return frames
