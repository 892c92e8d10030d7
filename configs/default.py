"""The CPU configuration: build the data, train and evaluate on a 2-core machine in 30 min.

Choices (see README for the measured result): 600 simulated source scans (2,400 examples);
the paper's window of the 12,288 points nearest the sensor, kept at 1/12 density (1,024
points, ``stride=12``): the nearest few thousand points alone are the partial rings beside the
car that the body does not hide, where a sector fault or a thinned cloud barely shows; a
narrow hybrid (width 32, 2 heads, keys/values on 1/8 of the points, 4 graph convolutions of
width 32) with three additions the short CPU budget needs (``point_features``,
``pool="sectors"``, ``gcn_norm``; see :class:`jaxfault.models.ModelConfig`); batch 16, Adam with
a one-epoch warm-up to 3e-3 and a cosine decay over 20 epochs.
"""

from jaxfault.data import DataConfig
from jaxfault.models import ModelConfig
from jaxfault.training import TrainConfig


def get_config() -> TrainConfig:
    return TrainConfig(
        data=DataConfig(num_scans=600, n_input=1024, stride=12),
        model=ModelConfig(
            name="hybrid",
            k=16,
            dim=32,
            num_heads=2,
            mlp_dim=64,
            gcn_width=32,
            token_set="pooled",
            token_stride=8,
            point_features=True,
            pool="sectors",
            gcn_norm=True,
        ),
        batch_size=16,
        learning_rate=3e-3,
        lr_schedule="cosine",
        warmup_epochs=1.0,
        epochs=20,
    )
