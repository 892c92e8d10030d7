"""Evaluate a trained fault detector on the test split.

    python evaluate.py --workdir runs/default
    python evaluate.py --checkpoint pretrained/default [--data runs/default/data] [--out DIR]

(The paper's Table I grid is ``python -m jaxfault.table1``.)

Writes report.json (accuracy with its 95 % interval, per-class precision/recall/F1, confusion
matrix, parameter count, latency per scan) and confusion.png, and prints the report. Without
--data the test split is built from the checkpoint's own data config (same config, same split)
where the run's data is missing; --data names a built dataset or a folder of sweeps, and nothing
else. The default output folder is the run's own for its own test split, else
``eval/pretrained-default`` or ``eval/runs-mine-on-scans``: two evaluations never share a build.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
from pathlib import Path

from jaxfault.cli import entry_point, log_to_stderr
from jaxfault.data import check_data_folder
from jaxfault.memory import keep_freed_memory

logger = logging.getLogger("evaluate")


@entry_point
def main(argv=None):
    parser = argparse.ArgumentParser(
        description="Evaluate a lidar fault detector on a test split: report.json (accuracy, "
        "per-class precision / recall / F1, confusion matrix, parameters, latency) and "
        "confusion.png. Without --data the test split is rebuilt from the model's own data "
        "config (minutes for hundreds of simulated scans; reused on the next run).",
        epilog="The model's own config decides the data and the model: evaluate takes no "
        "--config overrides (train.py and python -m jaxfault.data do).",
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
    parser.add_argument(
        "--out",
        help="where to write the report and build its data (default: the workdir for its own "
        "test split, else eval/pretrained-default or eval/runs-mine-on-scans)",
    )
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
    if any(item.startswith("--config") for item in rest):
        parser.error(
            "evaluate takes no --config overrides: the model's own config decides its data "
            "(give --data for other data)"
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
    out = Path(args.out) if args.out else default_out(source, args.data, bool(args.workdir))
    own = Path(config.data_dir or (source / "data" if args.workdir else out / "data"))
    data = evaluation_data(config, args.data, own=own, sweeps=out / "data")
    report = evaluate_predictor(predictor, data, out, split=args.split)
    print(json.dumps(report, indent=2))
    print(f"wrote {out / 'report.json'} and {out / 'confusion.png'}")


def default_out(source: Path, data: str | None, workdir: bool) -> Path:
    """The default output folder: the run itself for its own test split, else one of
    ``eval/`` named for the model and the data, so that two evaluations never share a build.
    """
    if workdir and data is None:
        return source
    name = "-".join(source.resolve().parts[-2:])  # pretrained-default, runs-mine
    if data is not None:
        name += "-on-" + Path(data).resolve().name
    return Path("eval") / name


if __name__ == "__main__":
    sys.exit(main())
