"""Procedural, seeded scenes: highway, urban, rural, campus and indoor sections.

World frame: x along the road (the ego drives towards +x), y to the left, z up, the ground under
the ego start position at z = 0. Every draw comes from one ``numpy.random.Generator`` seeded by
the caller, so a seed fixes the scene bit for bit.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from jaxfault.config import SCENE_FAMILIES
from jaxfault.sim.raycast import Boxes, Cylinders, Ellipsoids, Ground, Scene, material_id

__all__ = ["FAMILIES", "make_scene", "on_ground"]

FAMILIES = SCENE_FAMILIES  # one list of names, shared with the configs


class _Builder:
    """Collects primitives as rows, then freezes them into arrays."""

    def __init__(
        self,
        rng: np.random.Generator,
        x_range: tuple[float, float],
        ego_path: tuple[float, float] = (0.0, 0.0),
    ):
        self.rng = rng
        self.x_range = x_range
        self.ego_path = ego_path
        self.boxes: list[tuple] = []
        self.cylinders: list[tuple] = []
        self.ellipsoids: list[tuple] = []

    def box(self, x, y, z_low, length, width, height, yaw, material):
        self.boxes.append(
            (
                x,
                y,
                z_low + height / 2,
                length / 2,
                width / 2,
                height / 2,
                yaw,
                material_id(material),
            )
        )

    def cylinder(self, x, y, radius, z_low, z_high, material):
        self.cylinders.append((x, y, radius, z_low, z_high, material_id(material)))

    def ellipsoid(self, x, y, z, rx, ry, rz, porosity, material):
        self.ellipsoids.append((x, y, z, rx, ry, rz, porosity, material_id(material)))

    def along(self, spacing_low, spacing_high):
        """Positions along x with random spacing covering the scene's x range."""
        x0, x1 = self.x_range
        xs = []
        x = x0 + self.rng.uniform(0, spacing_high)
        while x < x1:
            xs.append(x)
            x += self.rng.uniform(spacing_low, spacing_high)
        return xs

    # -- composite objects ------------------------------------------------------------------

    def building_row(
        self, side, x, length, absent, depth, setback, jitter, height, yaw, glass, gap
    ):
        """Buildings along one side (`side` +-1) of the x range from `x` on: each of length
        U(`length`), left out with probability `absent` (a gap), U(`depth`) deep, set back
        `setback` + U(0, `jitter`) m, U(`height`) high, yaw N(0, `yaw`), glass with
        probability `glass`; U(`gap`) m between them."""
        rng = self.rng
        while x < self.x_range[1]:
            size = rng.uniform(*length)
            if rng.random() > absent:
                d = rng.uniform(*depth)
                back = setback + rng.uniform(0, jitter)
                tall = rng.uniform(*height)  # draws in this order: height, yaw, material
                turn = rng.normal(0, yaw)
                material = "glass" if rng.random() < glass else "building"
                self.box(x + size / 2, side * (back + d / 2), 0.0, size, d, tall, turn, material)
            x += size + rng.uniform(*gap)

    def vehicle(self, x, y, yaw):
        kind = self.rng.choice(3, p=[0.7, 0.2, 0.1])
        length, width, height = [(4.5, 1.8, 1.5), (5.2, 2.0, 1.9), (10.0, 2.5, 3.2)][kind]
        s = self.rng.uniform(0.9, 1.1)
        self.box(x, y, 0.25, length * s, width * s, height * s - 0.25, yaw, "vehicle")
        # Wheels and underbody: a lower, narrower box so that low rays see under the body.
        self.box(x, y, 0.0, length * s * 0.8, width * s * 0.9, 0.3, yaw, "vehicle")

    def pedestrian(self, x, y):
        height = self.rng.uniform(1.5, 1.9)
        self.cylinder(x, y, self.rng.uniform(0.2, 0.3), 0.0, height, "person")

    def cyclist(self, x, y):
        self.box(x, y, 0.0, 1.7, 0.5, 1.0, 0.0, "metal")
        self.cylinder(x, y, 0.25, 0.9, 1.8, "person")

    def tree(self, x, y):
        trunk_h = self.rng.uniform(1.5, 3.5)
        self.cylinder(x, y, self.rng.uniform(0.12, 0.35), 0.0, trunk_h + 0.5, "bark")
        r = self.rng.uniform(1.5, 3.5)
        self.ellipsoid(
            x,
            y,
            trunk_h + r * 0.8,
            r,
            r,
            r * self.rng.uniform(0.7, 1.2),
            self.rng.uniform(0.15, 0.45),
            "foliage",
        )

    def bush(self, x, y):
        r = self.rng.uniform(0.5, 1.5)
        self.ellipsoid(
            x,
            y,
            r * 0.5,
            r * self.rng.uniform(1, 2.5),
            r,
            r * 0.7,
            self.rng.uniform(0.1, 0.4),
            "foliage",
        )

    def pole(self, x, y):
        self.cylinder(x, y, self.rng.uniform(0.08, 0.15), 0.0, self.rng.uniform(4, 9), "pole")

    def finish(self, family: str, ground: Ground, seed: int) -> Scene:
        def arr(rows, width):
            return np.array(rows, dtype=np.float64).reshape(-1, width)

        b, c, e = arr(self.boxes, 8), arr(self.cylinders, 6), arr(self.ellipsoids, 8)
        return Scene(
            family=family,
            ground=ground,
            boxes=Boxes(b[:, 0:3], b[:, 3:6], b[:, 6], b[:, 7].astype(np.int64)),
            cylinders=Cylinders(c[:, 0:2], c[:, 2], c[:, 3], c[:, 4], c[:, 5].astype(np.int64)),
            ellipsoids=Ellipsoids(e[:, 0:3], e[:, 3:6], e[:, 6], e[:, 7].astype(np.int64)),
            seed=seed,
        )


def _ground(rng, roughness, road_half_width, near, far) -> Ground:
    n_waves = 4
    wavelength = rng.uniform(2.0, 25.0, n_waves)
    angle = rng.uniform(0, 2 * np.pi, n_waves)
    wave = np.stack([np.cos(angle), np.sin(angle)], axis=1) * (2 * np.pi / wavelength)[:, None]
    return Ground(
        slope=np.tan(np.radians(rng.uniform(-1.5, 1.5, 2))),
        amplitude=rng.uniform(0.3, 1.0, n_waves) * roughness,
        wave=wave,
        phase=rng.uniform(0, 2 * np.pi, n_waves),
        road_half_width=road_half_width,
        material_near=material_id(near),
        material_far=material_id(far),
    )


def _traffic(s: _Builder, lanes_y, density, on_ego_lane_gap=8.0):
    start, stop = s.ego_path
    for y in lanes_y:
        for x in s.along(8.0, 8.0 + 40.0 * (1 - density)):
            if abs(y) < 2 and start - on_ego_lane_gap < x < stop + on_ego_lane_gap:
                continue  # keep the ego's own lane clear around it and along its drive
            s.vehicle(x, y + s.rng.uniform(-0.3, 0.3), s.rng.normal(0, 0.03))


def _urban(s: _Builder):
    rng = s.rng
    half = rng.uniform(4.5, 9.0)  # road half width to the curb
    walk = rng.uniform(3.0, 6.0)  # sidewalk width
    for side in (-1, 1):
        s.box(
            0.5 * sum(s.x_range),
            side * (half + 0.15),
            0.0,
            s.x_range[1] - s.x_range[0],
            0.3,
            0.15,
            0.0,
            "concrete",
        )  # curb
        # Building fronts with gaps (side streets, driveways).
        x = s.x_range[0] + rng.uniform(0, 10)
        s.building_row(side, x, (8, 35), 0.3, (8, 20), half + walk, 8, (4, 20), 0.02, 0.2, (0, 15))
        for x in s.along(6, 25):  # parked cars
            s.vehicle(x, side * (half - 1.1), rng.normal(0, 0.03))
        for x in s.along(8, 30):
            s.tree(x, side * (half + walk * rng.uniform(0.3, 0.6)))
        for x in s.along(15, 40):
            s.pole(x, side * (half + 0.5))
        for x in s.along(4, 20):
            s.pedestrian(x, side * (half + walk * rng.uniform(0.2, 0.9)))
        for x in s.along(30, 90):
            s.cyclist(x, side * (half - 2.2))
    _traffic(s, [-1.8, 1.8] if half > 4.5 else [0.0], density=rng.uniform(0.2, 0.7))
    return _ground(rng, 0.02, half, "asphalt", "concrete")


def _highway(s: _Builder):
    rng = s.rng
    lanes = int(rng.integers(2, 5))
    width = 3.7 * lanes
    lanes_y = [-(i + 0.5) * 3.7 for i in range(lanes)] + [
        (i + 0.5) * 3.7 + 1.5 for i in range(lanes)
    ]
    _traffic(s, lanes_y, density=rng.uniform(0.0, 0.6))
    mid = s.x_range[1] - s.x_range[0]
    centre = 0.5 * sum(s.x_range)
    s.box(centre, 0.75, 0.5, mid, 0.3, 0.35, 0.0, "metal")  # median guard rail
    for side, edge in ((-1, width + 1.0), (1, width + 2.5)):
        s.box(centre, side * edge, 0.45, mid, 0.3, 0.35, 0.0, "metal")
        for x in s.along(4, 4):
            s.cylinder(x, side * edge, 0.06, 0.0, 0.5, "metal")  # guard rail posts
        if rng.random() < 0.4:  # noise barrier
            s.box(
                centre,
                side * (edge + rng.uniform(3, 8)),
                0.0,
                mid,
                0.4,
                rng.uniform(3, 5),
                0.0,
                "concrete",
            )
        for x in s.along(2, 10):
            s.bush(x, side * (edge + rng.uniform(2, 12)))
        for x in s.along(6, 30):
            s.tree(x, side * (edge + rng.uniform(6, 25)))
        for x in s.along(40, 80):
            s.pole(x, side * (edge + 0.8))
    return _ground(rng, 0.015, width + 1.5, "asphalt", "grass")


def _rural(s: _Builder):
    rng = s.rng
    half = rng.uniform(2.8, 4.0)
    for side in (-1, 1):
        for x in s.along(5, 25):
            s.tree(x, side * (half + rng.uniform(1.5, 20)))
        for x in s.along(2, 12):
            s.bush(x, side * (half + rng.uniform(1, 15)))
        for x in s.along(30, 60):
            s.pole(x, side * (half + 1.5))
        if rng.random() < 0.6:  # a farmhouse or barn
            x = rng.uniform(*s.x_range)
            s.box(
                x,
                side * (half + rng.uniform(10, 30)),
                0.0,
                rng.uniform(8, 20),
                rng.uniform(6, 12),
                rng.uniform(4, 8),
                rng.uniform(0, np.pi),
                "building",
            )
        if rng.random() < 0.5:  # a wall or fence line
            s.box(
                0.5 * sum(s.x_range),
                side * (half + rng.uniform(3, 8)),
                0.0,
                s.x_range[1] - s.x_range[0],
                0.3,
                rng.uniform(0.8, 1.5),
                0.0,
                "concrete",
            )
    _traffic(s, [-1.6, 1.6], density=rng.uniform(0.0, 0.3))
    for x in s.along(60, 200):
        s.pedestrian(x, rng.choice([-1, 1]) * (half + 0.6))
    return _ground(rng, 0.05, half, "asphalt", "grass")


def _campus(s: _Builder):
    """A yard, car park or campus: open paved ground, buildings close on some sides, rows of
    parked cars, trees, bushes, poles, bicycles and people; no through traffic."""
    rng = s.rng
    lo, hi = s.x_range
    for side in (-1, 1):
        # Buildings 3-25 m away along both sides, with wide gaps (open sides of the yard).
        x = lo + rng.uniform(0, 20)
        near = rng.uniform(3.0, 25.0)
        s.building_row(side, x, (10, 40), 0.4, (10, 30), near, 6, (3, 15), 0.2, 0.3, (2, 25))
        # Rows of parked cars across the yard, nose in.
        if rng.random() < 0.7:
            row = side * rng.uniform(3.0, max(3.5, near - 2.0))
            for x in s.along(2.6, 6.0):
                if s.ego_path[0] - 6 < x < s.ego_path[1] + 6 and abs(row) < 3.5:
                    continue
                s.vehicle(x, row, np.pi / 2 + rng.normal(0, 0.05))
        for x in s.along(8, 30):
            s.tree(x, side * rng.uniform(2.5, near + 5))
        for x in s.along(5, 20):
            s.bush(x, side * rng.uniform(2.5, near + 3))
        for x in s.along(10, 30):
            s.pole(x, side * rng.uniform(2.5, near))
        for x in s.along(3, 15):
            s.pedestrian(x, side * rng.uniform(2.0, near))
        for x in s.along(15, 40):
            s.cyclist(x, side * rng.uniform(2.0, near))
    return _ground(rng, 0.03, rng.uniform(3.0, 8.0), "concrete", "asphalt")


def _indoor(s: _Builder):
    """A hall, garage, warehouse or lab: floor, four walls with doorways, a ceiling 2.5-8 m
    up, pillars, shelving, parked cars or crates, people. Lidars are run and tested indoors
    as well as on roads: returns come back from all round, the ceiling cuts off the upper
    beams, and the nearest wall may be a few metres away."""
    rng = s.rng
    lo, hi = s.x_range
    half_y = rng.uniform(3.0, 20.0)
    height = rng.uniform(2.5, 8.0)
    x0 = max(lo, s.ego_path[0] - rng.uniform(3.0, 30.0))
    x1 = min(hi, s.ego_path[1] + rng.uniform(3.0, 30.0))
    centre, length = 0.5 * (x0 + x1), x1 - x0
    material = rng.choice(["concrete", "building"])
    for side in (-1, 1):  # long walls, with a doorway or two
        door = rng.uniform(x0, x1)
        for a, b in ((x0, door - 1.0), (door + 1.0, x1)):
            if b > a:
                s.box(0.5 * (a + b), side * (half_y + 0.15), 0.0, b - a, 0.3, height, 0.0, material)
        s.box(centre + side * (length / 2 + 0.15), 0.0, 0.0, 0.3, 2 * half_y, height, 0.0, material)
    s.box(centre, 0.0, height, length + 0.6, 2 * half_y + 0.6, 0.3, 0.0, "concrete")  # ceiling
    for x in s.along(6, 15):  # pillars
        if x0 < x < x1:
            for y in (-half_y / 2, half_y / 2):
                if abs(y) > 2.0:
                    s.cylinder(x, y, rng.uniform(0.2, 0.4), 0.0, height, "concrete")
    for side in (-1, 1):
        if rng.random() < 0.6:  # shelving along a wall
            depth = rng.uniform(0.5, 1.2)
            s.box(centre, side * (half_y - depth / 2 - 0.2), 0.0, length * 0.7, depth,
                  rng.uniform(1.5, min(4.0, height)), 0.0, "metal")  # fmt: skip
        for x in s.along(3, 12):  # cars (a garage) or crates
            y = side * rng.uniform(2.0, max(2.5, half_y - 1.5))
            if not x0 < x < x1 or (s.ego_path[0] - 3 < x < s.ego_path[1] + 3 and abs(y) < 2.5):
                continue
            if rng.random() < 0.4:
                s.vehicle(x, y, rng.normal(0, 0.1))
            else:
                size = rng.uniform(0.4, 1.5)
                s.box(x, y, 0.0, size, size, rng.uniform(0.4, 2.0), rng.uniform(0, 3.14), "metal")
        for x in s.along(4, 15):
            if x0 < x < x1:
                s.pedestrian(x, side * rng.uniform(1.5, max(2.0, half_y - 0.5)))
    return _ground(rng, 0.005, half_y, "concrete", "concrete")


def make_scene(
    seed: int,
    family: str = "urban",
    x_range=(-70.0, 70.0),
    ego_path: tuple[float, float] = (0.0, 0.0),
) -> Scene:
    """A seeded scene of one family over the road section `x_range` (metres).

    Parked and standing traffic is static, so no vehicle is placed in the ego's lane within 8 m
    of `ego_path` (the x span the ego drives over; a point for a single scan): a drive never
    runs into, or through, a car. The default keeps the scan scenes as they always were."""
    if family == "urban":
        build = _urban
    elif family == "highway":
        build = _highway
    elif family == "rural":
        build = _rural
    elif family == "campus":
        build = _campus
    elif family == "indoor":
        build = _indoor
    else:
        raise ValueError(f"scene family must be one of {FAMILIES}, got {family!r}")
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), FAMILIES.index(family)]))
    builder = _Builder(rng, x_range, ego_path)
    ground = build(builder)
    return builder.finish(family, ground, seed)


def on_ground(scene: Scene, piece: float = 10.0) -> Scene:
    """`scene` with every primitive standing on the ground where it is, for drives.

    :func:`make_scene` places objects at heights above z = 0, the ground under the start
    position; the ground slopes (up to 1.5 degrees) and undulates, so far from the start a
    drive would meet buried rails and floating cars. Boxes longer than `piece` metres (rails,
    curbs, walls, long buildings) are cut into pieces of at most that length, each set on the
    ground under its centre, so they follow the slope in steps (a few centimetres each).
    Single scans keep :func:`make_scene`'s scenes as they are (the dataset and the shipped
    model were built on them).
    """
    g, b = scene.ground, scene.boxes
    centres, halves, yaws, materials = [], [], [], []
    for i in range(len(b.yaw)):
        n = max(1, int(np.ceil(2 * b.half[i, 0] / piece)))
        offsets = (np.arange(n) + 0.5) / n * 2 * b.half[i, 0] - b.half[i, 0]
        c, sn = np.cos(b.yaw[i]), np.sin(b.yaw[i])
        centre = np.repeat(b.centre[i][None], n, axis=0)
        centre[:, 0] += c * offsets
        centre[:, 1] += sn * offsets
        centres.append(centre)
        halves.append(np.repeat([[b.half[i, 0] / n, b.half[i, 1], b.half[i, 2]]], n, axis=0))
        yaws.append(np.full(n, b.yaw[i]))
        materials.append(np.full(n, b.material[i]))
    if centres:
        centre = np.concatenate(centres)
        centre[:, 2] += g.height(centre[:, 0], centre[:, 1])
        boxes = Boxes(
            centre, np.concatenate(halves), np.concatenate(yaws), np.concatenate(materials)
        )
    else:
        boxes = b
    c = scene.cylinders
    lift = g.height(c.centre[:, 0], c.centre[:, 1]) if len(c.radius) else np.zeros(0)
    cylinders = Cylinders(c.centre, c.radius, c.z_low + lift, c.z_high + lift, c.material)
    e = scene.ellipsoids
    centre = e.centre.copy()
    if len(centre):
        centre[:, 2] += g.height(centre[:, 0], centre[:, 1])
    ellipsoids = Ellipsoids(centre, e.radii, e.porosity, e.material)
    return dataclasses.replace(scene, boxes=boxes, cylinders=cylinders, ellipsoids=ellipsoids)
