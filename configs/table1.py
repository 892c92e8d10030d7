"""The Table I grid at CPU scale: the main job's data and schedule, 7 epochs per row.

Every row of ``python evaluate.py --table1 --config configs/table1.py --workdir table1
--realdata ../shared/realdata`` trains on the data of :mod:`configs.default` (600 simulated
scans from domain-randomised sensors, 1,024 points, channel failure by clusters or dead lasers)
with the same batch, warm-up and cosine schedule, for 7 epochs: measured on this project's
2-core CPU, one epoch of the eight rows takes about 22 minutes (hybrid 0.58 s a step, 3D-GCN
0.87, PointNet++ 1.83, PointNeXt 0.56, CNN 3.56; 105 steps an epoch), so 7 epochs and the two
dataset builds fit in about 3 hours. The baselines keep the paper's widths; the hybrid keeps
the main job's.
"""

import dataclasses
import importlib.util
from pathlib import Path

from jaxfault.training import TrainConfig


def get_config() -> TrainConfig:
    path = Path(__file__).with_name("default.py")
    spec = importlib.util.spec_from_file_location("configs_default", path)
    default = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(default)
    return dataclasses.replace(default.get_config(), epochs=7)
