"""Evaluate a trained fault detector on the test split.

    python evaluate.py --workdir runs/default
    python evaluate.py --checkpoint pretrained/default [--data runs/default/data] [--out DIR]
    python evaluate.py --table1 --config configs/default.py --workdir runs/table1 \
        [--rows hybrid:distance,gcn3d:distance] [--realdata ../shared/realdata] \
        [--config.epochs=10]

Writes report.json (accuracy, per-class precision/recall/F1, confusion matrix, parameter count,
latency per scan) and confusion.png, and prints the report. Without --data the test split is
built from the checkpoint's own data config (same config, same split) where the run's data is
missing; --data names a built dataset or a folder of sweeps, and nothing else.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import os
import sys
from pathlib import Path

from jaxfault.cli import log_to_stderr
from jaxfault.config import SourceConfig, load_config, overrides_help
from jaxfault.io import SUFFIX_TEXT, is_scan_file
from jaxfault.table1 import ROWS, parse_rows, run_table1

logger = logging.getLogger("evaluate")


def main(argv=None) -> int:
    try:
        _main(argv)
    except (FileNotFoundError, ValueError) as exc:
        if os.environ.get("JAXFAULT_DEBUG"):
            raise
        print(f"error: {exc}", file=sys.stderr)
        return 2
    return 0


def _main(argv=None):
    parser = argparse.ArgumentParser(
        description="Evaluate a lidar fault detector on a test split: report.json (accuracy, "
        "per-class precision / recall / F1, confusion matrix, parameters, latency) and "
        "confusion.png. Without --data the test split is rebuilt from the model's own data "
        "config (minutes for hundreds of simulated scans; reused on the next run).",
        epilog=overrides_help(Path(__file__).resolve().parent / "configs"),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument(
        "--workdir",
        help="a run directory (its best checkpoint); with --table1, the grid's directory",
    )
    parser.add_argument(
        "--checkpoint", help="a checkpoint or shipped model folder (pretrained/default)"
    )
    parser.add_argument(
        "--data",
        help="a built dataset, or a folder of your own normal sweeps (faults are synthesised "
        "on them and their test split evaluated); default: the run's data",
    )
    parser.add_argument("--out", help="where to write the report (default: workdir or ./eval)")
    parser.add_argument(
        "--split",
        default="test",
        choices=("train", "val", "test"),
        help="the split to evaluate (default: %(default)s)",
    )
    parser.add_argument(
        "--table1",
        action="store_true",
        help="train and evaluate the paper's Table I rows at the size of --config, writing "
        "table1.md, table1.json and confusion.png in --workdir (resumable: run it again)",
    )
    parser.add_argument("--config", help="base config for --table1")
    parser.add_argument(
        "--rows",
        default=", ".join(
            f"{r.model}:{r.sampling}" + ("" if r.options else ":paper") for r in ROWS
        ),
        help="--table1 rows, model:sampling[:paper] (paper = without the CPU options); "
        "default: %(default)s",
    )
    parser.add_argument(
        "--realdata", help="--table1: also check every row on the real sweeps of this folder"
    )
    parser.add_argument(
        "--real-draws",
        type=int,
        default=4,
        help="--table1: draws per fault on a real sweep (default: %(default)s)",
    )
    args, rest = parser.parse_known_args(argv)
    log_to_stderr("evaluate")
    if args.table1:
        if not (args.config and args.workdir):
            parser.error("--table1 needs --config and --workdir")
        overrides = [r[len("--config.") :] for r in rest if r.startswith("--config.")]
        rows = run_table1(
            load_config(args.config, overrides),
            args.workdir,
            parse_rows(args.rows),
            realdata=args.realdata,
            real_draws=args.real_draws,
        )
        print((Path(args.workdir) / "table1.md").read_text())
        return rows
    if rest:
        parser.error(f"unrecognised arguments {rest}")
    if bool(args.workdir) == bool(args.checkpoint):
        parser.error("give exactly one of --workdir and --checkpoint")
    source = Path(args.workdir or args.checkpoint)
    if args.data:
        _check_data_folder(Path(args.data))
    # Imported once the arguments are read: --help and a usage error need no JAX.
    from jaxfault.data import build_dataset
    from jaxfault.evaluation import evaluate_predictor
    from jaxfault.predict import load_predictor

    predictor = load_predictor(source)
    config = predictor.config
    out = Path(args.out or (source if args.workdir else "eval"))
    data_config = config.data
    data = Path(args.data or config.data_dir or (source / "data" if args.workdir else out / "data"))
    if args.data and not (data / "manifest.json").exists() and _has_scans(data):
        # A folder of the user's own normal sweeps: build its examples with the model's data
        # config (faults synthesised on them, split by scan), beside the report.
        scans = SourceConfig(kind="directory", path=str(data))
        data_config = dataclasses.replace(config.data, source=scans, num_scans=None)
        data = out / "data"
    if args.data and (data / "manifest.json").exists():
        # A built dataset (perhaps of another model's data config): evaluate it as it is.
        report = evaluate_predictor(predictor, data, out, split=args.split)
        print(json.dumps(report, indent=2))
        print(f"wrote {out / 'report.json'} and {out / 'confusion.png'}")
        return
    if not (data / "manifest.json").exists():
        what = data_config.source.path or f"{data_config.num_scans} simulated scans"
        logger.info(
            "building the evaluation data in %s from %s (range filter, fault synthesis, "
            "sampling: minutes for hundreds of scans; reused on the next run)",
            data,
            what,
        )
    build_dataset(data, data_config, workers=config.build_workers)  # no-op when complete
    report = evaluate_predictor(predictor, data, out, split=args.split)
    print(json.dumps(report, indent=2))
    print(f"wrote {out / 'report.json'} and {out / 'confusion.png'}")


def _has_scans(folder: Path) -> bool:
    return folder.is_dir() and any(is_scan_file(p) for p in folder.rglob("*"))


def _check_data_folder(folder: Path) -> None:
    """Refuses a --data folder that holds neither a dataset (built, or a build to resume) nor
    point-cloud files, before anything is loaded: building the model's simulated test split
    there instead (600 scans for the shipped model) is never what was asked for."""
    if not folder.is_dir():
        raise FileNotFoundError(
            f"--data {folder}: no such folder (give a built dataset or a folder of your sweeps; "
            "without --data the model's own test split is built)"
        )
    if not any((folder / name).exists() for name in ("manifest.json", "build.json")):
        if not _has_scans(folder):
            raise ValueError(
                f"--data {folder} holds neither a dataset (manifest.json) nor point-cloud files "
                f"({SUFFIX_TEXT})"
            )


if __name__ == "__main__":
    sys.exit(main())
