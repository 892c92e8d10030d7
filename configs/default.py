"""The CPU configuration: build the data, train and evaluate on a 2-core machine in 30 min.

Choices (measured: benchmarks/README.md, "Main job"): 600 simulated source scans (2,400
examples) from domain-randomised sensors (the seven presets of :data:`TRAINED_SENSORS`; a
quarter of the ring-less scans shuffled, so that rings recovered from geometry are trained
too), spin rate 5-20 Hz, mounting height 0.5-2.5 m, tilt, ego body, noise, dual returns and the
imperfections of real units; five scene families), so that the model learns the faults rather
than one sensor; the paper's window of the 12,288 points nearest the sensor, kept at 1/12
density (1,024 points, ``stride=12``); a narrow hybrid (width 32, 2 heads, keys/values on 1/8
of the points, 4 graph convolutions of width 32) with the CPU options ``point_features``,
``pool="sectors"``, ``gcn_norm`` and the occupancy branch over the sweep's firing-grid
occupancy (returns against the sensor's own firing slots; see
:class:`jaxfault.models.ModelConfig`); batch 16, Adam with a one-epoch warm-up to 3e-3 and a
cosine decay over 16 epochs. Channel failure is drawn by clusters (the paper's) or as dead
lasers, with even odds.
"""

from jaxfault.config import (
    ChannelFailureConfig,
    DataConfig,
    FaultConfig,
    ModelConfig,
    SourceConfig,
    TrainConfig,
)

# The presets of the shipped model. Every preset with the new mounts (SourceConfig.mounts) was
# measured as well and is worse on the real sweeps at this scale (benchmarks/README.md, "Real
# sensors").
TRAINED_SENSORS = ("hdl32e", "hdl32e_20hz", "vlp16", "vlp32c", "hdl64e", "os1_64", "os1_128")


def get_config() -> TrainConfig:
    return TrainConfig(
        data=DataConfig(
            source=SourceConfig(sensors=TRAINED_SENSORS, randomize=True, shuffle_share=0.25),
            num_scans=600,
            n_input=1024,
            stride=12,
            faults=FaultConfig(channel_failure=ChannelFailureConfig(method="mixed")),
        ),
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
            occupancy=True,
        ),
        batch_size=16,
        learning_rate=3e-3,
        lr_schedule="cosine",
        warmup_epochs=1.0,
        epochs=16,
    )
