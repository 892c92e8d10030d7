"""Moving traffic and the ego's path for simulated drives.

A drive (:func:`jaxfault.sim.simulate_sequence`) is a static scene plus actors that move at
constant velocity: vehicles overtaking the ego and oncoming ones (some passing within a few
metres), a bus or truck keeping pace alongside, cyclists, and pedestrians crossing the road
ahead, timed to clear the ego's lane before it arrives. An urban drive may turn left at a
junction (a cross street cut through the scene), so that the scene rotates past the sensor.

Everything is drawn from ``numpy.random.Generator`` streams of the drive's seed, apart from the
scene's own stream, so a static scene stays what it was without traffic.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from jaxfault.sim.raycast import Boxes, Cylinders, Scene, material_id

__all__ = ["Path", "Traffic", "clear_corridor", "make_path", "make_traffic", "with_cross_street"]

_TRAFFIC_STREAM = 77
_PATH_STREAM = 78
_CROSS_HALF_WIDTH = 8.0  # a cross street with its sidewalks, metres either side of its axis
_TURN_RADIUS = (10.0, 14.0)


@dataclasses.dataclass(frozen=True)
class Path:
    """The ego's path: along +x at ``y = lane_y``, then (``turn_at`` not None) a left turn of
    radius `radius` starting at x = `turn_at`, then along +y."""

    lane_y: float = 0.0
    turn_at: float | None = None
    radius: float = 12.0

    def pose(self, s: float) -> tuple[float, float, float]:
        """``(x, y, yaw)`` after `s` metres of driving."""
        if self.turn_at is None or s <= self.turn_at:
            return float(s), self.lane_y, 0.0
        arc = 0.5 * np.pi * self.radius
        if s <= self.turn_at + arc:
            theta = (s - self.turn_at) / self.radius
            x = self.turn_at + self.radius * np.sin(theta)
            return float(x), self.lane_y + self.radius * (1 - np.cos(theta)), float(theta)
        y = self.lane_y + self.radius + (s - self.turn_at - arc)
        return self.turn_at + self.radius, float(y), 0.5 * np.pi

    @property
    def cross_street(self) -> float | None:
        """x of the cross street's axis (None without a turn)."""
        return None if self.turn_at is None else self.turn_at + self.radius


def make_path(seed: int, family: str, travel: float, *, turn: bool | None = None) -> Path:
    """The ego's path over `travel` metres. Highway drives keep to a lane (1.85 m right of
    the median side), the others drive along y = 0. Urban drives turn left at a junction
    with probability 1/2 when `turn` is None (and when True); the turn starts 30-50 % of the
    way along; `turn` True forces a turn, False none."""
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), _PATH_STREAM]))
    draw, where, radius = rng.random(), rng.uniform(0.3, 0.5), rng.uniform(*_TURN_RADIUS)
    lane_y = -1.85 if family == "highway" else 0.0
    if turn is None:
        turn = family == "urban" and draw < 0.5
    if not turn or travel < 2 * radius:
        return Path(lane_y)
    return Path(lane_y, turn_at=where * travel, radius=radius)


def clear_corridor(scene: Scene, x_centre: float, half_width: float) -> Scene:
    """The scene with the band ``|x - x_centre| < half_width`` cleared for a cross street:
    boxes that reach into it are cut back to its edges (long ones, such as curbs and rails,
    keep both ends), cylinders and ellipsoids in it removed."""
    lo, hi = x_centre - half_width, x_centre + half_width
    b = scene.boxes
    extent = np.abs(np.cos(b.yaw)) * b.half[:, 0] + np.abs(np.sin(b.yaw)) * b.half[:, 1]
    left, right = b.centre[:, 0] - extent, b.centre[:, 0] + extent
    rows = []
    for i in range(len(b.yaw)):
        if right[i] <= lo or left[i] >= hi:
            rows.append((b.centre[i], b.half[i], b.yaw[i], b.material[i]))
            continue
        for a, z in ((left[i], lo), (hi, right[i])):  # the parts left of and right of the band
            if z - a > 0.2:
                centre = np.array([0.5 * (a + z), b.centre[i, 1], b.centre[i, 2]])
                half = np.array([0.5 * (z - a), b.half[i, 1], b.half[i, 2]])
                rows.append((centre, half, 0.0, b.material[i]))
    boxes = Boxes(
        np.array([r[0] for r in rows]).reshape(-1, 3),
        np.array([r[1] for r in rows]).reshape(-1, 3),
        np.array([r[2] for r in rows], np.float64),
        np.array([r[3] for r in rows], np.int64),
    )
    c, e = scene.cylinders, scene.ellipsoids
    keep_c = np.abs(c.centre[:, 0] - x_centre) >= half_width + c.radius
    keep_e = np.abs(e.centre[:, 0] - x_centre) >= half_width + e.radii[:, 0]
    return dataclasses.replace(
        scene,
        boxes=boxes,
        cylinders=_select(c, keep_c),
        ellipsoids=_select(e, keep_e),
    )


def _select(primitives, keep: np.ndarray):
    """The rows `keep` of a primitive family (every field is an array with one row each)."""
    fields = dataclasses.fields(primitives)
    return type(primitives)(*(getattr(primitives, f.name)[keep] for f in fields))


def with_cross_street(scene: Scene, path: Path) -> Scene:
    """`scene` with the cross street that `path` turns into cut through it (unchanged for a
    straight path)."""
    if path.cross_street is None:
        return scene
    return clear_corridor(scene, path.cross_street, _CROSS_HALF_WIDTH)


@dataclasses.dataclass(frozen=True)
class Traffic:
    """Actors moving at constant velocity: box rows ``(x, y, z_centre, hx, hy, hz, yaw,
    material)`` with velocities (M, 2) m/s, and cylinder rows ``(x, y, radius, z_low,
    z_high, material)`` with velocities (K, 2)."""

    boxes: np.ndarray
    box_velocity: np.ndarray
    cylinders: np.ndarray
    cylinder_velocity: np.ndarray

    def __len__(self) -> int:
        return len(self.boxes) + len(self.cylinders)

    def scene_at(self, scene: Scene, t: float) -> Scene:
        """`scene` with the actors where they are at time `t` (seconds from the start),
        standing on its ground."""
        if not len(self):
            return scene
        b = self.boxes.copy()
        b[:, :2] += self.box_velocity * t
        b[:, 2] += scene.ground.height(b[:, 0], b[:, 1])  # on the ground where they are
        c = self.cylinders.copy()
        c[:, :2] += self.cylinder_velocity * t
        lift = scene.ground.height(c[:, 0], c[:, 1])
        c[:, 3] += lift
        c[:, 4] += lift
        s, sc = scene.boxes, scene.cylinders
        boxes = Boxes(
            np.concatenate([s.centre, b[:, 0:3]]),
            np.concatenate([s.half, b[:, 3:6]]),
            np.concatenate([s.yaw, b[:, 6]]),
            np.concatenate([s.material, b[:, 7].astype(np.int64)]),
        )
        cylinders = Cylinders(
            np.concatenate([sc.centre, c[:, 0:2]]),
            np.concatenate([sc.radius, c[:, 2]]),
            np.concatenate([sc.z_low, c[:, 3]]),
            np.concatenate([sc.z_high, c[:, 4]]),
            np.concatenate([sc.material, c[:, 5].astype(np.int64)]),
        )
        return dataclasses.replace(scene, boxes=boxes, cylinders=cylinders)


class _Actors:
    """Collects actor rows; each actor (a vehicle's body and underbody, a cyclist's bicycle
    and rider) is one group, kept or dropped whole."""

    def __init__(self):
        self.boxes, self.box_v, self.cyl, self.cyl_v = [], [], [], []
        self.box_group, self.cyl_group, self.groups = [], [], 0

    def _box(self, row, velocity):
        self.boxes.append(row)
        self.box_v.append(velocity)
        self.box_group.append(self.groups)

    def _cylinder(self, row, velocity):
        self.cyl.append(row)
        self.cyl_v.append(velocity)
        self.cyl_group.append(self.groups)

    def vehicle(self, rng, x, y, vx, kind=None):
        kind = rng.choice(3, p=[0.7, 0.2, 0.1]) if kind is None else kind
        length, width, height = [(4.5, 1.8, 1.5), (5.2, 2.0, 1.9), (10.0, 2.5, 3.2)][kind]
        s = rng.uniform(0.9, 1.1)
        yaw = 0.0 if vx >= 0 else np.pi
        mat = material_id("vehicle")
        body_h = height * s - 0.25
        v = (vx, 0.0)
        self._box((x, y, 0.25 + body_h / 2, length * s / 2, width * s / 2, body_h / 2, yaw, mat), v)
        self._box((x, y, 0.15, length * s * 0.4, width * s * 0.45, 0.15, yaw, mat), v)
        self.groups += 1

    def pedestrian(self, rng, x, y, vx, vy):
        height = rng.uniform(1.5, 1.9)
        self._cylinder((x, y, rng.uniform(0.2, 0.3), 0.0, height, material_id("person")), (vx, vy))
        self.groups += 1

    def cyclist(self, rng, x, y, vx):
        self._box((x, y, 0.5, 0.85, 0.25, 0.5, 0.0, material_id("metal")), (vx, 0.0))
        self._cylinder((x, y, 0.25, 0.9, 1.8, material_id("person")), (vx, 0.0))
        self.groups += 1

    def freeze(self, path: Path, speed: float, duration: float) -> Traffic:
        """The actors, without any whose footprint comes within 0.4 m of the ego's body (4.4 m
        x 1.9 m) at any time of the drive: nothing drives into, through or against it."""

        def arr(rows, width):
            return np.array(rows, np.float64).reshape(-1, width)

        b, bv, c, cv = arr(self.boxes, 8), arr(self.box_v, 2), arr(self.cyl, 6), arr(self.cyl_v, 2)
        times = np.arange(0.0, duration + 0.05, 0.05)
        poses = np.array([path.pose(speed * t) for t in times]).reshape(-1, 3)
        cos, sin = np.abs(np.cos(poses[:, 2])), np.abs(np.sin(poses[:, 2]))
        ego_hx, ego_hy = 2.2 * cos + 0.95 * sin, 2.2 * sin + 0.95 * cos

        def hits(xy, velocity, hx, hy):
            pos = xy[:, None, :] + velocity[:, None, :] * times[None, :, None]  # (M, T, 2)
            near_x = np.abs(pos[..., 0] - poses[None, :, 0]) < hx[:, None] + ego_hx[None] + 0.4
            near_y = np.abs(pos[..., 1] - poses[None, :, 1]) < hy[:, None] + ego_hy[None] + 0.4
            return np.any(near_x & near_y, axis=1)

        # Actors are axis-aligned (yaw 0 or pi): half sizes along x and y are hx, hy.
        bad = set(np.asarray(self.box_group, int)[hits(b[:, :2], bv, b[:, 3], b[:, 4])])
        bad |= set(np.asarray(self.cyl_group, int)[hits(c[:, :2], cv, c[:, 2], c[:, 2])])
        keep_b = ~np.isin(np.asarray(self.box_group, int), list(bad))
        keep_c = ~np.isin(np.asarray(self.cyl_group, int), list(bad))
        return Traffic(b[keep_b], bv[keep_b], c[keep_c], cv[keep_c])


def make_traffic(
    seed: int, family: str, path: Path, duration: float, speed: float, half_width: float
) -> Traffic:
    """Moving actors for a drive of `duration` seconds at `speed` m/s on `path`; the road's
    half width is `half_width` (the scene's ``ground.road_half_width``).

    Lanes are taken relative to the ego's (``path.lane_y``): vehicles overtake 2.8 m (urban,
    rural) or 3.7 m (highway) to its right and oncoming ones pass the same distance to its
    left, so that the nearest pass within a metre or two of its side. Indoor scenes get
    people walking only."""
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), _TRAFFIC_STREAM]))
    a = _Actors()
    if family == "indoor":
        for _ in range(rng.integers(0, 4)):
            a.pedestrian(rng, rng.uniform(-5, speed * duration + 10), rng.uniform(-6, 6),
                         rng.uniform(-1.4, 1.4), rng.uniform(-1.4, 1.4))  # fmt: skip
        return a.freeze(path, speed, duration)
    offset = 3.7 if family == "highway" else 2.8
    y0 = path.lane_y
    counts = {"highway": (2, 7), "urban": (1, 5), "rural": (0, 3), "campus": (0, 2)}
    low, high = counts.get(family, (1, 4))
    reach = speed * duration
    for _ in range(rng.integers(low, high + 1)):  # overtaking: from behind, faster
        v = speed + rng.uniform(2.0, 8.0)
        x0 = -rng.uniform(5.0, 0.8 * (v - speed) * duration + 5.0)
        a.vehicle(rng, x0, y0 - offset + rng.uniform(-0.2, 0.2), v)
    for _ in range(rng.integers(low, high + 1)):  # oncoming: meet the ego during the drive
        v = rng.uniform(0.5, 1.2) * max(speed, 5.0)
        x0 = rng.uniform(0.1, 0.9) * (v + speed) * duration
        a.vehicle(rng, x0, y0 + offset + rng.uniform(-0.2, 0.2), -v)
    if family in ("urban", "highway") and rng.random() < 0.3:  # a bus or truck alongside
        a.vehicle(rng, rng.uniform(-8.0, 8.0), y0 - offset, speed + rng.uniform(-0.5, 0.5), 2)
    if family in ("urban", "rural", "campus"):
        for _ in range(rng.integers(0, 3)):
            a.cyclist(rng, rng.uniform(-10, reach), -(half_width - 1.0), rng.uniform(3.0, 6.0))
    if family in ("urban", "campus", "rural"):
        for _ in range(rng.integers(0, 4 if family != "rural" else 2)):
            # Crosses at x_c, walking 1.4 m/s across; it leaves the ego's lane (|y - y0| < 2.5)
            # at least 0.5 s before the ego comes within 6 m of x_c.
            x_c = rng.uniform(10.0, reach + 30.0)
            vy = rng.choice([-1.0, 1.0]) * rng.uniform(1.0, 1.6)
            arrive = max(0.0, (x_c - 6.0) / max(speed, 0.1) - 0.5)
            leave = arrive - rng.uniform(0.0, 4.0)  # when it is 2.5 m past the lane's centre
            y_at_leave = y0 + np.sign(vy) * 2.5
            a.pedestrian(rng, x_c, y_at_leave - vy * leave, 0.0, vy)
    return a.freeze(path, speed, duration)
