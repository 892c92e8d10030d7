"""Why a Table I row learns or does not: its curve, its fit, its input scale, its neighbourhoods.

    python benchmarks/diagnose.py table1-paper [--examples 360]

For every finished row of a Table I grid (a folder holding ``<row>/row.json``) it prints:

- **the curve**, from the row's ``metrics.jsonl``: training loss after the first and the last
  epoch (ln 4 = 1.386 is chance), accuracy on the training batches (train mode: augmented,
  dropout, batch statistics) and on the validation split after the last epoch;
- **the fit**, from its checkpoint: accuracy on `--examples` training examples (evenly
  spaced) in train mode (the step's batch statistics, dropout, keyed subsets) and in
  evaluation mode, each on the examples as stored and augmented as the training step augments
  them (fixed keys); and in evaluation mode on the test split as stored, augmented, and with
  the augmentation's per-point jitter alone. High on training and low on test is memorising;
  low on both is not fitting at all; high on augmented and low on stored examples, in either
  mode, is a model that learned the augmented clouds and meets clean ones only at test;
- **the input scale**: test accuracy with every point scaled by 0.5 and by 2 about the sensor
  (the grid, where a row reads one, unchanged). A row whose accuracy does not move cannot read
  range or spacing, which is what distance sampling turns the faults into.

And for every dataset of the grid (``data-<sampling>-*``), on its test split, **the
neighbourhoods** the rows group: the median spacing of the sampled points (the distance to
the nearest other), the median mean distance to the `k` nearest (the graph rows' kNN), and
for each radius of PointNet++ and PointNeXt at the stage it is used (centroids and candidates
by farthest point sampling, as the models take them), the median number of other points
inside the radius (capped at the group size) and the share of centroids that have none,
whose group is then the centroid alone.

Nothing is trained; the figures read the rows as they were trained.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from flax import nnx

from jaxfault.config import AugmentConfig, ModelConfig
from jaxfault.data import load_split
from jaxfault.memory import keep_freed_memory
from jaxfault.predict import load_predictor
from jaxfault.preprocess import farthest_point_indices
from jaxfault.training import augment

SCALES = (0.5, 2.0)


def epochs(run: Path) -> list[dict]:
    """The finished epochs' records of a run's ``metrics.jsonl``."""
    records = map(json.loads, (run / "metrics.jsonl").read_text().splitlines())
    return [r for r in records if "train_loss" in r]


def evenly(n: int, count: int) -> np.ndarray:
    """`count` indices spread evenly over range(n) (all of them when n <= count)."""
    return np.linspace(0, n - 1, min(count, n)).astype(int)


def curve(run: Path) -> dict:
    done = epochs(run)
    return {
        "loss first": done[0]["train_loss"],
        "loss last": done[-1]["train_loss"],
        "train-mode accuracy": done[-1]["train_accuracy"],
        "val accuracy": done[-1].get("val_accuracy", math.nan),
    }


def accuracy(
    predictor,
    data: dict,
    idx: np.ndarray,
    scale: float = 1.0,
    *,
    augmented: AugmentConfig | None = None,
    train_mode: bool = False,
    batch: int = 16,
) -> float:
    """Accuracy on the examples `idx`, points scaled by `scale`: in evaluation mode, or in
    `train_mode` (the training step's batch statistics, dropout and keyed subsets); the
    points augmented as the training step augments them with `augmented`. Keys fixed (seed 0),
    the row's own weights and running statistics untouched."""
    right = 0
    key = jax.random.key(0)
    model = nnx.merge(predictor.graphdef, predictor.params, predictor.rest, copy=True)
    for start in range(0, len(idx), batch):
        take = idx[start : start + batch]
        pad = batch - len(take)
        take = np.concatenate([take, np.repeat(take[:1], pad)])  # one compiled shape
        points = jnp.asarray(data["points"][take] * np.float32(scale))
        valid = jnp.asarray(data["valid"][take])
        grid = jnp.asarray(data["grid"][take], jnp.float32) if predictor.uses_grid else None
        key, k_aug, k_model = jax.random.split(key, 3)
        if augmented is not None:
            points = augment(points, valid, k_aug, augmented)
        if train_mode:
            logits = _train_mode(model, points, valid, grid, k_model)
        else:
            logits = predictor.predict(points, valid, grid)
        hits = np.argmax(np.asarray(logits), -1) == data["label"][take]
        right += int(np.sum(hits[: batch - pad]))
    return right / len(idx)


@nnx.jit
def _train_mode(model, points, valid, grid, key):
    return model(points, valid, grid, key=key)


def diagnose_row(run: Path, examples: int, cache: dict) -> dict:
    predictor = load_predictor(run)
    data_dir = predictor.config.data_dir
    if data_dir not in cache:
        cache.clear()  # one dataset's splits in memory at a time
        cache[data_dir] = {s: load_split(data_dir, s) for s in ("train", "test")}
    train, test = cache[data_dir]["train"], cache[data_dir]["test"]
    train_idx, test_idx = evenly(len(train["label"]), examples), np.arange(len(test["label"]))
    out = curve(run)
    aug = predictor.config.augment
    jitter = AugmentConfig(rotation_deg=0.0, translation=(0.0, 0.0, 0.0), jitter=aug.jitter)
    out["train-mode train, augmented"] = accuracy(
        predictor, train, train_idx, augmented=aug, train_mode=True
    )
    out["train-mode train"] = accuracy(predictor, train, train_idx, train_mode=True)
    out["eval-mode train, augmented"] = accuracy(predictor, train, train_idx, augmented=aug)
    out["eval-mode train"] = accuracy(predictor, train, train_idx)
    out["eval-mode test"] = accuracy(predictor, test, test_idx)
    out["eval-mode test, augmented"] = accuracy(predictor, test, test_idx, augmented=aug)
    out[f"eval-mode test, jitter {aug.jitter:g} m only"] = accuracy(
        predictor, test, test_idx, augmented=jitter
    )
    for s in SCALES:
        out[f"test x{s:g}"] = accuracy(predictor, test, test_idx, s)
    return out


def stages(n: int, c: ModelConfig | None = None) -> list[tuple[str, int, int, float, int]]:
    """(name, candidates, centroids, radius, group size) of every radius that PointNet++ and
    PointNeXt (as `c` builds them) group by, for clouds of `n` points."""
    c = c or ModelConfig()
    out = []
    candidates = n
    for i, (m, r, k) in enumerate(zip(c.sa_npoints, c.sa_radii, c.sa_nsamples, strict=True)):
        m = min(m, candidates)
        out.append((f"PointNet++ SA{i + 1}", candidates, m, r, k))
        candidates = m
    candidates = n
    for i, r in enumerate(c.next_radii):
        out.append((f"PointNeXt stage {i + 1}", candidates, max(1, candidates // 4), r, 32))
        candidates = max(1, candidates // 4)
    return out


_fps = jax.jit(jax.vmap(farthest_point_indices, in_axes=(0, 0, None, 0)), static_argnums=2)


def neighbourhood_figures(points: np.ndarray, valid: np.ndarray, c: ModelConfig | None = None):
    """The neighbourhood figures (module doc) of clouds (B, N, 3) with masks (B, N)."""
    c = c or ModelConfig()
    n = points.shape[1]
    d = np.linalg.norm(points[:, :, None] - points[:, None], axis=-1)
    d[~(valid[:, :, None] & valid[:, None])] = np.inf
    d[:, np.arange(n), np.arange(n)] = np.inf
    knn_mean = np.mean(np.sort(d, axis=-1)[..., : c.k], axis=-1)  # the graph rows' neighbours
    out = {
        "points": int(np.median(valid.sum(1))),
        "spacing m": float(np.median(d.min(-1)[valid])),
        f"mean distance to the {c.k} nearest m": float(np.median(knn_mean[valid])),
    }
    start = jnp.argmax(jnp.asarray(valid), axis=1)
    order, chosen = (np.asarray(a) for a in _fps(jnp.asarray(points), jnp.asarray(valid), n, start))
    for name, candidates, m, radius, k in stages(n, c):
        cand, cent = order[:, :candidates], order[:, :m]  # one FPS order: candidates, centroids
        sub = np.take_along_axis(
            np.take_along_axis(d, cand[:, :, None], 1), cent[:, None, :], 2
        )  # (B, candidates, centroids)
        sub[~chosen[:, :candidates]] = np.inf  # picks after the last valid point
        inside = np.minimum(np.sum(sub <= radius, axis=1), k - 1)  # the centroid itself excluded
        inside = inside[chosen[:, :m]]
        out[f"{name} r={radius:g} m: median others"] = float(np.median(inside))
        out[f"{name} r={radius:g} m: share alone"] = float(np.mean(inside == 0))
    return out


def neighbourhoods(data_dir: Path, examples: int) -> dict:
    """:func:`neighbourhood_figures` of `examples` test examples of a dataset (evenly spaced)."""
    test = load_split(data_dir, "test")
    idx = evenly(len(test["label"]), examples)
    return neighbourhood_figures(test["points"][idx], test["valid"][idx])


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("workdir", type=Path, help="a Table I grid's folder")
    parser.add_argument("--examples", type=int, default=360, help="training examples scored")
    parser.add_argument("--neighbourhood-examples", type=int, default=60)
    parser.add_argument("--rows", help="comma-separated row folders (default: every row)")
    parser.add_argument("--no-neighbourhoods", action="store_true")
    args = parser.parse_args(argv)
    keep_freed_memory()
    runs = sorted(p.parent for p in args.workdir.glob("*/row.json"))
    if args.rows:
        wanted = args.rows.split(",")
        if missing := set(wanted) - {r.name for r in runs}:
            parser.error(f"no finished row {sorted(missing)} in {args.workdir}")
        runs = [r for r in runs if r.name in wanted]
    if not runs:
        parser.error(f"{args.workdir} holds no finished row (<row>/row.json)")
    print(f"# {args.workdir}: {len(runs)} rows")
    cache: dict = {}
    for run in runs:
        figures = diagnose_row(run, args.examples, cache)
        print(f"## {run.name}")
        for key, value in figures.items():
            print(f"  {key}: {value:.3f}")
    cache.clear()
    for data_dir in [] if args.no_neighbourhoods else sorted(args.workdir.glob("data-*")):
        print(f"## {data_dir.name}")
        for key, value in neighbourhoods(data_dir, args.neighbourhood_examples).items():
            print(f"  {key}: {value:.3f}" if isinstance(value, float) else f"  {key}: {value}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
