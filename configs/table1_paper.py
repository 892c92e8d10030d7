"""Table I in the paper's own setting: one sensor, one mounting, the paper's faults.

The data of ``configs/table1.py`` (600 simulated scans of the five scene families, the window
of the 12,288 points nearest the sensor kept at 1/12 density) from one unit: the HDL-32E
preset at 10 Hz, 1.84 m above the road and level, as on the paper's vehicle, with no domain
randomisation, and channel failure drawn as the paper draws it (clusters). Every row keeps the
schedule of ``configs/table1.py``:

    python -m jaxfault.table1 --config configs/table1_paper.py --rows setting \\
        --workdir table1-paper --realdata ../shared/realdata
"""

import dataclasses
from pathlib import Path

from jaxfault.config import FaultConfig, SourceConfig, TrainConfig, load_config


def get_config() -> TrainConfig:
    config = load_config(Path(__file__).with_name("table1.py"))
    data = dataclasses.replace(
        config.data, source=SourceConfig(sensors=("hdl32e",)), faults=FaultConfig()
    )
    return dataclasses.replace(config, data=data)
