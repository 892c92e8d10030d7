"""One raw sweep (and its optional ring field) -> everything the model and the stages need.

This module is the one owner of that step. The dataset builder (after the fault is applied),
the predictor, the verifier, the real-sweep checks and the exported artifact all call it, so
they cannot drift apart:

1. **Returns.** Points at least ``data.grid_min_range`` from the sensor are its returns;
   nearer ones are no-return placeholders (:func:`returns`). Faults act on the returns.
2. **Rings.** The ring field where the data carry one, else recovered from the whole raw sweep
   in its own point order (:func:`jaxfault.rings.recover_rings`), before anything is filtered.
3. **Cells and grid.** Returns and gap runs per ring and sector
   (:func:`jaxfault.grid.ring_cells`) and the firing-grid occupancy the model reads
   (:func:`jaxfault.grid.grid_from_cells`).
4. **Model points.** The range filter (``data.box``, ``data.min_range``) and sampling
   (distance or FPS) to ``data.n_input`` points with a mask.

:func:`measure` is the host form (NumPy, float64 where it counts). :func:`traced` is the same
computation in ``jax.numpy`` for a sweep padded to a fixed size with a valid mask and a given
ring, the half that the exported artifact runs; it is tested equal to :func:`measure`.
"""

from __future__ import annotations

import dataclasses
import functools
import time

import jax
import jax.numpy as jnp
import numpy as np

from jaxfault.config import DataConfig
from jaxfault.grid import RingCells, grid_features_jnp, grid_from_cells, returns_mask, ring_cells
from jaxfault.io import PointCloud
from jaxfault.preprocess import (
    distance_sample,
    farthest_point_sample,
    filtered_sample_host,
    pad_to_bucket,
    range_filter,
    range_filter_host,
)
from jaxfault.rings import Rings, recover_rings, table_rings

__all__ = [
    "RIG_MIN_CONFIDENCE",
    "Sweep",
    "check_sweep",
    "may_judge",
    "measure",
    "returns",
    "rings_of",
    "traced",
]

# The trust rule, in one place: a sweep's grid is judged when its rings are trusted
# (:attr:`jaxfault.rings.Rings.trusted`), or, against a rig, when they reach this confidence:
# the rig's layout was learnt from a trusted sweep of the same unit, so a later sweep whose
# cones are blurred (a pitching car, a two-block unit's parallax) keeps the rig's ids, and not
# judging it would be a miss.
RIG_MIN_CONFIDENCE = 0.5


def may_judge(rings: Rings, rig=None) -> bool:
    """Whether a sweep with these rings may be judged by the grid (module's trust rule): its
    rings are trusted, or they were numbered by `rig`'s learnt layout with at least
    :data:`RIG_MIN_CONFIDENCE`."""
    if rings.n_rings == 0:
        return False
    by_rig = rig is not None and rig.layout is not None and rings.layout is rig.layout
    return rings.trusted or (by_rig and rings.confidence >= RIG_MIN_CONFIDENCE)


@dataclasses.dataclass(frozen=True)
class Sweep:
    """One measured sweep.

    Attributes:
      points, valid: (n_input, 3) float32 and (n_input,) bool, the model's sampled points
        (NumPy, or device arrays still being computed where :func:`measure` was asked
        ``on_device``).
      n_points: returns in the range filter's box (what the point-count stage checks).
      (The points, cells and grid are measured in the unit's own frame: a tilted unit's sweep
      turned by ``rings.turn``.)
      rings: the sweep's :class:`jaxfault.rings.Rings` (None where cells were not asked for).
      cells: returns and gap runs per ring and sector (None where not asked for).
      grid: float32 (G, S, 4) firing-grid occupancy (None where cells were not asked for).
      judged: whether the grid may be judged (:func:`may_judge`; False where the rings could
        not be recovered: what cannot be recovered is not judged, never called a fault).
    """

    points: np.ndarray
    valid: np.ndarray
    n_points: int
    rings: Rings | None = None
    cells: RingCells | None = None
    grid: np.ndarray | None = None
    judged: bool = True


def check_sweep(xyz) -> np.ndarray:
    """`xyz` as an array, or ValueError unless it is a numeric (N, 3) array."""
    xyz = np.asarray(xyz)
    if xyz.ndim != 2 or xyz.shape[1] != 3 or not np.issubdtype(xyz.dtype, np.number):
        raise ValueError(f"a sweep must be a numeric (N, 3) array, got {xyz.dtype} {xyz.shape}")
    return xyz


def rings_of(xyz: np.ndarray, ring, rig=None, *, tracker=None, elevations_deg=None) -> Rings:
    """The one boundary of rings: a sweep's :class:`Rings` (`xyz` (N, 3) metres in its source's
    order; `ring` (N,) its ring field or None), in this order of trust, from

    1. its ring field (`ring`, used as it is);
    2. the rig's learnt layout (:meth:`jaxfault.rig.Rig.rings`);
    3. a sensor's elevation table the caller names (`elevations_deg`:
       :func:`jaxfault.rings.table_rings`, reported as ``table``);
    4. a stream's :class:`jaxfault.rings.RingTracker` (`tracker`: the layout its first sweeps
       taught);
    5. the point order, a catalogue table or geometry (:func:`jaxfault.rings.recover_rings`).

    `ring` may also be the sweep's Rings where already found. Every result carries its source
    and confidence; what may be judged is :func:`may_judge`'s to say.
    """
    if isinstance(ring, Rings):
        found = ring
    elif rig is not None:  # the field checked against the rig, or the rig's layout
        found = rig.rings(xyz, None if ring is None else _checked_ring(xyz, ring))
    elif ring is None and elevations_deg is not None:
        found = table_rings(xyz, elevations_deg)
    elif tracker is not None:
        found = tracker(xyz, None if ring is None else _checked_ring(xyz, ring))
    else:
        ring = None if ring is None else _checked_ring(xyz, ring)
        found = recover_rings(xyz, ring)
    if found.ring.shape != (len(xyz),):
        raise ValueError(f"rings must be ({len(xyz)},) like the sweep, got {found.ring.shape}")
    return found


def _checked_ring(xyz, ring) -> np.ndarray:
    ring = np.asarray(ring)
    if ring.shape != (len(xyz),) or not np.issubdtype(ring.dtype, np.integer):
        raise ValueError(
            f"ring must be ({len(xyz)},) integers like the sweep, got {ring.dtype} {ring.shape}"
        )
    if len(ring) and ring.min() < 0:
        raise ValueError(f"ring ids must be >= 0, got {int(ring.min())}")
    return ring


def returns(cloud: PointCloud, data: DataConfig) -> PointCloud:
    """The sweep's returns, the cloud faults act on, each with its ring: the cloud's ring
    field, or rings recovered from the whole raw sweep (in its point order, with their real
    error) where it has none."""
    if cloud.ring is None:
        cloud = dataclasses.replace(cloud, ring=rings_of(cloud.xyz, None).ring)
    return cloud.select(returns_mask(cloud.xyz, data.grid_min_range))


@functools.partial(jax.jit, static_argnames="n")
def _fps(points, valid, n, key):
    return farthest_point_sample(points, valid, n, key)


def _sample(xyz: np.ndarray, data: DataConfig, on_device: bool, key):
    """``(points, valid, n_points)``; with distance sampling all three may be device arrays
    still computing (read ``n_points`` with int() once the host's other work is done)."""
    if data.sampling == "distance":
        points, valid, n_points = filtered_sample_host(
            xyz, data.box, data.min_range, data.n_input, data.stride
        )
        if not on_device:
            points, valid = np.asarray(points), np.asarray(valid)
        return points, valid, n_points
    keep = range_filter_host(xyz, data.box, data.min_range)
    padded, pvalid = pad_to_bucket(np.compress(keep, xyz, axis=0))
    key = jax.random.key(0) if key is None else key
    points, valid = _fps(padded, pvalid, data.n_input, key)
    if not on_device:
        points, valid = np.asarray(points), np.asarray(valid)
    return points, valid, int(np.count_nonzero(keep))


def measure(
    xyz,
    ring,
    data: DataConfig,
    *,
    cells: bool = True,
    on_device: bool = False,
    key: jax.Array | None = None,
    timings: dict | None = None,
    on_sampled=None,
    rig=None,
) -> Sweep:
    """Measures one raw sweep.

    Args:
      xyz: (N, 3) points in the sensor frame, metres, in the order the source stored them
        (no-return placeholders may be kept at the origin); a frame turned about the unit's
        origin (a tilted unit's vehicle frame) too, where `ring` is None, the field, or Rings
        found in that frame: the sweep is then measured in the unit's own frame
        (:meth:`jaxfault.rings.Rings.level`).
      ring: (N,) the data's ring field, the sweep's :class:`jaxfault.rings.Rings` where
        already recovered (a stream's :class:`jaxfault.rings.RingTracker`), or None: rings
        are then recovered from the sweep itself.
      data: the model's data config (range filter, sampling, grid shape).
      cells: measure rings, cells and the grid (False: model points only, for a model
        without an occupancy branch and no occupancy stage).
      on_device: the sampled points stay device arrays, still computing while the host
        measures the cells.
      key: FPS start key (FPS sampling only; default ``key(0)``).
      timings: a dict that receives the milliseconds of each phase (``sampling``, ``rings``,
        ``cells``; with `on_device`, sampling is what the host spends starting it).
      on_sampled: called as ``on_sampled(points, valid)`` once the model's points are chosen,
        after the rings and before the cells are measured (the verifier starts the network's
        point half there).
      rig: a :class:`jaxfault.rig.Rig`: ring-less sweeps are numbered by its layout, and the
        grid is the one relative to the rig (:meth:`jaxfault.rig.Rig.relative`); the cells
        stay as measured.

    Raises:
      ValueError: `xyz` is not a numeric (N, 3) array, or `ring` does not fit it;
        :class:`jaxfault.rig.RigError` where the sweep does not fit the rig.
    """
    clock = _Clock(timings)
    xyz = check_sweep(xyz).astype(np.float32, copy=False)
    rings = None
    if cells or isinstance(ring, Rings):
        # First: rings found in a tilted frame turn the sweep into the unit's own.
        rings = rings_of(xyz, ring, rig)
        xyz = rings.level(xyz)
        clock("rings")
    points, valid, n_points = _sample(xyz, data, on_device, key)
    if on_sampled is not None:
        on_sampled(points, valid)
    clock("sampling")
    if not cells:
        n_points = int(n_points)
        clock("sampling")
        return Sweep(points, valid, n_points)
    keep = returns_mask(xyz, data.grid_min_range)
    # np.compress: numpy's boolean row mask of an (N, 3) array is some five times slower.
    measured = ring_cells(np.compress(keep, xyz, axis=0), rings.ring[keep], data.grid.sectors)
    judged = measured if rig is None else rig.relative(measured)
    grid = grid_from_cells(judged, data.grid).features
    clock("cells")
    n_points = int(n_points)  # the wait for the sampling's dispatch, if any, is the sampling's
    clock("sampling")
    return Sweep(points, valid, n_points, rings, measured, grid, may_judge(rings, rig))


class _Clock:
    """Adds the milliseconds since the last call to ``timings[phase]`` (nothing when None)."""

    def __init__(self, timings: dict | None):
        self.timings, self.last = timings, time.perf_counter()

    def __call__(self, phase: str) -> None:
        if self.timings is not None:
            now = time.perf_counter()
            self.timings[phase] = self.timings.get(phase, 0.0) + (now - self.last) * 1e3
            self.last = now


def traced(xyz, valid, ring, data: DataConfig, rig_tables=None):
    """:func:`measure` in ``jax.numpy``, traceable, for a sweep padded to any fixed size:
    ``(points[n_input, 3], sampled[n_input], grid[G, S, 4])``.

    Args:
      xyz: float32 (N, 3); valid: bool (N,), false for padding rows; ring: int (N,), each
        point's ring (from the field, or recovered on the host).
      data: distance sampling only (the deployed model's).
      rig_tables: a rig's :meth:`jaxfault.rig.Rig.tables`: the grid relative to the rig.
    """
    if data.sampling != "distance":
        raise ValueError("the traced sweep supports distance sampling only")
    window = data.n_input * data.stride
    # Padded inside: a sweep smaller than the sampling window is as valid as any.
    xyz = jnp.concatenate([jnp.asarray(xyz, jnp.float32), jnp.zeros((window, 3), jnp.float32)])
    valid = jnp.concatenate([jnp.asarray(valid, bool), jnp.zeros((window,), bool)])
    ring = jnp.concatenate([jnp.asarray(ring, jnp.int32), jnp.zeros((window,), jnp.int32)])
    keep = range_filter(xyz, valid, data.box, data.min_range)
    points, sampled = distance_sample(xyz, keep, data.n_input, data.stride)
    with jax.enable_x64(True):  # returns_mask measures in float64
        distance = jnp.linalg.norm(xyz.astype(jnp.float64), axis=1)
        is_return = valid & jnp.isfinite(distance) & (distance >= data.grid_min_range)
    grid = grid_features_jnp(xyz, is_return, ring, data.grid, rig_tables)
    return points, sampled, grid
