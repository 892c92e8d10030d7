"""Evaluate a trained fault detector on the test split.

    python evaluate.py --workdir runs/default
    python evaluate.py --checkpoint pretrained/default [--data runs/default/data] [--out DIR]

Writes report.json (accuracy, per-class precision/recall/F1, confusion matrix, parameter count,
latency per scan) and confusion.png, and prints the report. The test split is rebuilt from the
checkpoint's own data config when --data does not hold it (same config, same split).
"""

from __future__ import annotations

import argparse
import json
import logging
from pathlib import Path

from jaxfault.data import build_dataset
from jaxfault.evaluation import evaluate_predictor
from jaxfault.predict import load_predictor


def main(argv=None):
    parser = argparse.ArgumentParser(description="Evaluate a lidar fault detector.")
    where = parser.add_mutually_exclusive_group(required=True)
    where.add_argument("--workdir", help="a run directory from train.py (its best checkpoint)")
    where.add_argument("--checkpoint", help="a checkpoint or shipped model folder")
    parser.add_argument("--data", help="dataset directory (default: the run's data)")
    parser.add_argument("--out", help="where to write the report (default: workdir or ./eval)")
    parser.add_argument("--split", default="test", choices=("train", "val", "test"))
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    source = Path(args.workdir or args.checkpoint)
    predictor = load_predictor(source)
    config = predictor.config
    data = Path(args.data or config.data_dir or (source / "data" if args.workdir else "eval/data"))
    build_dataset(data, config.data, workers=config.build_workers)  # no-op when complete
    out = Path(args.out or (source if args.workdir else "eval"))
    report = evaluate_predictor(predictor, data, out, split=args.split)
    print(json.dumps(report, indent=2))
    print(f"wrote {out / 'report.json'} and {out / 'confusion.png'}")


if __name__ == "__main__":
    main()
