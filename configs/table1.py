"""The Table I grid at CPU scale: the main job's data and schedule, 7 epochs per row.

Every row of ``python evaluate.py --table1 --config configs/table1.py --workdir table1
--realdata ../shared/realdata`` trains on the data of :mod:`configs.default` (600 simulated
scans from domain-randomised sensors, 1,024 points, channel failure by clusters or dead lasers)
with the same batch, warm-up and cosine schedule, for 7 epochs: measured on this project's
2-core CPU (batch 16, 105 steps an epoch): hybrid 0.58 s a step, 3D-GCN 0.87 (1.0 with the
occupancy branch), PointNet++ 1.83, PointNeXt 0.56. The CNN at the paper's 3.32 M parameters
(stage widths 64-384) takes 3.56 s a step, 44 minutes a row, which alone would put the grid
past 3 hours; at half its widths (32-192, 0.84 M parameters, 4 x fewer FLOPs) it takes about
0.9 s, so the eight rows and the two dataset builds fit in about 2.5 hours. The other baselines
keep the paper's widths; the hybrid keeps the main job's.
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
    config = default.get_config()
    model = dataclasses.replace(config.model, cnn_channels=(32, 64, 128, 192))
    return dataclasses.replace(config, epochs=7, model=model)
