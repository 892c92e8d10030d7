"""Train a lidar fault detector.

    python train.py --config configs/default.py --workdir runs/default [--config.batch_size=32]
    python train.py --config configs/default.py --workdir runs/mine --init pretrained/default \
        --config.data.source.kind=directory --config.data.source.path=DIR   # fine-tune

Builds the dataset when the cache lacks it, trains, validates every epoch and checkpoints; run
the same command again to resume. Overrides name config fields with dots
(``--config.model.name=gcn3d``, ``--config.data.n_input=2048``).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from jaxfault.cli import entry_point, log_to_stderr
from jaxfault.config import TrainConfig, load_config, overrides_help
from jaxfault.memory import keep_freed_memory


@entry_point
def main(argv=None):
    parser = argparse.ArgumentParser(
        description="Train a lidar fault detector: build (or reuse) the dataset, train with "
        "checkpoints every epoch, resume when run again with the same command.",
        epilog=overrides_help(Path(__file__).resolve().parent / "configs"),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--config", required=True, help="config file with get_config()")
    parser.add_argument(
        "--workdir", required=True, help="run directory: data, checkpoints, metrics (resumed)"
    )
    parser.add_argument(
        "--init",
        help="fine-tune: start from this run's or shipped model's weights (fresh optimiser); "
        "same as --config.init=PATH",
    )
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    args, rest = parser.parse_known_args(argv)
    overrides = []
    for item in rest:
        if not item.startswith("--config."):
            parser.error(f"unrecognised argument {item!r}")
        overrides.append(item[len("--config.") :])
    log_to_stderr()
    keep_freed_memory()
    # Imported once the arguments are read: --help and a usage error need no JAX.
    from jaxfault.training import train_and_evaluate

    if args.init is not None:
        overrides.append(f"init={args.init}")
    config = load_config(args.config, overrides, kind=TrainConfig)
    result = train_and_evaluate(config, args.workdir, progress=not args.no_progress)
    print(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
