"""Every configuration of the package (how a config file is loaded, overridden and saved:
:mod:`jaxfault.config.file`; the faults' configurations: :mod:`jaxfault.config.faults`; the
verifier's: :mod:`jaxfault.config.verifier`; this package re-exports their names).

The frozen dataclasses of every stage live in this package (they are re-exported by the
modules that use them: ``jaxfault.data.DataConfig``, ``jaxfault.models.ModelConfig``, ...), so
that anything that only *reads* a saved configuration, the predictor and the verifier among
them, needs neither the training code nor the simulator.
"""

from __future__ import annotations

import dataclasses

from jaxfault import CLASSES
from jaxfault.config.faults import (
    ChannelFailureConfig,
    FaultConfig,
    GlobalOcclusionConfig,
    PartialOcclusionConfig,
)
from jaxfault.config.file import (
    apply_overrides,
    differing_fields,
    differing_text,
    from_json,
    load_config,
    overrides_help,
    parse_value,
    to_json,
)
from jaxfault.config.verifier import VerifierConfig

__all__ = [
    "AugmentConfig",
    "ChannelFailureConfig",
    "DataConfig",
    "FaultConfig",
    "GlobalOcclusionConfig",
    "GridConfig",
    "ModelConfig",
    "PartialOcclusionConfig",
    "SourceConfig",
    "TrainConfig",
    "VerifierConfig",
    "apply_overrides",
    "differing_fields",
    "differing_text",
    "from_json",
    "load_config",
    "overrides_help",
    "parse_value",
    "to_json",
]

# ((x_min, x_max), (y_min, y_max), (z_min, z_max)) in metres, sensor frame.
DEFAULT_BOX = ((-50.0, 50.0), (-50.0, 50.0), (-3.0, 3.0))
# The simulator's scene families, by name (jaxfault.sim.scene takes them from here).
SCENE_FAMILIES = ("highway", "urban", "rural", "campus", "indoor")
KINDS = ("sim", "directory", "recording")


def sensor_presets() -> tuple[str, ...]:
    """The sensor names, one vocabulary everywhere (``--sensor``, ``--sensors``,
    ``SourceConfig.sensors``): the keys of the sensor catalogue, the one list."""
    from jaxfault.sensors import sensor_keys  # NumPy only

    return sensor_keys()


MODELS = ("hybrid", "gcn3d", "pointnet2", "pointnext", "cnn", "grid")
GRID_MODELS = MODELS  # every model can take the occupancy branch ("grid" is nothing else)


@dataclasses.dataclass(frozen=True)
class GridConfig:
    """Shape of the occupancy grid.

    Attributes:
      sectors: azimuth sectors (36 of 10 degrees by default).
      ring_groups: rings are grouped in elevation order into this many bands, so that a
        16-beam and a 128-beam sensor give grids of one shape.
    """

    sectors: int = 36
    ring_groups: int = 8

    def __post_init__(self):
        if self.sectors < 1 or self.ring_groups < 1:
            raise ValueError("sectors and ring_groups must be positive")


@dataclasses.dataclass(frozen=True)
class SourceConfig:
    """Where normal scans come from.

    Attributes:
      kind: ``sim``, ``directory`` (a folder of scan files) or ``recording`` (a bag or a pcap,
        see :mod:`jaxfault.sources`).
      path: the directory for ``directory``, the bag or capture for ``recording``.
      families: scene families the simulator cycles through.
      sensors: simulator presets (keys of :data:`jaxfault.sensors.CATALOGUE`); each scan takes one,
        drawn from its id.
      rotation_hz: spin rate without `randomize` (the preset's firing rate is kept, so 20 Hz
        halves the firings per turn).
      randomize: draw every scan's unit at random (domain randomisation): spin rate
        U(`rotation_hz_range`), mounting height U(`height_range`) m, pitch and roll
        U(-`tilt_deg`, `tilt_deg`), the ego body on or off (off below 1.2 m), range noise
        U[0.01, 0.04] m, per-beam dropout U[0, 0.05], gap runs U[0, 0.005] per firing,
        near-range loss U[0, 0.5], 0-3 weak beams, and for a third of the units a mount that
        hides the lowest 5-40 % of the field of view over 60-360 degrees of azimuth (a table,
        tripod or bracket closer than the minimum range); a quarter of the units report dual
        returns; half the scans lose their ``ring`` field, so that rings estimated from
        elevation are seen in training too. Points are in the unit's own frame, as a driver
        reports them: a tilted unit sees a tilted world.
      rotation_hz_range, height_range, tilt_deg: ranges of `randomize`.
      mounts: with `randomize`, the mounts users have beside the level roof: a tenth of the
        units upside down (under a bumper or a bracket), a tenth tilted by up to 30 degrees
        (pitch and roll, a unit aimed at the road or a corner), a tenth high on a truck
        (2.5-4 m).
      shuffle_share: with `randomize`, the share of the scans that lose their ``ring`` field
        whose points are also shuffled, so that rings recovered from geometry alone are seen
        in training (the others keep the firing order a driver gives).
      rig_share: with `randomize`, the share of the units that are rigs with a profile: each
        gets its rig's own static occlusions drawn (a second unit above or below, a mast,
        brackets, the vehicle's body in some sectors; :func:`jaxfault.sources.rig_blocks`)
        and, on some, a laser or two that the unit lacks, and its examples are measured
        against a :class:`jaxfault.rig.Rig` learnt from ANOTHER normal sweep of the same unit
        (another scene of its family), as a user's rig is; the other units go without a
        profile, as before.
      rig_sensors: the presets the rig units draw from (empty: `sensors`).
    """

    kind: str = "sim"
    path: str | None = None
    families: tuple[str, ...] = SCENE_FAMILIES
    sensors: tuple[str, ...] = ("hdl32e",)
    rotation_hz: float = 10.0
    randomize: bool = False
    rotation_hz_range: tuple[float, float] = (5.0, 20.0)
    height_range: tuple[float, float] = (0.5, 2.5)
    tilt_deg: float = 3.0
    mounts: bool = False
    shuffle_share: float = 0.0
    rig_share: float = 0.0
    rig_sensors: tuple[str, ...] = ()

    def __post_init__(self):
        if not 0.0 <= self.shuffle_share <= 1.0:
            raise ValueError(f"shuffle_share must lie in [0, 1], got {self.shuffle_share}")
        if not 0.0 <= self.rig_share <= 1.0:
            raise ValueError(f"rig_share must lie in [0, 1], got {self.rig_share}")
        if self.rig_share and not (self.kind == "sim" and self.randomize):
            raise ValueError("rig_share needs the simulator source with randomize=True")
        if self.kind not in KINDS:
            raise ValueError(f"source kind must be one of {KINDS}, got {self.kind!r}")
        if self.kind in ("directory", "recording") and not self.path:
            raise ValueError(f"a {self.kind} source needs a path")
        unknown = set(self.families) - set(SCENE_FAMILIES)
        if unknown:
            raise ValueError(f"unknown scene families {sorted(unknown)}; known: {SCENE_FAMILIES}")
        known = sensor_presets()
        unknown = (set(self.sensors) | set(self.rig_sensors)) - set(known)
        if unknown or not self.sensors:
            raise ValueError(f"unknown sensors {sorted(unknown)}; known: {known}")


@dataclasses.dataclass(frozen=True)
class DataConfig:
    """What to build.

    Attributes:
      source: where normal scans come from.
      num_scans: source scans to use (the simulator needs it; a directory uses all when None).
      n_input: points per example after sampling (paper: 12,000).
      sampling: ``distance`` (the paper's: closest points) or ``fps``.
      stride: distance sampling keeps every stride-th of the ``n_input * stride`` closest
        points (1 = the paper's; see :func:`jaxfault.preprocess.distance_sample`).
      box: range-filter box, metres; min_range: minimum range, metres.
      faults: fault parameter ranges.
      grid: shape of the firing-grid occupancy stored with every example.
      grid_min_range: points at least this far from the sensor (metres) are its returns:
        the faults act on all of them (a dirty window does not know the range filter), the
        occupancy grid counts all of them (a slot that returned is not missing because the
        model's input leaves it out: a sensor on a bench sees its table within 1 m, a tall
        building rises above the box), and the model's points are then range-filtered.
        Nearer points are no-returns (the readers put them at the origin). The floor is the
        shortest blind zone among common units (PandarXT-32: 0.05 m): a unit in an enclosure
        or on a cluttered bench returns from 0.1-0.5 m, and those firings came back.
      split: train/val/test fractions of the source scans.
      seed: fixes the split, every fault and FPS start points.
      scans_per_shard: source scans per shard file (4 examples each).
      renumber_faulted: the share of ring-less scans without a rig profile (drawn from the
        scan id) whose examples are each numbered afresh from their own points, as ``check
        --drop-ring`` numbers a user's ring-less file (dead lasers then leave no ring behind
        unless a table or the gaps show them); the others keep the rings recovered on the
        clean scan, as a stream's learnt layout keeps them. The faults act on those either way.
    """

    source: SourceConfig = SourceConfig()
    num_scans: int | None = 400
    n_input: int = 2048
    sampling: str = "distance"
    stride: int = 1
    box: tuple = DEFAULT_BOX
    min_range: float = 1.0
    faults: FaultConfig = FaultConfig()
    grid: GridConfig = GridConfig()
    grid_min_range: float = 0.05
    split: tuple[float, float, float] = (0.7, 0.15, 0.15)
    seed: int = 0
    scans_per_shard: int = 32
    renumber_faulted: float = 0.0

    def __post_init__(self):
        if self.sampling not in ("distance", "fps"):
            raise ValueError(f"sampling must be distance or fps, got {self.sampling!r}")
        if self.n_input < 1 or self.scans_per_shard < 1:
            raise ValueError("n_input and scans_per_shard must be positive")
        if not 0.0 <= self.renumber_faulted <= 1.0:
            share = self.renumber_faulted
            raise ValueError(f"renumber_faulted must be a share in [0, 1], got {share}")
        if len(self.split) != 3 or abs(sum(self.split) - 1) > 1e-6 or min(self.split) < 0:
            raise ValueError(
                f"split must be three non-negative fractions summing to 1, got {self.split}"
            )

    def to_json(self) -> dict:
        return to_json(self)


@dataclasses.dataclass(frozen=True)
class ModelConfig:
    """Architecture choices; the defaults are the paper configuration.

    Attributes:
      name: one of :data:`MODELS` (``grid``: no points, the firing-grid occupancy alone into
        the occupancy branch and an MLP head; what the grid gives by itself).
      k: neighbours of the kNN graph (paper: 16).
      support_num: support directions per deformable kernel.
      dim, num_heads, mlp_dim, num_layers: hybrid surface-conv width = Transformer width,
        heads, MLP width, encoder layers (paper: 2). 256 / 4 / 512 give 1,115,396 parameters
        (heads do not change the count; fewer heads mean less softmax work per attention).
      gcn_width, gcn_layers: hybrid graph-convolution width F and depth L (paper: 64, 4).
      token_set: ``all`` (every point attends to every point, as in the paper) or ``pooled``
        (keys/values restricted to 1 / token_stride of the points).
      query_chunk: attention queries per chunk (bounds attention memory).
      gcn3d_widths, gcn3d_pool: the 3D-GCN baseline's conv widths and pooling rate.
      sa_npoints, sa_radii, sa_nsamples: PointNet++ SSG set abstraction (radii in metres).
      next_width, next_channels, next_radii, next_blocks, next_expansion, next_head: PointNeXt
        stem width, stage widths, radii (m), inverted-residual blocks per stage, their MLP
        expansion, head widths; the defaults give 749,700 parameters (the paper lists 0.80 M).
      cnn_image, cnn_channels: CNN range-image size (rows, columns) and stage widths.
      cnn_elevation_deg: the elevations (low, high) the image rows span, degrees; the
        HDL-32E's by default, set to the sensor's field of view for another.
      dropout: head dropout of the baselines.
      point_features: hybrid only; adds a learned embedding of each point's scale-carrying
        features (range, height, log mean neighbour spacing) to the surface-conv output. The
        paper's layers see only unit offset directions, so they are blind to point density and
        extent, the very things global occlusion and channel failure change (not in the
        paper; off in its configuration).
      pool: hybrid only; ``max`` (paper), ``maxmean`` (max and mean over the points
        concatenated before the classifier) or ``sectors`` (the global max plus a max per
        azimuth sector, sorted per channel across sectors so that a rotation of the cloud
        changes nothing but the sector boundaries: the head sees the weakest sectors, where a
        blocked sector shows).
      sectors: azimuth sectors of ``pool="sectors"``.
      gcn_norm: hybrid only; a LayerNorm on every point's features after the surface conv and
        after each graph convolution, before the ReLU (not in the paper; it speeds training).
      occupancy: an occupancy branch beside the point layers (any model; ``grid``, the
        occupancy branch alone under an MLP head, always has it): two circular
        convolutions over the azimuth sectors of the firing-grid occupancy ``grid[B, G, S, 4]``
        (ring groups x channels as features), then max and mean over the sectors, concatenated
        to the pooled point features before the classifier. Circular convolution and pooling
        over all sectors make it invariant to rotating the sweep by whole sectors. The grid
        measures returns against the sensor's own firing slots, so it reads the same on any
        spin rate, beam count or mounting (not in the paper; off in its configuration).
      occupancy_groups: ring groups G of that grid (``DataConfig.grid.ring_groups``).
      occupancy_width: channels of the occupancy branch.
    """

    name: str = "hybrid"
    num_classes: int = len(CLASSES)
    k: int = 16
    support_num: int = 1
    dim: int = 256
    num_heads: int = 4
    mlp_dim: int = 512
    num_layers: int = 2
    gcn_width: int = 64
    gcn_layers: int = 4
    token_set: str = "all"
    token_stride: int = 4
    query_chunk: int = 2048
    gcn3d_widths: tuple[int, ...] = (32, 64, 128, 256, 1024)
    gcn3d_pool: int = 4
    sa_npoints: tuple[int, int] = (512, 128)
    sa_radii: tuple[float, float] = (1.0, 2.0)
    sa_nsamples: tuple[int, int] = (32, 64)
    next_width: int = 32
    next_channels: tuple[int, ...] = (64, 128, 256, 512)
    next_radii: tuple[float, ...] = (0.5, 1.0, 2.0, 4.0)
    next_blocks: tuple[int, ...] = (1, 1, 1, 0)
    next_expansion: int = 2
    next_head: tuple[int, ...] = (256,)
    cnn_image: tuple[int, int] = (32, 512)
    cnn_elevation_deg: tuple[float, float] = (-31.33, 11.33)
    cnn_channels: tuple[int, ...] = (64, 128, 256, 384)
    dropout: float = 0.4
    point_features: bool = False
    pool: str = "max"
    sectors: int = 12
    gcn_norm: bool = False
    occupancy: bool = False
    occupancy_groups: int = 8
    occupancy_width: int = 32

    def __post_init__(self):
        if self.name not in MODELS:
            raise ValueError(f"model name must be one of {MODELS}, got {self.name!r}")
        if self.name == "grid" and not self.occupancy:
            raise ValueError("the grid model is its occupancy branch: set occupancy=True")
        if self.token_set not in ("all", "pooled"):
            raise ValueError(f"token_set must be all or pooled, got {self.token_set!r}")
        if self.pool not in ("max", "maxmean", "sectors"):
            raise ValueError(f"pool must be max, maxmean or sectors, got {self.pool!r}")


@dataclasses.dataclass(frozen=True)
class AugmentConfig:
    """Online augmentation inside the jitted step (paper: rotations, translations, noise).

    Attributes:
      rotation_deg: rotation about z drawn from U[-rotation_deg, rotation_deg].
      translation: per-cloud shift, Gaussian sigma in metres (x, y, z).
      jitter: per-point Gaussian noise sigma, metres.
    """

    rotation_deg: float = 180.0
    translation: tuple[float, float, float] = (0.2, 0.2, 0.05)
    jitter: float = 0.01


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """Everything a run needs.

    Attributes:
      data: dataset to build or reuse; model: architecture.
      data_dir: dataset cache directory (default ``<workdir>/data``).
      batch_size: global batch, divisible by the device count (paper: 16).
      learning_rate: Adam step size (paper: 1e-3); epochs: passes over train (paper: 100).
      lr_schedule, warmup_epochs: ``constant`` (paper) or ``cosine`` (see
        :func:`make_optimizer`); a cosine run resumed with other ``epochs`` follows the new
        schedule from where it stands.
      max_steps: stop after this many steps (tests); None for all epochs.
      eval_batch_size: batch for validation and test.
      seed: model init, epoch order and every step key.
      build_workers: dataset build processes (default: all CPUs).
      distributed: call ``jax.distributed.initialize()`` first (multi-host).
      init: fine-tune: a run, checkpoint or shipped model folder (``pretrained/default``)
        whose weights (params and batch statistics) start this run; the optimiser state is
        fresh and the run has its own workdir. Its model config must equal this one's.
    """

    data: DataConfig = DataConfig()
    model: ModelConfig = ModelConfig()
    augment: AugmentConfig = AugmentConfig()
    data_dir: str | None = None
    batch_size: int = 16
    learning_rate: float = 1e-3
    lr_schedule: str = "constant"
    warmup_epochs: float = 0.0
    epochs: int = 100
    max_steps: int | None = None
    eval_batch_size: int = 32
    seed: int = 0
    build_workers: int | None = None
    distributed: bool = False
    init: str | None = None

    def to_json(self) -> dict:
        return to_json(self)


# Fields of a TrainConfig that may change when a run is resumed (they do not change what was
# trained so far).
RESUMABLE_FIELDS = ("epochs", "max_steps", "eval_batch_size", "build_workers", "data_dir",
                    "distributed")  # fmt: skip
