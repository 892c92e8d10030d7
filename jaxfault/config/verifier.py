"""The stepwise verifier's thresholds (:mod:`jaxfault.monitor` reads them; the defaults were
measured: benchmarks/README.md)."""

from __future__ import annotations

import dataclasses

from jaxfault import C_THRESH

__all__ = ["VerifierConfig"]


@dataclasses.dataclass(frozen=True)
class VerifierConfig:
    """Thresholds of the stepwise verifier (benchmarks/README.md: how the defaults were measured).

    Attributes:
      n_thresh: minimum points in range per sweep until the sensor's own reference is
        learnt (and never less after): an absolute floor. Sensors differ by an order of
        magnitude in returns per sweep (benchmarks/README.md: the counts of the shared real
        sweeps), so the floor is low: a sensor that has all but stopped returning.
      n_thresh_fraction: once `reference_frames` clean frames have been seen, the count
        threshold is this fraction of their median point count (but at least `n_thresh`):
        the expectation is learnt from the sensor itself, at its own rate, beam count and
        mounting. 0.25 fires when three quarters of the returns are gone, below anything the
        faults the model knows produce (at most 50 % removed by global occlusion).
      reference_frames: clean frames (no flag, no error) whose point counts form the
        reference; 0 keeps the absolute `n_thresh` for ever.
      t_thresh: acquisition duration (seconds) that sets a timer flag: 1.5 periods at 10 Hz.
      t_counter_thresh: more consecutive timer flags than this conclude an acquisition error.
      c_thresh: model confidence ``1 - p(normal)`` that sets a lidar-fault flag.
      l_counter_thresh: more consecutive lidar-fault flags than this conclude a lidar fault.
        These two come from ``benchmarks/stream.py``'s replay of normal frames and fault
        episodes through the shipped model: the pair with the fewest false alarms among those
        that miss no more episodes than any setting does (benchmarks/README.md, "Streaming
        detector": the replay).
      clear_frames: consecutive clean frames that clear a latched fault.
      stale_timeout: seconds without a frame before the level turns STALE.
      occupancy: run the occupancy stage (False: the paper's three stages only).
      occupancy_frames: clean frames whose median occupancy is the baseline (1 s at 10 Hz).
      occupancy_min_frames: clean frames needed before the stage judges at all.
      occupancy_max_age_s: a baseline whose newest frame is older than this is dropped and
        learnt again (after a gap in the stream: the scene has moved on), except while a
        fault is latched: then it stays the baseline from before the fault.
      occupancy_reliable: a cell (ring x sector) is judged only where the baseline returned
        at least this share of its slots.
      occupancy_sector_drop: share of a sector's expected returns (over the rings that see
        the ground all round) lost that flags it as blocked. Partial occlusion deletes 50 % or
        more within its radius, a passing vehicle returns itself.
      occupancy_ring_drop: share of a ring's expected returns lost that calls it dead.
      occupancy_whole_drop: share of the expected returns lost over the whole sweep, spread
        over 75 % of the sectors, that calls it thinned (global occlusion removes 30-50 %).
      name, hardware_id: the diagnostic's name and hardware id.
    """

    n_thresh: int = 1000
    n_thresh_fraction: float = 0.25
    reference_frames: int = 10
    t_thresh: float = 0.15
    t_counter_thresh: int = 2
    c_thresh: float = C_THRESH
    l_counter_thresh: int = 3
    clear_frames: int = 10
    stale_timeout: float = 0.5
    occupancy: bool = True
    occupancy_frames: int = 10
    occupancy_min_frames: int = 5
    occupancy_max_age_s: float = 2.0
    occupancy_reliable: float = 0.75
    occupancy_sector_drop: float = 0.4
    occupancy_ring_drop: float = 0.9
    occupancy_whole_drop: float = 0.2
    name: str = "jaxfault: lidar fault detector"
    hardware_id: str = "lidar"

    def __post_init__(self):
        if not 0.0 <= self.n_thresh_fraction < 1.0:
            raise ValueError(f"n_thresh_fraction must lie in [0, 1), got {self.n_thresh_fraction}")
        names = ("n_thresh", "reference_frames", "t_counter_thresh", "l_counter_thresh")
        for name in (*names, "clear_frames", "occupancy_frames", "occupancy_min_frames"):
            if getattr(self, name) < 0 or getattr(self, name) != int(getattr(self, name)):
                raise ValueError(
                    f"{name} must be a non-negative integer, got {getattr(self, name)}"
                )
        if not 0.0 <= self.c_thresh <= 1.0:
            raise ValueError(f"c_thresh must lie in [0, 1], got {self.c_thresh}")
        if self.t_thresh <= 0 or self.stale_timeout <= 0 or self.occupancy_max_age_s <= 0:
            raise ValueError("t_thresh, stale_timeout and occupancy_max_age_s must be positive")
        if not 1 <= self.occupancy_min_frames <= max(self.occupancy_frames, 1):
            raise ValueError("occupancy_min_frames must lie in [1, occupancy_frames]")
        for name in ("occupancy_reliable", "occupancy_sector_drop", "occupancy_ring_drop",
                     "occupancy_whole_drop"):  # fmt: skip
            if not 0.0 < getattr(self, name) <= 1.0:
                raise ValueError(f"{name} must lie in (0, 1], got {getattr(self, name)}")
