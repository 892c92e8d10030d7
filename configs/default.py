"""The CPU configuration: build the data, train and evaluate on a 2-core machine in 30 min.

Choices (see README for the measured result): 400 simulated source scans (1,600 examples),
the 512 points nearest the sensor per example (the paper's distance sampling; they cover the
ground rings within about 4 m, where all three faults show), a narrow hybrid (width 32,
2 heads, attention over all 512 points, 4 graph convolutions of width 32), batch 16.
"""

from jaxfault.data import DataConfig
from jaxfault.models import ModelConfig
from jaxfault.training import TrainConfig


def get_config() -> TrainConfig:
    return TrainConfig(
        data=DataConfig(num_scans=400, n_input=512),
        model=ModelConfig(
            name="hybrid",
            k=16,
            dim=32,
            num_heads=2,
            mlp_dim=64,
            gcn_width=32,
            token_set="all",
        ),
        batch_size=16,
        learning_rate=1e-3,
        epochs=30,
    )
