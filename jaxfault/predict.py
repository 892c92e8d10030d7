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

import jax
import jax.numpy as jnp
import numpy as np

from jaxfault import DEFAULT_MODEL
from jaxfault.checkpoint import locate_checkpoint, restore_weights
from jaxfault.config import GRID_MODELS, DataConfig, TrainConfig, from_json
from jaxfault.io import PointCloud
from jaxfault.models import make_predict, make_predict_halves
from jaxfault.sweep import Sweep, measure

__all__ = ["DEFAULT_MODEL", "Predictor", "config_from_json", "load_predictor"]


def config_from_json(data: dict) -> TrainConfig:
    """Rebuilds the :class:`TrainConfig` saved as ``config.json`` by a run."""
    return from_json(TrainConfig, data)


@dataclasses.dataclass
class Predictor:
    """A restored model.

    :meth:`predict_sweep` classifies one raw sweep; :meth:`measure` and
    :meth:`predict_measured` are its two halves, for a caller (the verifier) that needs the
    measured sweep too; :meth:`predict` is the jitted network over a batch of model inputs,
    ``(points[B, N, 3], valid[B, N], grid[B, G, S, 4] or None) -> probs[B, 4]`` (`grid` for a
    model with an occupancy branch, :attr:`uses_grid`).
    """

    config: TrainConfig
    params: object
    rest: object
    meta: dict
    graphdef: object = dataclasses.field(repr=False, default=None)
    _logits: object = dataclasses.field(repr=False, default=None)
    _halves: object = dataclasses.field(repr=False, default=None)

    @property
    def data(self) -> DataConfig:
        return self.config.data

    @property
    def uses_grid(self) -> bool:
        return self.config.model.name in GRID_MODELS and self.config.model.occupancy

    def predict(self, points, valid, grid=None) -> jax.Array:
        if grid is None and self.uses_grid:
            raise ValueError(
                "this model reads the sweep's firing-grid occupancy: pass grid[B, G, S, 4] "
                "(jaxfault.sweep.measure(xyz, ring, data).grid for one sweep)"
            )
        grid = None if grid is None else jnp.asarray(grid, jnp.float32)
        logits = self._logits(self.params, self.rest, jnp.asarray(points), jnp.asarray(valid), grid)
        return jax.nn.softmax(logits, axis=-1)

    def measure(self, xyz, ring=None, *, on_device: bool = False, rig=None) -> Sweep:
        """:func:`jaxfault.sweep.measure` of one raw sweep with this model's data config
        (cells and grid for a model that reads them, and against a `rig`, where given, whose
        marks need the cells: :func:`jaxfault.rig.against.against_rig`)."""
        cells = self.uses_grid or rig is not None
        return measure(xyz, ring, self.data, cells=cells, on_device=on_device, rig=rig)

    @property
    def has_point_half(self) -> bool:
        """Whether the network has a point half that reads no grid (:meth:`start`)."""
        return self._halves is not None

    def start(self, points, valid):
        """The network's point half (``make_predict_halves``) on one sweep's sampled points
        (n_input, 3) and mask, for :meth:`predict_measured`; None for a model without one.
        The verifier runs it while it measures the sweep's cells."""
        if self._halves is None:
            return None
        points_half = self._halves[0]
        return points_half(
            self.params, self.rest, jnp.asarray(points)[None], jnp.asarray(valid)[None]
        )

    def predict_measured(self, sweep: Sweep, pooled=None) -> np.ndarray:
        """Class probabilities (4,) of a measured sweep (`pooled`: what :meth:`start` gave
        for its points, where already computed)."""
        if self.uses_grid and sweep.grid is None:
            raise ValueError("this model reads the grid: measure the sweep with cells")
        if self._halves is not None:
            pooled = self.start(sweep.points, sweep.valid) if pooled is None else pooled
            grid = jnp.asarray(sweep.grid, jnp.float32)[None] if self.uses_grid else None
            logits = self._halves[1](self.params, self.rest, pooled, grid)
            return np.asarray(jax.nn.softmax(logits, axis=-1)[0])
        inputs = (sweep.points[None], sweep.valid[None])
        if self.uses_grid:
            inputs += (sweep.grid[None],)
        return np.asarray(self.predict(*inputs)[0])

    def predict_sweep(self, xyz, ring=None, *, rig=None) -> tuple[np.ndarray, int]:
        """``(probabilities (4,), points in range)`` of one raw sweep (N, 3) with optional
        per-point ``ring`` (recovered from the sweep, or numbered by the rig's layout, where
        None), judged against `rig` (a :class:`jaxfault.rig.Rig`) where given."""
        sweep = self.measure(xyz, ring, rig=rig)
        return self.predict_measured(sweep), sweep.n_points

    def predict_cloud(self, cloud: PointCloud, *, rig=None) -> np.ndarray:
        """Class probabilities (4,) of one raw sweep (its ``ring`` field used where present)."""
        return self.predict_sweep(cloud.xyz, cloud.ring, rig=rig)[0]

    def warmup(self) -> None:
        """Compiles the network for its input shape (the first sweep's latency then does not
        include compilation)."""
        n, grid = self.data.n_input, self.data.grid
        inputs = (np.zeros((1, n, 3), np.float32), np.zeros((1, n), bool))
        if self.uses_grid:
            inputs += (np.zeros((1, grid.ring_groups, grid.sectors, 4), np.float32),)
        self.predict(*inputs)
        if self._halves is not None:
            empty = Sweep(
                inputs[0][0], inputs[1][0], 0, grid=inputs[2][0] if self.uses_grid else None
            )
            self.predict_measured(empty)


def load_predictor(path: str | os.PathLike) -> Predictor:
    """Restores a predictor from a run, checkpoint or shipped model folder."""
    config_path, checkpoint = locate_checkpoint(path)
    config = config_from_json(json.loads(config_path.read_text()))
    graphdef, params, rest, meta = restore_weights(checkpoint, config.model)
    halves = make_predict_halves(graphdef, config.model.name)
    return Predictor(config, params, rest, meta, graphdef, make_predict(graphdef), halves)
