"""The verifier's stages: each an ``(init, update)`` pair over its own small frozen state.

As optax's ``GradientTransformation`` pairs ``init`` and ``update``, a :class:`Stage` pairs
``init(config) -> state`` and ``update(state, frame, config) -> (state, StageResult)``. The
verifier (:mod:`jaxfault.monitor.core`) runs :data:`STAGES` in order on every frame and turns their
results into conclusions in one function; a new stage is a new pair here and an entry in that
list. ``frame`` is a :class:`StageInput`: the frame's observation, the results of the stages
before this one, and whether a fault was latched before this frame. A stage learns (its
reference point count, its occupancy baseline) only from frames that nothing before it
flagged, that it does not flag itself, that are well formed and that come while no fault is
latched.

Stages, in order:

* ``point_count``: too few points for this sensor (lidar-fault counter);
* ``acquisition_time``: a slow or malformed frame (timer counter);
* ``model_confidence``: the classifier's ``1 - p(normal)`` (lidar-fault counter; skipped when
  the point count failed);
* ``occupancy`` (beyond the paper, last so that it learns only from frames every other stage
  passed): the firing slots that came back, per ring and azimuth sector, against a rolling
  median of the sensor's own recent clean frames (lidar-fault counter; names where the
  returns went: dead rings, blocked azimuth ranges, or the whole sweep thinning).

Everything is host NumPy, pure and jit-free: the same state and frame give the same result.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping
from typing import Any, NamedTuple

import numpy as np

from jaxfault import CLASSES, c_model, flags_fault
from jaxfault.occupancy import analyse_occupancy

__all__ = [
    "FAULT_CLASSES",
    "STAGES",
    "OccupancyState",
    "Stage",
    "StageInput",
    "StageResult",
    "is_finite",
]

FAULT_CLASSES = CLASSES[1:]


@dataclasses.dataclass(frozen=True)
class StageResult:
    """What one stage says of one frame.

    Attributes:
      flag: True (suspect), False (passes) or None (did not run or cannot judge).
      value, threshold: the measured value and what it was compared with.
      detail: stage-specific figures (JSON-ready), shown in the verdict.
      counter: which counter a flag feeds: ``lidar`` or ``timer``.
      votes: per fault class (:data:`FAULT_CLASSES` order) the weight this frame gives it.
      location: where the fault is (see :func:`analyse_occupancy`), None when unknown.
      error: a problem with the stage's input (bad model output), None when fine.
    """

    flag: bool | None
    value: Any = None
    threshold: Any = None
    detail: Mapping | None = None
    counter: str = "lidar"
    votes: tuple[float, ...] | None = None
    location: Mapping | None = None
    error: str | None = None

    def to_dict(self) -> dict:
        out = {"flag": self.flag, "value": self.value, "threshold": self.threshold}
        if self.detail:
            out["detail"] = dict(self.detail)
        return out


@dataclasses.dataclass(frozen=True)
class StageInput:
    """A stage's view of one frame: the observation (a
    :class:`jaxfault.monitor.core.FrameObservation`), the results of the earlier stages, whether
    a fault was latched before the frame, and the frame's own error (bad timestamp, truncated
    packets), None when well formed."""

    obs: Any
    earlier: Mapping[str, StageResult]
    latched: bool
    error: str | None

    @property
    def learnable(self) -> bool:
        """Nothing so far speaks against learning from this frame."""
        return (
            self.error is None
            and not self.latched
            and not any(r.flag for r in self.earlier.values())
        )


class Stage(NamedTuple):
    """A verifier stage: a name, ``init(config) -> state`` and
    ``update(state, frame: StageInput, config) -> (state, StageResult)``."""

    name: str
    init: Callable[[Any], Any]
    update: Callable[[Any, StageInput, Any], tuple[Any, StageResult]]


# --- 1. point count --------------------------------------------------------------------------


def _count_init(config) -> tuple[int, ...]:
    del config
    return ()  # point counts of the first clean frames


def count_threshold(reference: tuple[int, ...], config) -> int:
    """`n_thresh` until `reference_frames` clean frames are known, then
    ``max(n_thresh, n_thresh_fraction * their median)``."""
    if config.reference_frames == 0 or len(reference) < config.reference_frames:
        return config.n_thresh
    return max(config.n_thresh, int(config.n_thresh_fraction * float(np.median(reference))))


def _count_update(reference, frame: StageInput, config):
    n_thresh = count_threshold(reference, config)
    n = int(frame.obs.n_points)
    flag = n < n_thresh
    if not flag and frame.learnable and len(reference) < config.reference_frames:
        reference = (*reference, n)
    return reference, StageResult(flag, n, n_thresh)


# --- 2. acquisition time ---------------------------------------------------------------------


def _stateless_init(config):
    del config
    return ()


def _timer_update(state, frame: StageInput, config):
    """A malformed frame counts as a timer flag; an unknown duration neither sets nor clears
    it (flag None)."""
    duration = frame.obs.duration
    duration = duration if duration is not None and is_finite(duration) else None
    if frame.error is not None:
        flag = True
    elif duration is None:
        flag = None
    else:
        flag = duration >= config.t_thresh
    return state, StageResult(flag, duration, config.t_thresh, counter="timer")


# --- 3. occupancy ----------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class OccupancyState:
    """The occupancy stage's memory: the last accepted frames' occupancy per ring and sector
    (float32 (R, S) each, read-only), their timestamps, and the sensor's firings per turn and
    ring count learnt from the first of them."""

    history: tuple[np.ndarray, ...] = ()
    times: tuple[float, ...] = ()
    firings: int = 0
    n_rings: int = 0


def _occupancy_init(config) -> OccupancyState:
    del config
    return OccupancyState()


def _ring_counts(cells, n_rings: int) -> np.ndarray | None:
    """(n_rings, S) returns per ring and sector; a frame whose highest rings gave nothing
    (so that its ring count is lower) gets zero rows for them. None when it has more rings."""
    counts = np.asarray(cells.counts, np.float64)
    if counts.shape[0] > n_rings:
        return None
    if counts.shape[0] < n_rings:
        counts = np.concatenate([counts, np.zeros((n_rings - counts.shape[0], counts.shape[1]))])
    return counts


def _occupancy_update(state: OccupancyState, frame: StageInput, config):
    cells = frame.obs.cells
    if not config.occupancy or cells is None:
        return state, StageResult(None, None, config.occupancy_sector_drop)
    now = frame.obs.timestamp if is_finite(frame.obs.timestamp) else None
    firings = state.firings or int(cells.firings)
    n_rings = state.n_rings or int(cells.n_rings)
    counts = _ring_counts(cells, n_rings) if n_rings else None
    if counts is None or firings == 0 or (cells.firings and abs(cells.firings / firings - 1) > 0.1):
        # A different sensor, rate or ring count: start again from this frame.
        state, firings = OccupancyState(), int(cells.firings)
        n_rings, counts = int(cells.n_rings), np.asarray(cells.counts, np.float64)
        if firings == 0:
            return state, StageResult(None, None, config.occupancy_sector_drop)
    occupancy = np.minimum(counts / (firings / counts.shape[1]), 1.0).astype(np.float32)
    history, times = state.history, state.times
    old = history and now is not None and now - times[-1] > config.occupancy_max_age_s
    if old and not frame.latched:
        # Too old to compare with: relearn it. While a fault is latched the baseline stays as
        # it was before the fault, so that a fault only this stage sees stays latched.
        history, times = (), ()
    result = StageResult(None, None, config.occupancy_sector_drop)
    flag = None
    if len(history) >= config.occupancy_min_frames:
        baseline = np.median(np.stack(history), axis=0)
        found = analyse_occupancy(occupancy, baseline, config, history[-1])
        flag = found["flag"]
        votes = None
        if flag:
            votes = tuple(float(c == found["fault_class"]) for c in FAULT_CLASSES)
        detail = {k: found[k] for k in ("dead_rings", "azimuth_deg", "whole_sweep")}
        result = StageResult(
            flag, round(found["lost"], 4), config.occupancy_sector_drop, detail,
            votes=votes, location=found["location"] if flag else None,
        )  # fmt: skip
    if not flag and frame.learnable:
        occupancy.flags.writeable = False
        history = (*history, occupancy)[-config.occupancy_frames :]
        times = (*times, now if now is not None else (times[-1] if times else 0.0))
        times = times[-config.occupancy_frames :]
    return OccupancyState(history, times, firings, n_rings), result


# --- 4. model confidence ---------------------------------------------------------------------


def _model_update(state, frame: StageInput, config):
    """Skipped when the point count failed; a malformed probability vector is an error."""
    count = frame.earlier.get("point_count")
    probabilities = None if count is not None and count.flag else frame.obs.probabilities
    if probabilities is None:
        return state, StageResult(None, None, config.c_thresh)
    p = np.asarray(probabilities, dtype=np.float64)
    if p.shape != (len(CLASSES),):
        error = f"model probabilities have shape {p.shape}, expected ({len(CLASSES)},)"
        return state, StageResult(None, None, config.c_thresh, error=error)
    if not np.all(np.isfinite(p)):
        error = "model probabilities are not finite"
        return state, StageResult(None, None, config.c_thresh, error=error)
    flag = flags_fault(p, config.c_thresh)
    return state, StageResult(flag, c_model(p), config.c_thresh, votes=tuple(map(float, p[1:])))


def is_finite(x) -> bool:
    """Whether `x` is a finite number (False for None or anything that is not a number)."""
    try:
        return bool(np.isfinite(float(x)))
    except (TypeError, ValueError, OverflowError):
        return False


STAGES: tuple[Stage, ...] = (
    Stage("point_count", _count_init, _count_update),
    Stage("acquisition_time", _stateless_init, _timer_update),
    Stage("model_confidence", _stateless_init, _model_update),
    Stage("occupancy", _occupancy_init, _occupancy_update),
)
