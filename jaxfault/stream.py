"""``python -m jaxfault.stream``: the monitor's CLI (:mod:`jaxfault.monitor.cli`).

The frame readers, fault injection and the detector loop live in :mod:`jaxfault.monitor`;
their names are re-exported here for code that imports them from this module.
"""

import sys

from jaxfault.monitor.cli import main
from jaxfault.monitor.frames import (
    PCAP_MODELS,
    StreamFrame,
    directory_frames,
    pcap_frames,
    pointcloud2_xyz,
    rosbag_frames,
    sim_frames,
)
from jaxfault.monitor.inject import inject_faults, parse_fault
from jaxfault.monitor.run import run_stream

__all__ = [
    "PCAP_MODELS",
    "StreamFrame",
    "directory_frames",
    "inject_faults",
    "main",
    "parse_fault",
    "pcap_frames",
    "pointcloud2_xyz",
    "rosbag_frames",
    "run_stream",
    "sim_frames",
]

if __name__ == "__main__":
    sys.exit(main(prog="python -m jaxfault.stream"))
