"""Write the sweeps of a Velodyne pcap as one ``.npz`` file each (xyz, intensity-free, ring,
timestamp), ready for ``--config.data.source.kind=directory`` training or fine-tuning.

    python examples/pcap_to_scans.py --pcap drive.pcap --out scans/ [--sensor vlp16]
        [--first 0] [--count 1000]

Sweeps with an error (truncated packets, empty) are skipped and counted. File names are the
sweep index, zero-padded, so the directory source keeps the recording's order; a
``timestamps.txt`` beside them gives the stream CLI the real timing.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from jaxfault.io import PointCloud, write_points
from jaxfault.monitor.frames import PCAP_MODELS, pcap_frames


def main() -> None:
    # Defaults written into the help by hand: the formatter that adds them would also print
    # "(default: None)" after the required options.
    parser = argparse.ArgumentParser(description=" ".join(__doc__.split("\n\n")[0].split()))
    parser.add_argument("--pcap", required=True, help="the Velodyne capture")
    parser.add_argument("--out", required=True, help="output folder")
    parser.add_argument(
        "--sensor",
        default="hdl32e",
        choices=list(PCAP_MODELS),
        help="the sensor preset decoded (default: %(default)s)",
    )
    parser.add_argument(
        "--first", type=int, default=0, help="first sweep to write (default: %(default)s)"
    )
    parser.add_argument(
        "--count", type=int, default=None, help="most sweeps to write (default: all)"
    )
    args = parser.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    written, skipped, stamps = 0, 0, []
    for frame in pcap_frames(args.pcap, sensor=args.sensor):
        if frame.index < args.first or (args.count is not None and written >= args.count):
            continue
        if frame.error is not None or frame.xyz is None or len(frame.xyz) == 0:
            skipped += 1
            continue
        write_points(out / f"{frame.index:06d}.npz", PointCloud(frame.xyz, ring=frame.ring))
        stamps.append(f"{frame.timestamp:.6f} {frame.duration or 0.0:.6f}")
        written += 1
    (out / "timestamps.txt").write_text("\n".join(stamps) + "\n")
    print(f"wrote {written} sweeps to {out} ({skipped} skipped with errors)")


if __name__ == "__main__":
    main()
