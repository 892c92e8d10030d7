"""A Table I row's first epochs again, with one change: does the change make it learn?

    python benchmarks/probe.py table1-paper/pointnext-fps --workdir /tmp/probe-radii \\
        --steps 210 model.next_radii="(6.5, 13.0, 26.0, 52.0)"

Trains the row's own configuration (its ``config.json``: data, dataset, seed, schedule and
model) with the given ``key=value`` overrides for `--steps` steps, the same learning-rate
schedule as the row (the schedule still spans the row's epochs; only the run stops early), and
prints each finished epoch's training loss, training accuracy and validation accuracy beside
the row's own at the same epoch. With no override it retraces the row. A diagnostic, not a
row: what it changes is not applied to one row of the table alone.
"""

from __future__ import annotations

import argparse
import json
import logging
from pathlib import Path

from diagnose import epochs  # this folder's script, on the path when run as one

from jaxfault.config import apply_overrides
from jaxfault.memory import keep_freed_memory
from jaxfault.predict import config_from_json
from jaxfault.training import train_and_evaluate


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("row", type=Path, help="a finished Table I row's folder")
    parser.add_argument("overrides", nargs="*", help="config overrides, key.sub=value")
    parser.add_argument("--workdir", type=Path, required=True, help="the probe's run folder")
    parser.add_argument("--steps", type=int, default=210, help="training steps (default 210)")
    args = parser.parse_intermixed_args(argv)
    keep_freed_memory()
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    if not (args.row / "config.json").exists():
        parser.error(f"{args.row} is not a run folder (no config.json)")
    config = config_from_json(json.loads((args.row / "config.json").read_text()))
    config = apply_overrides(config, [*args.overrides, f"max_steps={args.steps}"])
    train_and_evaluate(config, args.workdir, progress=False)
    row, probe = epochs(args.row), epochs(args.workdir)
    print(f"# {args.row} with {' '.join(args.overrides) or 'no change'}")
    print("epoch | train loss row / probe | train accuracy row / probe | val accuracy row / probe")
    for a, b in zip(row, probe, strict=False):
        print(
            f"{b['epoch']} | {a['train_loss']:.3f} / {b['train_loss']:.3f}"
            f" | {a['train_accuracy']:.3f} / {b['train_accuracy']:.3f}"
            f" | {a['val_accuracy']:.3f} / {b['val_accuracy']:.3f}"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
