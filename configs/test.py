"""Tiny configuration for the end-to-end test: a few steps, checkpoint, resume, evaluate."""

from jaxfault.config import DataConfig, ModelConfig, TrainConfig


def get_config() -> TrainConfig:
    return TrainConfig(
        data=DataConfig(num_scans=8, n_input=128, scans_per_shard=4),
        model=ModelConfig(
            name="hybrid", k=8, dim=16, num_heads=2, mlp_dim=32, gcn_width=16, occupancy=True
        ),
        batch_size=4,
        eval_batch_size=4,
        epochs=2,
        build_workers=1,
    )
