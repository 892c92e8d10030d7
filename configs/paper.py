"""The paper's settings, for an accelerator: 7,000 normal + 21,000 faulty scans, N = 12,000,
k = 16, 2 Transformer layers, F = 64, batch 16, Adam 1e-3, 100 epochs."""

from jaxfault.config import DataConfig, ModelConfig, TrainConfig


def get_config() -> TrainConfig:
    return TrainConfig(
        data=DataConfig(num_scans=7000, n_input=12_000, scans_per_shard=64),
        model=ModelConfig(name="hybrid"),
        batch_size=16,
        learning_rate=1e-3,
        epochs=100,
    )
