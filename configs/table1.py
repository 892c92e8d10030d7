"""The Table I grid at CPU scale: the main job's data and schedule, 7 epochs per row.

Every row of ``python evaluate.py --table1 --config configs/table1.py --workdir table1
--realdata ../shared/realdata`` trains on the data of :mod:`configs.default` (600 simulated
scans from domain-randomised sensors, 1,024 points, channel failure by clusters or dead lasers)
with the same batch, warm-up and cosine schedule, for 7 epochs: the length that the step times
measured on this project's 2-core CPU before the grid ran allowed. The CNN runs at half its
paper widths (stages 32-192, 0.84 M parameters against 3.32 M): at full width one CNN row alone
would have run past 2 hours. The other baselines keep the paper's widths; the hybrid keeps the
main job's. The step times, and those of the grid itself: benchmarks/README.md, "Table I".
"""

import dataclasses
from pathlib import Path

from jaxfault.config import TrainConfig, load_config


def get_config() -> TrainConfig:
    config = load_config(Path(__file__).with_name("default.py"))
    model = dataclasses.replace(config.model, cnn_channels=(32, 64, 128, 192))
    return dataclasses.replace(config, epochs=7, model=model)
