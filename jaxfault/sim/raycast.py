"""Vectorised ray casting of one sweep against a procedural scene (numpy, no per-ray loops).

A scene is a ground height field plus three primitive families held as arrays: yawed boxes
(buildings, walls, vehicles, guard rails, curbs), vertical cylinders (trunks, poles, people) and
ellipsoids (tree crowns, bushes; porous). Each primitive is tested only against the firings whose
azimuth falls inside its angular extent seen from the sensor, so the cost is the sum of the
primitives' angular widths, not rays x primitives.
"""

from __future__ import annotations

import dataclasses
import functools

import numpy as np

from jaxfault.geometry import ranges

__all__ = ["MATERIALS", "Boxes", "Cylinders", "Ellipsoids", "Ground", "Scene", "cast"]

# name -> reflectivity (0-1), roughly what an HDL-32E reports for these surfaces.
MATERIALS = {
    "asphalt": 0.07,
    "concrete": 0.18,
    "grass": 0.22,
    "building": 0.2,
    "glass": 0.04,
    "vehicle": 0.12,
    "metal": 0.4,
    "foliage": 0.25,
    "bark": 0.12,
    "person": 0.14,
    "pole": 0.3,
    "ego": 0.1,
}
MATERIAL_NAMES = tuple(MATERIALS)
_REFLECTIVITY = np.array([MATERIALS[m] for m in MATERIAL_NAMES])


def material_id(name: str) -> int:
    return MATERIAL_NAMES.index(name)


@dataclasses.dataclass(frozen=True)
class Boxes:
    """M boxes: centre (M, 3) m, half sizes (M, 3) m, yaw (M,) rad, material (M,) int."""

    centre: np.ndarray
    half: np.ndarray
    yaw: np.ndarray
    material: np.ndarray


@dataclasses.dataclass(frozen=True)
class Cylinders:
    """M vertical cylinders: centre (M, 2) m, radius (M,), z_low, z_high (M,) m, material."""

    centre: np.ndarray
    radius: np.ndarray
    z_low: np.ndarray
    z_high: np.ndarray
    material: np.ndarray


@dataclasses.dataclass(frozen=True)
class Ellipsoids:
    """M axis-aligned ellipsoids: centre (M, 3), radii (M, 3) m, porosity (M,) 0-1, material."""

    centre: np.ndarray
    radii: np.ndarray
    porosity: np.ndarray
    material: np.ndarray


@dataclasses.dataclass(frozen=True)
class Ground:
    """z = slope . (x, y) + sum_i amplitude_i sin(wave_i . (x, y) + phase_i), metres.

    Material is `material_near` within `road_half_width` of y = 0 and `material_far` beyond.
    """

    slope: np.ndarray  # (2,)
    amplitude: np.ndarray  # (W,)
    wave: np.ndarray  # (W, 2) rad/m
    phase: np.ndarray  # (W,)
    road_half_width: float
    material_near: int
    material_far: int

    def height(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        return self.slope[0] * x + self.slope[1] * y + self.roughness(x, y)

    def roughness(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        phase = self._phase(x, y)
        return np.sin(phase, out=phase) @ self.amplitude

    def gradient(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        cos = self._phase(x, y)
        np.cos(cos, out=cos)
        cos *= self.amplitude
        return self.slope[0] + cos @ self.wave[:, 0], self.slope[1] + cos @ self.wave[:, 1]

    def _phase(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """(..., W) ``x wave_x + y wave_y + phase``, computed in place (the same bits)."""
        phase = np.multiply.outer(x, self.wave[:, 0]) + np.multiply.outer(y, self.wave[:, 1])
        phase += self.phase
        return phase


@dataclasses.dataclass(frozen=True)
class Scene:
    """A static world; the ground under the ego start position is at z = 0."""

    family: str
    ground: Ground
    boxes: Boxes
    cylinders: Cylinders
    ellipsoids: Ellipsoids
    seed: int


def _circle_windows(centre_xy: np.ndarray, radius: np.ndarray):
    """Azimuth windows (centre, low offset, high offset; radians) of bounding circles."""
    rho = np.hypot(centre_xy[:, 0], centre_xy[:, 1])
    az = np.arctan2(centre_xy[:, 1], centre_xy[:, 0])
    half = np.where(
        rho <= radius + 0.05, np.pi, np.arcsin(np.clip(radius / np.maximum(rho, 1e-9), 0, 1))
    )
    return az, -half, half


def _box_windows(centre_xy: np.ndarray, half: np.ndarray, yaw: np.ndarray):
    """Azimuth windows of yawed boxes from their corners (tight for long walls and curbs)."""
    c, s = np.cos(yaw)[:, None], np.sin(yaw)[:, None]
    sx = np.array([1, 1, -1, -1])[None, :] * half[:, 0:1]
    sy = np.array([1, -1, 1, -1])[None, :] * half[:, 1:2]
    cx = centre_xy[:, 0:1] + c * sx - s * sy
    cy = centre_xy[:, 1:2] + s * sx + c * sy
    az = np.arctan2(centre_xy[:, 1], centre_xy[:, 0])
    delta = np.angle(np.exp(1j * (np.arctan2(cy, cx) - az[:, None])))
    # Sensor inside the footprint (in the box frame): every azimuth.
    lx = np.abs(c[:, 0] * centre_xy[:, 0] + s[:, 0] * centre_xy[:, 1])
    ly = np.abs(-s[:, 0] * centre_xy[:, 0] + c[:, 0] * centre_xy[:, 1])
    inside = (lx <= half[:, 0] + 0.05) & (ly <= half[:, 1] + 0.05)
    low = np.where(inside, -np.pi, delta.min(axis=1))
    high = np.where(inside, np.pi, delta.max(axis=1))
    return az, low, high


def _pairs(az: np.ndarray, low: np.ndarray, high: np.ndarray, n_firings: int):
    """(primitive, firing) pairs for azimuth windows ``az + [low, high]``."""
    step = 2 * np.pi / n_firings
    start = np.floor((az + low) / step).astype(np.int64)
    count = np.minimum(np.ceil((high - low) / step).astype(np.int64) + 2, n_firings)
    prim = np.repeat(np.arange(len(az)), count)
    offset = np.arange(prim.size) - np.repeat(np.cumsum(count) - count, count)
    firing = (np.repeat(start, count) + offset) % n_firings
    return prim, firing


def _hit_boxes(b: Boxes, dx0: np.ndarray, dy0: np.ndarray, dz: np.ndarray) -> np.ndarray:
    """Ray parameter t (P, L) of rays (dx0, dy0, dz) (P, L each) from the origin against boxes
    (P rows). The slabs work in place: the same operations, in the same order, as the plain
    expressions, so the same bits, with a third of the memory traffic."""
    c, s = np.cos(b.yaw)[:, None], np.sin(b.yaw)[:, None]
    # Into the box frame: rotate by -yaw about z, origin moves to -centre.
    dx = c * dx0
    dx += s * dy0
    dy = -s * dx0
    dy += c * dy0
    ox = -(c[:, 0] * b.centre[:, 0] + s[:, 0] * b.centre[:, 1])
    oy = -(-s[:, 0] * b.centre[:, 0] + c[:, 0] * b.centre[:, 1])
    oz = -b.centre[:, 2]
    t_near = t_far = None
    t1, t2, scratch = np.empty_like(dx), np.empty_like(dx), np.empty_like(dx)
    with np.errstate(divide="ignore", invalid="ignore"):
        for o, dd, h in ((ox, dx, b.half[:, 0]), (oy, dy, b.half[:, 1]), (oz, dz, b.half[:, 2])):
            inv = np.divide(1.0, dd, out=dd if dd is not dz else None)
            np.multiply((-h - o)[:, None], inv, out=t1)
            np.multiply((h - o)[:, None], inv, out=t2)
            if t_near is None:  # max(0, .) and min(inf, .) of the first slab
                t_near = np.maximum(0.0, np.fmin(t1, t2))
                t_far = np.fmax(t1, t2)
                continue
            np.maximum(t_near, np.fmin(t1, t2, out=scratch), out=t_near)
            np.minimum(t_far, np.fmax(t1, t2, out=scratch), out=t_far)
    return np.where((t_near <= t_far) & (t_far > 0), t_near, np.inf)


def _hit_cylinders(cy: Cylinders, d: np.ndarray) -> np.ndarray:
    cx, cyy = cy.centre[:, 0:1], cy.centre[:, 1:2]
    dx, dy, dz = d[..., 0], d[..., 1], d[..., 2]
    a = dx * dx + dy * dy
    bq = -(dx * cx + dy * cyy)
    cq = (cx * cx + cyy * cyy - cy.radius[:, None] ** 2) * np.ones_like(a)
    disc = bq * bq - a * cq
    with np.errstate(invalid="ignore", divide="ignore"):
        t_side = (-bq - np.sqrt(disc)) / a
        z_side = t_side * dz
        side_ok = (
            (disc >= 0)
            & (t_side > 0)
            & (z_side >= cy.z_low[:, None])
            & (z_side <= cy.z_high[:, None])
        )
        t_cap = cy.z_high[:, None] / dz
        px, py = t_cap * dx - cx, t_cap * dy - cyy
        cap_ok = (t_cap > 0) & (px * px + py * py <= cy.radius[:, None] ** 2)
    return np.minimum(np.where(side_ok, t_side, np.inf), np.where(cap_ok, t_cap, np.inf))


def _hit_ellipsoids(e: Ellipsoids, d: np.ndarray, porous_draw: np.ndarray) -> np.ndarray:
    inv_r = 1.0 / e.radii[:, None, :]
    ds = d * inv_r
    oc = (-e.centre)[:, None, :] * inv_r
    a = np.sum(ds * ds, axis=-1)
    bq = np.sum(ds * oc, axis=-1)
    cq = np.sum(oc * oc, axis=-1) - 1.0
    disc = bq * bq - a * cq
    with np.errstate(invalid="ignore"):
        t = (-bq - np.sqrt(disc)) / a
    ok = (disc >= 0) & (t > 0) & (porous_draw >= e.porosity[:, None])
    return np.where(ok, t, np.inf)


def _minimum_at(t_min: np.ndarray, firing: np.ndarray, t: np.ndarray) -> None:
    """``np.minimum.at(t_min, firing, t)`` for rows t (P, L) of firings (P,): the same minima
    (a minimum does not depend on the order), by one stable sort and one reduceat, in a
    fraction of its time."""
    if not firing.size:
        return
    order = np.argsort(firing, kind="stable")
    ordered = firing[order]
    starts = np.flatnonzero(np.r_[True, ordered[1:] != ordered[:-1]])
    first = ordered[starts]
    t_min[first] = np.minimum(t_min[first], np.minimum.reduceat(t[order], starts, axis=0))


def _normals(scene: Scene, kind: np.ndarray, prim: np.ndarray, hit: np.ndarray, world_hit):
    """Unit surface normals (R, 3) at hit points (R, 3, sensor frame) for each ray's winner.

    Rows are picked with ``take`` by index (numpy's boolean row masks of (R, 3) arrays are some
    five times slower); the values are those of the masks."""
    normal = np.zeros_like(hit)
    normal[:, 2] = 1.0
    rows = np.flatnonzero(kind == 0)  # ground
    if rows.size:
        gx, gy = scene.ground.gradient(world_hit[rows, 0], world_hit[rows, 1])
        normal[rows] = np.stack([-gx, -gy, np.ones_like(gx)], axis=1)
    rows = np.flatnonzero(kind == 1)  # boxes: the face whose normalised local coordinate is largest
    if rows.size:
        b, p = scene.boxes, prim[rows]
        rel = world_hit.take(rows, axis=0) - b.centre.take(p, axis=0)
        c, s = np.cos(b.yaw[p]), np.sin(b.yaw[p])
        local = np.stack(
            [c * rel[:, 0] + s * rel[:, 1], -s * rel[:, 0] + c * rel[:, 1], rel[:, 2]], axis=1
        ) / b.half.take(p, axis=0)
        axis = np.argmax(np.abs(local), axis=1)
        sign = np.sign(local[np.arange(len(p)), axis])
        n_local = np.zeros_like(local)
        n_local[np.arange(len(p)), axis] = sign
        normal[rows] = np.stack(
            [
                c * n_local[:, 0] - s * n_local[:, 1],
                s * n_local[:, 0] + c * n_local[:, 1],
                n_local[:, 2],
            ],
            axis=1,
        )
    rows = np.flatnonzero(kind == 2)  # cylinders: radial (the cap keeps +z when the hit is on top)
    if rows.size:
        cy, p = scene.cylinders, prim[rows]
        w = world_hit.take(rows, axis=0)
        rel = w[:, :2] - cy.centre.take(p, axis=0)
        on_cap = np.abs(w[:, 2] - cy.z_high[p]) < 1e-3
        n = np.concatenate([rel, np.zeros((len(p), 1))], axis=1)
        n[on_cap] = (0.0, 0.0, 1.0)
        normal[rows] = n
    rows = np.flatnonzero(kind == 3)  # ellipsoids: gradient of the implicit function
    if rows.size:
        e, p = scene.ellipsoids, prim[rows]
        normal[rows] = (world_hit.take(rows, axis=0) - e.centre.take(p, axis=0)) / e.radii.take(
            p, axis=0
        ) ** 2
    normal /= np.maximum(ranges(normal), 1e-12)[:, None]
    return normal


@functools.lru_cache(maxsize=8)
def _ego_body_hits_cached(key: bytes, shape: tuple[int, ...]) -> np.ndarray:
    return _ego_body_hits(np.frombuffer(key).reshape(shape))


def _ego_body_hits(d: np.ndarray) -> np.ndarray:
    """Ray parameter t (F, L) at which rays meet the ego vehicle's body; inf where they miss.

    The body fills a 4.4 m x 1.9 m footprint centred under the sensor. Its top surface is the
    roof (0.45 m below the optical centre on the centre line, 0.59 m at the sides) over the
    middle 2.2 m, falling to the bonnet and boot edges 0.95 m below the optical centre. Roof
    hits come back as -1: too close to measure (nuScenes stores them as no-returns), and they
    hide everything behind. Bonnet and boot hits are returns 1.2-2.5 m out, as in real sweeps.
    Fitted to the real nuScenes sweep: the lowest laser clears the body only sideways; front
    and back open up from about -22 degrees elevation. Rays are sampled every 0.1 m.
    """
    t = np.full(d.shape[:2], np.inf)
    steep = d[0, :, 2] < -0.2
    if not steep.any():
        return t
    horiz = np.hypot(d[..., 0], d[..., 1])[:, steep]
    ux, uy = d[..., 0][:, steep] / horiz, d[..., 1][:, steep] / horiz
    slope = d[0, steep, 2] / horiz[0]  # dz per horizontal metre (< 0)
    best = np.full(ux.shape, np.inf)
    on_roof = np.zeros(ux.shape, bool)
    for rho in np.linspace(0.2, 2.6, 25)[::-1]:
        x, y = rho * ux, rho * uy
        inside = (np.abs(x) <= 2.2) & (np.abs(y) <= 0.95)
        top = -0.45 - 0.14 * (y / 0.95) ** 2 - 0.5 * np.clip(np.abs(x) - 1.1, 0, None) / 1.1
        hit = inside & (rho * slope[None, :] <= top)
        best = np.where(hit, rho, best)
        on_roof = np.where(hit, np.abs(x) <= 1.1, on_roof)
    t[:, steep] = np.where(on_roof, -1.0, best / horiz)
    return t


def cast(
    scene: Scene,
    directions: np.ndarray,
    sensor_position: np.ndarray,
    rng: np.random.Generator,
    *,
    ego_body: bool,
    yaw: float = 0.0,
):
    """Casts rays from `sensor_position` (world frame) along `directions` (F, L, 3), given in
    the vehicle frame of an ego heading `yaw` radians from +x (the ego body moves with it).

    Returns:
      ``(t[F, L] metres (inf for no hit), reflectivity[F, L], cos_incidence[F, L])``.
    """
    f, n_lasers = directions.shape[:2]
    body_directions = directions
    if yaw:
        c, s = np.cos(yaw), np.sin(yaw)
        directions = directions @ np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])
    ox, oy, oz = sensor_position
    t_min = np.full((f, n_lasers), np.inf)
    owner_kind = np.full((f, n_lasers), -1, np.int8)
    owner_prim = np.zeros((f, n_lasers), np.int64)

    # Ground: solve t dz = h(x, y) - oz with the plane part, then one correction for roughness.
    g = scene.ground
    dx, dy, dz = directions[..., 0], directions[..., 1], directions[..., 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        base = g.slope[0] * ox + g.slope[1] * oy - oz
        denom = dz - g.slope[0] * dx - g.slope[1] * dy
        t_plane = base / denom
        x, y = ox + t_plane * dx, oy + t_plane * dy
        t_ground = (base + g.roughness(x, y)) / denom
    t_ground = np.where((denom < 0) & (t_ground > 0), t_ground, np.inf)
    t_min, owner_kind = t_ground, np.where(np.isfinite(t_ground), 0, -1).astype(np.int8)

    def merge(kind, prim, firing, t):
        _minimum_at(t_min, firing, t)
        win = np.nonzero(np.isfinite(t) & (t <= t_min[firing]))
        owner_kind[firing[win[0]], win[1]] = kind
        owner_prim[firing[win[0]], win[1]] = prim[win[0]]

    offset = np.array([ox, oy, oz])
    b = scene.boxes
    if len(b.yaw):
        rel = dataclasses.replace(b, centre=b.centre - offset)
        az, low, high = _box_windows(rel.centre[:, :2], b.half, b.yaw)
        prim, firing = _pairs(az - yaw, low, high, f)
        sub = Boxes(rel.centre[prim], b.half[prim], b.yaw[prim], b.material[prim])
        merge(1, prim, firing, _hit_boxes(sub, dx[firing], dy[firing], dz[firing]))
    c = scene.cylinders
    if len(c.radius):
        centre = c.centre - offset[:2]
        az, low, high = _circle_windows(centre, c.radius)
        prim, firing = _pairs(az - yaw, low, high, f)
        sub = Cylinders(
            centre[prim], c.radius[prim], c.z_low[prim] - oz, c.z_high[prim] - oz, c.material[prim]
        )
        merge(2, prim, firing, _hit_cylinders(sub, directions[firing]))
    e = scene.ellipsoids
    if len(e.porosity):
        centre = e.centre - offset
        az, low, high = _circle_windows(centre[:, :2], np.max(e.radii[:, :2], axis=1))
        prim, firing = _pairs(az - yaw, low, high, f)
        sub = Ellipsoids(centre[prim], e.radii[prim], e.porosity[prim], e.material[prim])
        draw = rng.random((len(prim), n_lasers))
        merge(3, prim, firing, _hit_ellipsoids(sub, directions[firing], draw))
    if ego_body:
        # The body moves with the sensor: its hits depend only on the ray directions.
        t_ego = _ego_body_hits_cached(body_directions.tobytes(), body_directions.shape)
        closer = (t_ego >= 0) & (t_ego < t_min)
        t_min = np.where(closer, t_ego, np.where(t_ego < 0, np.inf, t_min))
        owner_kind = np.where(closer, 4, owner_kind).astype(np.int8)

    hit_rays = np.flatnonzero(np.isfinite(t_min))
    kind, prim = owner_kind.ravel()[hit_rays], owner_prim.ravel()[hit_rays]
    d_hit = directions.reshape(-1, 3).take(hit_rays, axis=0)
    hit = d_hit * t_min.ravel()[hit_rays][:, None]
    world_hit = hit + offset
    material = np.full(kind.shape, material_id("ego"))
    on_ground = np.flatnonzero(kind == 0)
    material[on_ground] = np.where(
        np.abs(world_hit[on_ground, 1]) <= g.road_half_width, g.material_near, g.material_far
    )
    for k, family in ((1, scene.boxes), (2, scene.cylinders), (3, scene.ellipsoids)):
        sel = np.flatnonzero(kind == k)
        material[sel] = family.material[prim[sel]]
    normal = _normals(scene, kind, prim, hit, world_hit)
    reflectivity = np.zeros((f, n_lasers))
    cos_inc = np.zeros((f, n_lasers))
    reflectivity.ravel()[hit_rays] = _REFLECTIVITY[material]
    incidence = normal[:, 0] * d_hit[:, 0]  # np.sum(normal * d_hit, axis=1), term by term
    incidence += normal[:, 1] * d_hit[:, 1]
    incidence += normal[:, 2] * d_hit[:, 2]
    cos_inc.ravel()[hit_rays] = np.abs(incidence)
    return t_min, reflectivity, cos_inc
