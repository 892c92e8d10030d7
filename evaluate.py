"""Evaluate a trained fault detector on the test split.

    python evaluate.py --workdir runs/default
    python evaluate.py --checkpoint pretrained/default [--data runs/default/data] [--out DIR]

(The paper's Table I grid is ``python -m jaxfault.table1``.)

Writes report.json (accuracy, per-class precision/recall/F1, confusion matrix, parameter count,
latency per scan) and confusion.png, and prints the report. Without --data the test split is
built from the checkpoint's own data config (same config, same split) where the run's data is
missing; --data names a built dataset or a folder of sweeps, and nothing else.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import sys
from pathlib import Path

from jaxfault.cli import log_to_stderr
from jaxfault.config import overrides_help
from jaxfault.data import check_data_folder
from jaxfault.memory import keep_freed_memory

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
        help="a run directory (its best checkpoint)",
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
    args, rest = parser.parse_known_args(argv)
    log_to_stderr("evaluate")
    keep_freed_memory()
    if "--table1" in rest:
        parser.error(
            "Table I has its own command: python -m jaxfault.table1 --config ... --workdir ..."
        )
    if rest:
        parser.error(f"unrecognised arguments {rest}")
    if bool(args.workdir) == bool(args.checkpoint):
        parser.error("give exactly one of --workdir and --checkpoint")
    source = Path(args.workdir or args.checkpoint)
    if args.data:
        check_data_folder(Path(args.data))
    # Imported once the arguments are read: --help and a usage error need no JAX.
    from jaxfault.data import evaluation_data
    from jaxfault.evaluation import evaluate_predictor
    from jaxfault.predict import load_predictor

    predictor = load_predictor(source)
    config = predictor.config
    out = Path(args.out or (source if args.workdir else "eval"))
    own = Path(config.data_dir or (source / "data" if args.workdir else out / "data"))
    data = evaluation_data(config, args.data, own=own, sweeps=out / "data")
    report = evaluate_predictor(predictor, data, out, split=args.split)
    print(json.dumps(report, indent=2))
    print(f"wrote {out / 'report.json'} and {out / 'confusion.png'}")


if __name__ == "__main__":
    sys.exit(main())
