"""The audit command: many recordings through the verifier, into Parquet tables and a report.

python -m jaxfault.audit drive1.bag drive2.pcap scans/ --out audit/ --sensor vlp16
python -m jaxfault.audit logs/*.bag --out audit/ --engine ray --address auto --workers 8
"""

from __future__ import annotations

import argparse
import sys

from jaxfault import DEFAULT_MODEL
from jaxfault.cli import entry_point, log_to_stderr

__all__ = ["main"]


def _parser(prog: str) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog=prog,
        description="Audit a fleet's recordings: each through its own stepwise verifier, frame "
        "by frame; writes frames.parquet, episodes.parquet, summary.json and report.html. A "
        "killed audit resumes where it stopped.",
    )
    parser.add_argument(
        "logs", nargs="+", metavar="LOG",
        help="a folder of sweeps, a ROS bag (.bag, .mcap, .db3, a ROS 2 bag folder), a pcap, "
        "or sim:SEED[:FRAMES] (a simulated drive)",
    )  # fmt: skip
    parser.add_argument("--out", required=True, metavar="DIR", help="the output folder")
    parser.add_argument(
        "--engine", choices=("local", "ray"), default="local",
        help="local: this machine (default); ray: a Ray cluster (pip install -e '.[fleet]')",
    )  # fmt: skip
    parser.add_argument(
        "--address", metavar="ADDR",
        help="ray: the cluster (auto, ray://host:10001); default: start a local one",
    )  # fmt: skip
    parser.add_argument(
        "--workers", type=int, default=1, metavar="N",
        help="recordings audited side by side: processes (local) or actors (ray), default 1",
    )  # fmt: skip
    parser.add_argument(
        "--one-core", action="store_true",
        help="hold each worker to one core's threads (XLA and BLAS): for as many workers as "
        "cores",
    )  # fmt: skip
    parser.add_argument(
        "--model", default=str(DEFAULT_MODEL),
        help="model folder (default: the shipped pretrained/default); 'none' skips the model",
    )  # fmt: skip
    parser.add_argument(
        "--config", metavar="VERIFIER_CONFIG.py",
        help="verifier config file (get_config() -> VerifierConfig), e.g. configs/verifier.py",
    )  # fmt: skip
    parser.add_argument(
        "--rig", metavar="RIG.json",
        help="the units' rig (python -m jaxfault.rig learn); without one, each recording's "
        "verifier learns one from its first frames called normal",
    )  # fmt: skip
    parser.add_argument(
        "--sensor", metavar="KEY",
        help="a catalogue key: the sensor decoded from a pcap or simulated (hdl32e by "
        "default), or the elevation table for sweeps without rings",
    )  # fmt: skip
    parser.add_argument("--topic", help="a bag's PointCloud2 topic (for bags with several)")
    parser.add_argument(
        "--retry-errors", action="store_true",
        help="audit again the recordings an earlier run could not read",
    )  # fmt: skip
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.add_argument(
        "--no-report", action="store_true", help="no report.html (the tables and summary only)"
    )
    return parser


def _settings(args):
    """The audit's settings, every file in them checked here, before a worker starts."""
    from jaxfault.audit.worker import AuditSettings
    from jaxfault.config import VerifierConfig, load_config

    model = None if args.model.lower() == "none" else args.model
    if model is not None:
        from jaxfault.checkpoint import locate_checkpoint

        locate_checkpoint(model)  # a missing model is this command's error, not a worker's
    config = VerifierConfig()
    if args.config is not None:
        config = load_config(args.config, kind=VerifierConfig)
    if args.sensor is not None:
        from jaxfault.sensors import get_sensor

        get_sensor(args.sensor)
    if args.rig is not None:
        from jaxfault.rig import Rig

        Rig.load(args.rig)
    return AuditSettings(model, config, rig=args.rig, sensor=args.sensor, topic=args.topic)


@entry_point
def main(argv=None, prog: str = "python -m jaxfault.audit") -> int:
    args = _parser(prog).parse_args(argv)
    log_to_stderr()
    if args.one_core:
        # Before anything here imports JAX (checking the model does): a local worker runs in
        # this process, and a pool's spawned processes inherit the environment.
        from jaxfault.audit.worker import apply_thread_env

        apply_thread_env(True)
    from jaxfault.audit.runner import run_audit
    from jaxfault.memory import keep_freed_memory

    keep_freed_memory()
    summary = run_audit(
        args.logs, args.out, _settings(args), engine=args.engine, workers=args.workers,
        address=args.address, one_core=args.one_core, progress=not args.no_progress,
        retry_errors=args.retry_errors, report=not args.no_report,
    )  # fmt: skip
    totals = summary["totals"]
    where = args.out if args.no_report else f"{args.out}/report.html"
    print(
        f"{totals['recordings']} recordings ({totals['errors']} not read to the end), "
        f"{totals['frames']} frames, {totals['episodes']} fault episodes: {where}"
    )
    return 1 if totals["errors"] else 0


if __name__ == "__main__":
    sys.exit(main())
