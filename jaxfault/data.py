"""The labelled dataset: build (faults + preprocessing), sharded storage, split, loading.

``python -m jaxfault.data build --out data/default`` turns normal scans (the simulator by
default, or a directory) into, per source scan, one normal example and one of each fault, then
range-filters, applies the fault and samples to ``n_input`` points. Examples are split 70/15/15
into train/val/test **by source scan**, so every variant of a scan lands in one split.

Layout of a build directory::

    build.json                  the DataConfig it was built with (a resumed build must match)
    train/shard-00000.npz ...   points (M, n, 3) float32, valid (M, n) bool, label (M,) int8,
    val/...  test/...           grid (M, G, S, 4) float32 (firing-grid occupancy of the faulted,
                                range-filtered sweep, :mod:`jaxfault.grid`), scan_id (M,) str,
                                params (M,) JSON str, n_points (M,) int32,
                                skipped (S,) str ("scan_id: reason")
    manifest.json               counts per split and class, shards with SHA-256, skipped scans,
                                config and jaxfault version; written last

Shards are written atomically (temporary file, then rename), so a killed build leaves only
complete shards; rerunning the same command skips them and produces byte-identical results.
SIGTERM or Ctrl-C stops a build with workers at once: its workers are terminated, and a worker
whose parent is gone exits by itself.
Each shard depends only on the config and its scan ids, never on the number of workers.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import hashlib
import json
import logging
import os
import sys
from concurrent.futures import as_completed
from pathlib import Path

import numpy as np
from tqdm import tqdm

import jaxfault
from jaxfault import CLASSES
from jaxfault.cli import entry_point, log_to_stderr
from jaxfault.config import DataConfig, SourceConfig, differing_text, from_json
from jaxfault.io import SUFFIX_TEXT, is_scan_file
from jaxfault.memory import keep_freed_memory
from jaxfault.pool import spawn_pool
from jaxfault.sources import SkippedScan, iter_scans, list_scans, scan_seed

__all__ = [
    "SPLITS",
    "DataConfig",
    "build_dataset",
    "check_data_folder",
    "evaluation_data",
    "load_split",
    "main",
    "make_examples",
    "renumbers",
]

logger = logging.getLogger(__name__)

SPLITS = ("train", "val", "test")


def assign_splits(scan_ids: list[str], config: DataConfig) -> dict[str, list[str]]:
    """Splits source scans 70/15/15 (config.split) by a seeded hash of their id."""

    def rank(scan_id):
        return hashlib.sha256(f"{config.seed}:{scan_id}".encode()).hexdigest()

    order = sorted(scan_ids, key=rank)
    n = len(order)
    n_train = round(config.split[0] * n)
    n_val = round(config.split[1] * n)
    parts = (order[:n_train], order[n_train : n_train + n_val], order[n_train + n_val :])
    return {name: sorted(part) for name, part in zip(SPLITS, parts, strict=True)}


def make_examples(scan_id: str, cloud, config: DataConfig) -> list[dict]:
    """The four examples (normal + each fault) of one source scan, measured as the predictor
    measures a sweep (:func:`jaxfault.sweep.measure`); a rig scan's against its profile
    (:func:`rig_profile`)."""
    from jaxfault.rig import RigError

    rig = rig_profile(scan_id, config)
    if rig is not None:
        try:
            return _examples(scan_id, cloud, config, rig)
        except RigError as error:
            logger.info("scan %s does not fit its rig profile, goes without: %s", scan_id, error)
    return _examples(scan_id, cloud, config, None)


def _examples(scan_id: str, cloud, config: DataConfig, rig) -> list[dict]:
    # Imported here, where the work is: `python -m jaxfault.data build --help` and the
    # loading of a built split need neither JAX nor the fault generators.
    import jax

    from jaxfault.faults import apply_fault
    from jaxfault.sweep import measure, returns

    ringless = rig is not None and cloud.ring is None
    if ringless:
        # A ring-less sweep judged against a rig is numbered by its layout, as a user's is
        # (check --drop-ring --rig): the faults act on those rings.
        cloud = dataclasses.replace(cloud, ring=rig.rings(cloud.xyz).ring)
    # Without one, each example numbered afresh in a share of the scans (as a user's
    # ring-less file is), the others by the clean scan's rings (as a stream's layout keeps them).
    afresh = ringless or (cloud.ring is None and renumbers(scan_id, config))
    # A fault of the sensor acts on every return it gives (a dirty window does not know the
    # range filter), with the rings they came with or were recovered with.
    cloud = returns(cloud, config)
    examples = []
    for class_id in range(len(CLASSES)):
        key = jax.random.fold_in(jax.random.key(config.seed), scan_seed(scan_id))
        key = jax.random.fold_in(key, class_id)
        faulted, info = apply_fault(class_id, cloud, key, config.faults)
        sweep = measure(
            faulted.xyz,
            None if afresh else faulted.ring,
            config,
            key=jax.random.fold_in(key, 99),
            rig=rig,
        )
        examples.append(
            {
                "points": np.asarray(sweep.points),
                "valid": np.asarray(sweep.valid),
                "grid": sweep.grid,
                "label": class_id,
                "scan_id": scan_id,
                "params": json.dumps(info.params, sort_keys=True),
                "n_points": sweep.n_points,
            }
        )
    return examples


def renumbers(scan_id: str, config: DataConfig) -> bool:
    """Whether a ring-less scan's examples are numbered afresh (``data.renumber_faulted``, a
    share drawn from the scan id, the same for any worker count)."""
    if not config.renumber_faulted:
        return False
    # Its own stream of the scan id (the sources draw the unit, rig and shuffle from others).
    rng = np.random.default_rng(np.random.SeedSequence([scan_seed(scan_id), 41]))
    return bool(rng.random() < config.renumber_faulted)


def rig_profile(scan_id: str, config: DataConfig):
    """The :class:`jaxfault.rig.Rig` a simulated rig scan is measured against
    (``SourceConfig.rig_share``): learnt from another normal sweep of its unit, read as the
    scan is (with its ring field or without). None for other scans, and where that sweep
    gives no rig (its rings not recoverable): the scan then goes without a profile."""
    from jaxfault.rig import Rig, RigError
    from jaxfault.sources import is_rig, load_sibling

    if not is_rig(config.source, scan_id):
        return None
    try:
        return Rig.learn([load_sibling(config.source, scan_id)], config)
    except RigError as error:
        logger.info("scan %s goes without a rig profile: %s", scan_id, error)
        return None


def _write_npz_atomic(path: Path, arrays: dict) -> None:
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    try:
        with tmp.open("wb") as f:
            np.savez(f, **arrays)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def _build_shard(path: str, scan_ids: list[str], config: DataConfig) -> int:
    """Builds and atomically writes one shard; returns how many scans it used."""
    skipped: list[SkippedScan] = []
    examples = []
    for scan_id, cloud in iter_scans(config.source, scan_ids, skipped):
        examples.extend(make_examples(scan_id, cloud, config))
    n = config.n_input
    arrays = {
        "points": np.stack([e["points"] for e in examples])
        if examples
        else np.zeros((0, n, 3), np.float32),
        "valid": np.stack([e["valid"] for e in examples]) if examples else np.zeros((0, n), bool),
        "grid": np.stack([e["grid"] for e in examples])
        if examples
        else np.zeros((0, config.grid.ring_groups, config.grid.sectors, 4), np.float32),
        "label": np.array([e["label"] for e in examples], np.int8),
        "scan_id": np.array([e["scan_id"] for e in examples], dtype=str),
        "params": np.array([e["params"] for e in examples], dtype=str),
        "n_points": np.array([e["n_points"] for e in examples], np.int32),
        "skipped": np.array([f"{s.scan_id}: {s.reason}" for s in skipped], dtype=str),
    }
    _write_npz_atomic(Path(path), arrays)
    return len(scan_ids) - len(skipped)


def _shard_tasks(out: Path, config: DataConfig, ids: list[str]) -> list[tuple[str, list[str]]]:
    tasks = []
    for split, members in assign_splits(ids, config).items():
        (out / split).mkdir(parents=True, exist_ok=True)
        for i in range(0, len(members), config.scans_per_shard):
            path = out / split / f"shard-{i // config.scans_per_shard:05d}.npz"
            tasks.append((str(path), members[i : i + config.scans_per_shard]))
    return tasks


def _check_build_config(out: Path, config: DataConfig) -> None:
    record = out / "build.json"
    wanted = {"version": jaxfault.__version__, "config": config.to_json()}
    if record.exists():
        found = json.loads(record.read_text())
        if isinstance(found, dict) and isinstance(found.get("config"), dict):
            with contextlib.suppress(TypeError, ValueError):  # fields since removed: differing
                # Fields added since the build keep their defaults, which reproduce it.
                found["config"] = from_json(DataConfig, found["config"]).to_json()
        if found != wanted:
            raise ValueError(
                f"{out} holds a build of a different configuration or version (differing: "
                f"{differing_text(found, wanted)}); "
                f"use another --out or delete it"
            )
        return
    out.mkdir(parents=True, exist_ok=True)
    tmp = record.with_suffix(".tmp")
    tmp.write_text(json.dumps(wanted, indent=2, sort_keys=True))
    os.replace(tmp, record)


def build_dataset(
    out: str | os.PathLike,
    config: DataConfig,
    *,
    workers: int | None = None,
    progress: bool = True,
) -> dict:
    """Builds (or resumes) the dataset in `out` and returns the manifest.

    Args:
      out: build directory.
      config: what to build.
      workers: processes (default: all CPUs); 1 builds in this process.
      progress: show a progress bar with ETA on stderr.
    """
    out = Path(out)
    ids = list_scans(config.source, config.num_scans)  # a bad source is refused before a write
    _check_build_config(out, config)
    tasks = _shard_tasks(out, config, ids)
    todo = [t for t in tasks if not Path(t[0]).exists()]
    total_scans = sum(len(ids) for _, ids in tasks)
    bar = tqdm(
        total=total_scans,
        initial=total_scans - sum(len(ids) for _, ids in todo),
        unit="scan",
        desc="build",
        disable=not progress,
        file=sys.stderr,
    )
    workers = (os.cpu_count() or 1) if workers is None else workers
    if workers <= 1 or len(todo) <= 1:
        for path, ids in todo:
            _build_shard(path, ids, config)
            bar.update(len(ids))
    else:
        with spawn_pool(workers, keep_freed_memory) as pool:
            futures = {pool.submit(_build_shard, path, ids, config): len(ids) for path, ids in todo}
            for future in as_completed(futures):
                future.result()
                bar.update(futures[future])
    bar.close()
    manifest = _manifest(out, tasks, config)
    tmp = out / "manifest.json.tmp"
    tmp.write_text(json.dumps(manifest, indent=2, sort_keys=True))
    os.replace(tmp, out / "manifest.json")
    if manifest["skipped"]:
        logger.warning("%d scan(s) skipped; see manifest.json", len(manifest["skipped"]))
    return manifest


def _manifest(out: Path, tasks, config: DataConfig) -> dict:
    counts = {s: dict.fromkeys(CLASSES, 0) for s in SPLITS}
    shards, skipped = [], []
    for path, _ in tasks:
        path = Path(path)
        with np.load(path) as shard:
            labels = shard["label"]
            skipped.extend(shard["skipped"].tolist())
        split = path.parent.name
        for class_id, name in enumerate(CLASSES):
            counts[split][name] += int(np.sum(labels == class_id))
        shards.append(
            {
                "path": path.relative_to(out).as_posix(),
                "examples": int(labels.size),
                "sha256": hashlib.sha256(path.read_bytes()).hexdigest(),
            }
        )
    return {
        "version": jaxfault.__version__,
        "config": config.to_json(),
        "classes": list(CLASSES),
        "counts": counts,
        "shards": shards,
        "skipped": skipped,
    }


def load_split(out: str | os.PathLike, split: str) -> dict[str, np.ndarray]:
    """All examples of one split as arrays (points, valid, grid, label, scan_id, params,
    n_points)."""
    out = Path(out)
    manifest_path = out / "manifest.json"
    if not manifest_path.exists():
        raise FileNotFoundError(f"{out} has no manifest.json: the build is missing or unfinished")
    if split not in SPLITS:
        raise ValueError(f"split must be one of {SPLITS}, got {split!r}")
    manifest = json.loads(manifest_path.read_text())
    keys = ("points", "valid", "grid", "label", "scan_id", "params", "n_points")
    parts = {k: [] for k in keys}
    for shard in manifest["shards"]:
        if not shard["path"].startswith(f"{split}/"):
            continue
        with np.load(out / shard["path"]) as data:
            for k in keys:
                parts[k].append(data[k])
    if not parts["label"]:
        raise ValueError(f"split {split!r} of {out} is empty")
    return {k: np.concatenate(v) for k, v in parts.items()}


def check_data_folder(folder: Path) -> None:
    """Refuses a folder that holds neither a dataset (built, or a build to resume) nor
    point-cloud files, before anything is loaded.

    Raises:
      FileNotFoundError: no such folder; ValueError: nothing usable in it.
    """
    if not folder.is_dir():
        raise FileNotFoundError(
            f"--data {folder}: no such folder (give a built dataset or a folder of your sweeps; "
            "without --data the model's own test split is built)"
        )
    if not any((folder / name).exists() for name in ("manifest.json", "build.json")):
        if not any(is_scan_file(p) for p in folder.rglob("*")):
            raise ValueError(
                f"--data {folder} holds neither a dataset (manifest.json) nor point-cloud files "
                f"({SUFFIX_TEXT})"
            )


def evaluation_data(config, data, *, own, sweeps, workers: int | None = None) -> Path:
    """The built dataset that a model of run config `config` is evaluated on.

    Args:
      config: the model's :class:`jaxfault.config.TrainConfig`.
      data: a built dataset (evaluated as it is, whatever data config built it), a folder of
        the user's own normal sweeps, or None for the model's own data.
      own: where the model's own data is, or is built where it is not yet.
      sweeps: where the examples of a folder of sweeps are built: with the model's data
        config, faults synthesised on them and split by scan.
      workers: build processes (default: the config's).

    Raises:
      FileNotFoundError, ValueError: `data` is neither a dataset nor a folder of sweeps
        (:func:`check_data_folder`).
    """
    data_config, target = config.data, Path(own)
    if data is not None:
        data = Path(data)
        check_data_folder(data)
        if (data / "manifest.json").exists() or (data / "build.json").exists():
            target = data  # built (perhaps by another data config), or a build to resume
            if (data / "manifest.json").exists():
                return data
        else:
            scans = SourceConfig(kind="directory", path=str(data))
            data_config = dataclasses.replace(config.data, source=scans, num_scans=None)
            target = Path(sweeps)
    if not (target / "manifest.json").exists():
        what = data_config.source.path or f"{data_config.num_scans} simulated scans"
        logger.info(
            "building the evaluation data in %s from %s (range filter, fault synthesis, "
            "sampling: minutes for hundreds of scans; reused on the next run)",
            target,
            what,
        )
    build_dataset(target, data_config, workers=workers or config.build_workers)
    return target


def _build_config(args, rest: list[str]) -> DataConfig:
    """The DataConfig of ``--config`` (its ``get_config()``: a TrainConfig's data, or a
    DataConfig) or the defaults, with ``--config.data.FIELD=VALUE`` overrides, as train.py
    reads them: the same line builds the data a training run would."""
    from jaxfault.config import TrainConfig, apply_overrides, load_config

    overrides = []
    for item in rest:
        if not item.startswith("--config."):
            raise ValueError(
                f"unrecognised argument {item!r} (overrides are --config.data.FIELD=V)"
            )
        overrides.append(item[len("--config.") :])
    base = TrainConfig() if args.config is None else load_config(args.config)
    if isinstance(base, DataConfig):
        base = TrainConfig(data=base)
    if not isinstance(base, TrainConfig):
        raise ValueError(f"{args.config}: get_config() must return a TrainConfig or DataConfig")
    return apply_overrides(base, overrides).data


@entry_point
def main(argv: list[str] | None = None) -> int:
    from jaxfault.config import overrides_help

    parser = argparse.ArgumentParser(
        prog="python -m jaxfault.data", description="Build the labelled fault dataset."
    )
    sub = parser.add_subparsers(dest="command", required=True)
    configs = Path(__file__).resolve().parents[1] / "configs"
    b = sub.add_parser(
        "build",
        help="build or resume a dataset",
        description="Build or resume the dataset of a config: the one train.py builds for the "
        "same --config and --config.data.* overrides (e.g. --config.data.num_scans=100 "
        "--config.data.source.sensors=hdl32e,vlp16).",
        epilog=overrides_help(configs),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    b.add_argument("--out", required=True, help="build directory")
    b.add_argument(
        "--config", help="config file with get_config() (default: the DataConfig defaults)"
    )
    b.add_argument("--workers", type=int, default=None, help="build processes (default: all CPUs)")
    b.add_argument("--no-progress", action="store_true", help="no progress bar")
    args, rest = parser.parse_known_args(argv)
    log_to_stderr()
    keep_freed_memory()
    config = _build_config(args, rest)
    manifest = build_dataset(args.out, config, workers=args.workers, progress=not args.no_progress)
    print(
        json.dumps(
            {"out": args.out, "counts": manifest["counts"], "skipped": len(manifest["skipped"])},
            indent=2,
        )
    )
    return 0


if __name__ == "__main__":
    # Run through the importable module so worker processes unpickle jaxfault.data functions.
    import importlib

    sys.exit(importlib.import_module("jaxfault.data").main())
