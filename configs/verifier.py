"""The stepwise verifier's thresholds, as shipped.

How they were chosen: benchmarks/README.md, "Streaming detector".

    python -m jaxfault.stream --source pcap --path drive.pcap --config configs/verifier.py

Copy this file to tune a vehicle's verifier; flags on the command line (``--c-thresh 0.95``)
override what it sets.
"""

from jaxfault.config import VerifierConfig


def get_config() -> VerifierConfig:
    return VerifierConfig(
        c_thresh=0.9,
        l_counter_thresh=3,
        occupancy=True,
        hardware_id="lidar",
    )
