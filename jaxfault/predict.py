"""Checkpoint -> jitted predictor.

``load_predictor(path)`` accepts a run directory (``runs/default``: its best checkpoint), a
checkpoint manager folder (``runs/default/checkpoints/best``), one step folder inside it, or a
shipped model folder (``pretrained/default``: ``config.json`` and ``checkpoint/``). The
returned :class:`Predictor` holds the weights and a ``predict(points, valid) -> probs[B, 4]``
that is a pure, jitted function of its inputs (compiled once per input shape).
"""

from __future__ import annotations

import dataclasses
import json
import os
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from jaxfault import CLASSES
from jaxfault.checkpoint import locate_checkpoint, restore_weights
from jaxfault.config import GRID_MODELS, DataConfig, TrainConfig, from_json
from jaxfault.grid import RingCells, grid_from_cells, returns_mask, ring_cells
from jaxfault.io import PointCloud
from jaxfault.models import make_predict
from jaxfault.preprocess import (
    distance_sample_host,
    farthest_point_sample,
    range_filter,
    range_filter_host,
)
from jaxfault.rings import Rings, recover_rings

__all__ = [
    "DEFAULT_MODEL",
    "Predictor",
    "check_sweep",
    "config_from_json",
    "load_predictor",
    "prepare",
    "sweep_cells",
    "sweep_grid",
]

# The shipped model (README: how it was trained and measured).
DEFAULT_MODEL = Path(__file__).resolve().parents[1] / "pretrained" / "default"


def config_from_json(data: dict) -> TrainConfig:
    """Rebuilds the :class:`TrainConfig` saved as ``config.json`` by a run."""
    return from_json(TrainConfig, data)


@dataclasses.dataclass
class Predictor:
    """A restored model. ``predict(points[B, N, 3], valid[B, N], grid[B, G, S, 4] = None) ->
    probs[B, 4]`` is jitted; `grid` is needed by models with an occupancy branch
    (:attr:`uses_grid`)."""

    config: TrainConfig
    params: object
    rest: object
    meta: dict
    graphdef: object = dataclasses.field(repr=False, default=None)
    _logits: object = dataclasses.field(repr=False, default=None)

    classes = CLASSES

    @property
    def uses_grid(self) -> bool:
        return self.config.model.name in GRID_MODELS and self.config.model.occupancy

    def predict(self, points, valid, grid=None) -> jax.Array:
        if grid is None and self.uses_grid:
            raise ValueError(
                "this model reads the sweep's firing-grid occupancy: pass grid[B, G, S, 4] "
                "(Predictor.grid(xyz, ring) for one sweep)"
            )
        grid = None if grid is None else jnp.asarray(grid, jnp.float32)
        logits = self._logits(self.params, self.rest, jnp.asarray(points), jnp.asarray(valid), grid)
        return jax.nn.softmax(logits, axis=-1)

    def prepare(self, xyz, *, on_device: bool = False) -> tuple[np.ndarray, np.ndarray, int]:
        """One raw sweep (N, 3) -> ``(points[n_input, 3], valid[n_input], points in range)``
        on the host (see :func:`prepare`)."""
        return prepare(xyz, self.config.data, on_device=on_device)

    def grid(self, xyz, ring=None, cells=None) -> np.ndarray | None:
        """The firing-grid occupancy (G, S, 4) of one raw sweep, range-filtered as the dataset
        builder does, or None for a model without an occupancy branch; `cells`, the sweep's
        :func:`sweep_cells` where already measured, saves measuring them again."""
        if not self.uses_grid:
            return None
        return sweep_grid(xyz, ring, self.config.data, cells)

    def predict_sweep(self, xyz, ring=None) -> tuple[np.ndarray, int]:
        """``(probabilities (4,), points in range)`` of one raw sweep (N, 3) with optional
        per-point ``ring``."""
        points, valid, n_points = self.prepare(xyz)
        grid = self.grid(xyz, ring)
        probs = self.predict(points[None], valid[None], None if grid is None else grid[None])
        return np.asarray(probs[0]), n_points

    def preprocess(self, cloud: PointCloud, key: jax.Array | None = None):
        """Range filter and sample one sweep as the dataset builder does: ``(points[N, 3],
        valid[N])`` with N = the config's n_input."""
        data = self.config.data
        if data.sampling == "distance":  # the one host path (see prepare)
            return self.prepare(cloud.xyz)[:2]
        keep = range_filter(cloud.xyz, None, data.box, data.min_range)
        key = jax.random.key(0) if key is None else key
        return farthest_point_sample(cloud.xyz, keep, data.n_input, key)

    def predict_cloud(self, cloud: PointCloud) -> np.ndarray:
        """Class probabilities (4,) of one raw sweep (its ``ring`` field used where present)."""
        if self.config.data.sampling == "distance":
            return self.predict_sweep(cloud.xyz, cloud.ring)[0]
        points, valid = self.preprocess(cloud)
        grid = self.grid(cloud.xyz, cloud.ring)
        grid = None if grid is None else grid[None]
        return np.asarray(self.predict(points[None], valid[None], grid)[0])


def check_sweep(xyz) -> np.ndarray:
    """`xyz` as an array, or ValueError unless it is a numeric (N, 3) array."""
    xyz = np.asarray(xyz)
    if xyz.ndim != 2 or xyz.shape[1] != 3 or not np.issubdtype(xyz.dtype, np.number):
        raise ValueError(f"a sweep must be a numeric (N, 3) array, got {xyz.dtype} {xyz.shape}")
    return xyz


def prepare(
    xyz, data: DataConfig, *, on_device: bool = False
) -> tuple[np.ndarray, np.ndarray, int]:
    """Range filter and distance-sample one raw sweep (N, 3) on the host, exactly as the
    dataset builder's :func:`jaxfault.preprocess.distance_sample` does (nearest first, ties
    by index), in NumPy: a stream of sweeps of varying size then compiles nothing. Returns
    ``(points[n_input, 3], valid[n_input], the number of points in range)``; with
    `on_device`, points and valid are device arrays still being computed (see
    :func:`jaxfault.preprocess.distance_sample_host`).

    Raises:
      ValueError: `xyz` is not a numeric (N, 3) array, or the config does not use distance
        sampling.
    """
    xyz = check_sweep(xyz).astype(np.float32, copy=False)
    if data.sampling != "distance":
        raise ValueError("prepare supports distance sampling only (the deployed model's)")
    keep = range_filter_host(xyz, data.box, data.min_range)
    points, valid = distance_sample_host(xyz, keep, data.n_input, data.stride, on_device=on_device)
    return points, valid, int(np.count_nonzero(keep))


def sweep_cells(xyz, ring, data: DataConfig) -> RingCells:
    """Returns and gap runs per ring and sector of one raw sweep: every return at least
    ``data.grid_min_range`` from the sensor, as the dataset builder counts them.

    `ring` is the sweep's ring field, its :class:`jaxfault.rings.Rings` where already
    recovered, or None: the rings are then recovered from the whole raw sweep, in its own
    point order (:func:`jaxfault.rings.recover_rings`), before anything is filtered."""
    xyz = check_sweep(xyz).astype(np.float32, copy=False)
    keep = returns_mask(xyz, data.grid_min_range)
    if isinstance(ring, Rings):
        ring = ring.ring
    elif ring is None:
        ring = recover_rings(xyz).ring
    ring = np.asarray(ring)
    if ring.shape != (len(xyz),):
        raise ValueError(f"ring must be ({len(xyz)},) like the sweep, got {ring.shape}")
    return ring_cells(xyz[keep], ring[keep], data.grid.sectors)


def sweep_grid(xyz, ring, data: DataConfig, cells: RingCells | None = None) -> np.ndarray:
    """The firing-grid occupancy (G, S, 4) of one raw sweep (from its `cells` where they
    are already measured)."""
    cells = sweep_cells(xyz, ring, data) if cells is None else cells
    return grid_from_cells(cells, data.grid).features


def load_predictor(path: str | os.PathLike) -> Predictor:
    """Restores a predictor from a run, checkpoint or shipped model folder."""
    config_path, checkpoint = locate_checkpoint(path)
    config = config_from_json(json.loads(config_path.read_text()))
    graphdef, params, rest, meta = restore_weights(checkpoint, config.model)
    return Predictor(config, params, rest, meta, graphdef, make_predict(graphdef))
