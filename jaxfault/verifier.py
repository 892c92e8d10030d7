"""The stepwise verifier: point count -> acquisition timer -> model confidence, per frame.

The core is pure: :func:`init` gives a small immutable :class:`VerifierState`, and
:func:`update` ``(state, FrameObservation) -> (state, Verdict)`` applies the paper's stages in
its order. :func:`tick` reports STALE when frames stop arriving. :class:`Verifier` wraps the
core for a stream: it preprocesses a sweep, calls the predictor (only when the count check
passes) and delivers concluded faults to callbacks.

Stages and counters (``c`` is a :class:`VerifierConfig`):

1. Point count. ``n_points < count_threshold(state, c)`` (an empty sweep included) fails the
   frame: a fault is suspected, the model is not run on so sparse a cloud, and the frame counts
   as a lidar-fault flag. Otherwise the frame goes on. The threshold is relative to the
   sensor: ``c.n_thresh_fraction`` of the median point count of its first
   ``c.reference_frames`` clean frames (an absolute floor ``c.n_thresh`` before and after).
2. Acquisition time. ``duration >= c.t_thresh`` sets a timer flag; a malformed frame (bad
   fields, truncated packets) also sets it, since its data did not arrive whole. More than
   ``c.t_counter_thresh`` consecutive timer flags conclude a data acquisition error. A frame
   without a known duration neither sets nor clears the flag.
3. Model confidence. ``c_model = 1 - p(normal)``; ``c_model >= c.c_thresh`` sets a lidar-fault
   flag. More than ``c.l_counter_thresh`` consecutive flags (stage 1 or 3) conclude a lidar
   fault, named by the most likely fault class over the flagged run.

A frame without a flag resets the counter it would have raised. A concluded fault stays latched
(level ERROR) until ``c.clear_frames`` consecutive frames pass every stage; then it clears and
the ``on_clear`` callback runs. Levels follow ``diagnostic_msgs/DiagnosticStatus``: OK (no
flag), WARN (a flag, nothing concluded), ERROR (a fault latched), STALE (no frame yet, or none
within ``c.stale_timeout`` seconds).
"""

from __future__ import annotations

import dataclasses
import enum
import json
import math
from collections.abc import Callable

import numpy as np

from jaxfault import CLASSES
from jaxfault.config import DataConfig
from jaxfault.predict import check_sweep, prepare

__all__ = [
    "ConcludedFault",
    "FrameObservation",
    "Level",
    "Verdict",
    "Verifier",
    "VerifierConfig",
    "VerifierState",
    "count_threshold",
    "init",
    "tick",
    "update",
]

FAULT_CLASSES = CLASSES[1:]


class Level(enum.IntEnum):
    """``diagnostic_msgs/DiagnosticStatus`` levels."""

    OK = 0
    WARN = 1
    ERROR = 2
    STALE = 3


@dataclasses.dataclass(frozen=True)
class VerifierConfig:
    """Thresholds of the stepwise verifier (README: how the defaults were measured).

    Attributes:
      n_thresh: minimum points in range per sweep until the sensor's own reference is
        learnt (and never less after): an absolute floor. Sensors differ by an order of
        magnitude (a VLP-16 at 20 Hz gives about 14,000 returns, an OS1-128 over 100,000),
        so the floor is low: 1,000 points is a sensor that has all but stopped returning.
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
        These two come from ``benchmarks/stream.py``'s replay of 10,000 normal frames and 48
        fault episodes through the shipped model: the pair with the fewest false alarms (2)
        among those that miss no more episodes than any setting does (1), concluding in a
        median of 4 frames (README).
      clear_frames: consecutive clean frames that clear a latched fault.
      stale_timeout: seconds without a frame before the level turns STALE.
      name, hardware_id: the diagnostic's name and hardware id.
    """

    n_thresh: int = 1000
    n_thresh_fraction: float = 0.25
    reference_frames: int = 10
    t_thresh: float = 0.15
    t_counter_thresh: int = 2
    c_thresh: float = 0.9
    l_counter_thresh: int = 3
    clear_frames: int = 10
    stale_timeout: float = 0.5
    name: str = "jaxfault: lidar fault detector"
    hardware_id: str = "lidar"

    def __post_init__(self):
        if not 0.0 <= self.n_thresh_fraction < 1.0:
            raise ValueError(f"n_thresh_fraction must lie in [0, 1), got {self.n_thresh_fraction}")
        names = ("n_thresh", "reference_frames", "t_counter_thresh", "l_counter_thresh")
        for name in (*names, "clear_frames"):
            if getattr(self, name) < 0 or getattr(self, name) != int(getattr(self, name)):
                raise ValueError(
                    f"{name} must be a non-negative integer, got {getattr(self, name)}"
                )
        if not 0.0 <= self.c_thresh <= 1.0:
            raise ValueError(f"c_thresh must lie in [0, 1], got {self.c_thresh}")
        if self.t_thresh <= 0 or self.stale_timeout <= 0:
            raise ValueError("t_thresh and stale_timeout must be positive")


@dataclasses.dataclass(frozen=True)
class FrameObservation:
    """What the verifier sees of one frame.

    Attributes:
      timestamp: acquisition time, seconds.
      n_points: points in range (after the range filter).
      duration: acquisition duration of the sweep in seconds, None when unknown.
      probabilities: model class probabilities in :data:`jaxfault.CLASSES` order, None when the
        model was not run.
      error: why the frame is malformed, None for a well-formed frame.
    """

    timestamp: float
    n_points: int
    duration: float | None = None
    probabilities: tuple[float, ...] | None = None
    error: str | None = None


@dataclasses.dataclass(frozen=True)
class ConcludedFault:
    """A concluded fault: ``kind`` is ``lidar_fault`` or ``acquisition_error``; ``fault_class``
    names the most likely fault class (lidar faults) or None; frame and time of conclusion."""

    kind: str
    fault_class: str | None
    frame: int
    timestamp: float | None
    message: str

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


@dataclasses.dataclass(frozen=True)
class VerifierState:
    """The verifier's whole memory between frames."""

    frame: int = -1
    last_timestamp: float | None = None
    timer_counter: int = 0
    lidar_counter: int = 0
    clean_counter: int = 0
    class_votes: tuple[float, ...] = (0.0,) * len(FAULT_CLASSES)
    latched: tuple[ConcludedFault, ...] = ()
    reference: tuple[int, ...] = ()  # point counts of the first clean frames


def count_threshold(state: VerifierState, config: VerifierConfig = VerifierConfig()) -> int:
    """The point-count threshold for the next frame: `n_thresh` until `reference_frames`
    clean frames are known, then ``max(n_thresh, n_thresh_fraction * their median)``."""
    if config.reference_frames == 0 or len(state.reference) < config.reference_frames:
        return config.n_thresh
    learnt = int(config.n_thresh_fraction * float(np.median(state.reference)))
    return max(config.n_thresh, learnt)


@dataclasses.dataclass(frozen=True)
class Verdict:
    """The verifier's answer for one frame (or for a STALE tick).

    ``stages`` maps ``point_count``, ``acquisition_time`` and ``model_confidence`` to a dict
    with ``flag`` (True, False, or None when the stage did not run), the value and the
    threshold. ``new_faults`` are the faults concluded at this frame, ``faults`` all latched.
    """

    frame: int
    timestamp: float | None
    level: Level
    message: str
    n_points: int | None
    stages: dict
    probabilities: dict | None
    counters: dict
    faults: tuple[ConcludedFault, ...]
    new_faults: tuple[ConcludedFault, ...] = ()
    cleared: tuple[ConcludedFault, ...] = ()
    error: str | None = None

    def to_dict(self) -> dict:
        return {
            "frame": self.frame,
            "timestamp": self.timestamp,
            "level": self.level.name,
            "message": self.message,
            "n_points": self.n_points,
            "stages": self.stages,
            "probabilities": self.probabilities,
            "counters": self.counters,
            "error": self.error,
            "fault": self.faults[0].to_dict() if self.faults else None,
            "new_faults": [f.to_dict() for f in self.new_faults],
            "cleared": [f.to_dict() for f in self.cleared],
        }

    def to_diagnostic(self, config: VerifierConfig = VerifierConfig()) -> dict:
        """The verdict as a ``diagnostic_msgs/DiagnosticStatus`` (values are strings)."""
        values = {"frame": self.frame, "timestamp": self.timestamp, "n_points": self.n_points}
        for stage, result in self.stages.items():
            values[f"{stage}.flag"] = result["flag"]
            values[f"{stage}.value"] = result["value"]
        values.update({f"p.{k}": v for k, v in (self.probabilities or {}).items()})
        values.update({f"counter.{k}": v for k, v in self.counters.items()})
        if self.faults:
            values["fault.kind"] = self.faults[0].kind
            values["fault.class"] = self.faults[0].fault_class
        if self.error:
            values["error"] = self.error
        return {
            "level": int(self.level),
            "name": config.name,
            "message": self.message,
            "hardware_id": config.hardware_id,
            "values": [{"key": k, "value": _str(v)} for k, v in values.items()],
        }


def _str(value) -> str:
    if isinstance(value, float):
        return f"{value:.6g}"
    return "" if value is None else str(value)


def init(config: VerifierConfig = VerifierConfig()) -> VerifierState:
    """The state before the first frame (its level is STALE)."""
    del config  # the state does not depend on it; kept for the (init, update) pairing
    return VerifierState()


def _counters(state: VerifierState) -> dict:
    return {
        "timer": state.timer_counter,
        "lidar": state.lidar_counter,
        "clean": state.clean_counter,
    }


def _checked_probabilities(probabilities) -> tuple[np.ndarray | None, str | None]:
    if probabilities is None:
        return None, None
    p = np.asarray(probabilities, dtype=np.float64)
    if p.shape != (len(CLASSES),):
        return None, f"model probabilities have shape {p.shape}, expected ({len(CLASSES)},)"
    if not np.all(np.isfinite(p)):
        return None, "model probabilities are not finite"
    return p, None


def _frame_checks(state: VerifierState, obs: FrameObservation, config: VerifierConfig):
    """``(timestamp or None, error or None, notes)``: a frame's own validity."""
    notes = []
    error = obs.error
    timestamp = obs.timestamp if _finite(obs.timestamp) else None
    if timestamp is None:
        error = error or f"frame timestamp is not a finite number ({obs.timestamp!r})"
    if (
        state.last_timestamp is not None
        and timestamp is not None
        and timestamp - state.last_timestamp > config.stale_timeout
    ):
        notes.append(f"{timestamp - state.last_timestamp:.3f} s since the previous frame")
    return timestamp, error, notes


def _count_stage(state, obs, config) -> dict:
    """Stage 1: point count, against the sensor's own reference once it is learnt."""
    n_thresh = count_threshold(state, config)
    return {"flag": obs.n_points < n_thresh, "value": obs.n_points, "threshold": n_thresh}


def _timer_stage(state, obs, config, error) -> tuple[dict, int]:
    """Stage 2: acquisition time (a malformed frame counts as a timer flag; an unknown
    duration neither sets nor clears it). Returns the stage and the new timer counter."""
    duration = obs.duration if obs.duration is not None and _finite(obs.duration) else None
    if error is not None:
        flag = True
    elif duration is None:
        flag = None
    else:
        flag = duration >= config.t_thresh
    counter = state.timer_counter if flag is None else (state.timer_counter + 1 if flag else 0)
    return {"flag": flag, "value": duration, "threshold": config.t_thresh}, counter


def _model_stage(obs, config, count_flag) -> tuple[dict, np.ndarray | None, str | None]:
    """Stage 3: model confidence (skipped when the count check failed). Returns the stage,
    the checked probabilities and an error about them."""
    p, p_error = _checked_probabilities(None if count_flag else obs.probabilities)
    if p is None:
        c_model, flag = None, None
    else:
        c_model = float(1.0 - p[0])
        flag = c_model >= config.c_thresh
    return {"flag": flag, "value": c_model, "threshold": config.c_thresh}, p, p_error


def _lidar_counter(state, lidar_flag: bool, p) -> tuple[int, np.ndarray]:
    """The consecutive lidar-fault flags and the class votes summed over them."""
    if not lidar_flag:
        return 0, np.zeros(len(FAULT_CLASSES))
    votes = np.asarray(state.class_votes) if state.lidar_counter else np.zeros(len(FAULT_CLASSES))
    if p is not None:
        votes = votes + p[1:]
    return state.lidar_counter + 1, votes


def _conclusions(latched, timer_counter, lidar_counter, votes, frame, ts, config, error):
    """Faults concluded at this frame (each kind once while latched)."""
    kinds = {f.kind for f in latched}
    new = []
    if timer_counter > config.t_counter_thresh and "acquisition_error" not in kinds:
        why = error or f"acquisition took >= {config.t_thresh} s"
        message = f"data acquisition error: {timer_counter} consecutive timer flags ({why})"
        new.append(ConcludedFault("acquisition_error", None, frame, ts, message))
    if lidar_counter > config.l_counter_thresh and "lidar_fault" not in kinds:
        fault_class = FAULT_CLASSES[int(np.argmax(votes))] if np.any(votes > 0) else None
        named = fault_class or "too few points"
        message = f"lidar fault ({named}): {lidar_counter} consecutive flagged frames"
        new.append(ConcludedFault("lidar_fault", fault_class, frame, ts, message))
    return new


def _level(latched, clean, cleared, clean_counter, stages, error) -> tuple[Level, str]:
    if latched:
        message = latched[0].message
        if len(latched) > 1:
            message += "; " + "; ".join(f.message for f in latched[1:])
        return Level.ERROR, message
    if not clean:
        return Level.WARN, _warn_message(stages, error)
    if cleared:
        return Level.OK, f"ok: cleared after {clean_counter} clean frames"
    return Level.OK, "ok"


def update(
    state: VerifierState, obs: FrameObservation, config: VerifierConfig = VerifierConfig()
) -> tuple[VerifierState, Verdict]:
    """Applies the three stages to one frame; returns the new state and the frame's verdict.

    Phases: the frame's own checks, the three stages, the lidar-fault counter, conclusions,
    latching and clearing, the reference of clean point counts, the level and message.
    """
    frame = state.frame + 1
    timestamp, error, notes = _frame_checks(state, obs, config)
    count = _count_stage(state, obs, config)
    timer, timer_counter = _timer_stage(state, obs, config, error)
    model, p, p_error = _model_stage(obs, config, count["flag"])
    error = error or p_error
    stages = {"point_count": count, "acquisition_time": timer, "model_confidence": model}
    lidar_flag = bool(count["flag"] or model["flag"])
    lidar_counter, votes = _lidar_counter(state, lidar_flag, p)

    latched = list(state.latched)
    new = _conclusions(
        latched, timer_counter, lidar_counter, votes, frame, timestamp, config, error
    )
    latched += new
    clean = not (lidar_flag or timer["flag"] or error)
    clean_counter = state.clean_counter + 1 if clean else 0
    cleared = ()
    if latched and clean_counter >= config.clear_frames:
        cleared, latched = tuple(latched), []
    reference = state.reference
    if clean and not latched and len(reference) < config.reference_frames:
        reference = (*reference, int(obs.n_points))

    new_state = VerifierState(
        frame=frame,
        last_timestamp=timestamp if timestamp is not None else state.last_timestamp,
        timer_counter=timer_counter,
        lidar_counter=lidar_counter,
        clean_counter=clean_counter,
        class_votes=tuple(float(v) for v in votes),
        latched=tuple(latched),
        reference=reference,
    )
    level, message = _level(latched, clean, cleared, clean_counter, stages, error)
    if notes:
        message += f" ({'; '.join(notes)})"
    probabilities = None if p is None else dict(zip(CLASSES, map(float, p), strict=True))
    return new_state, Verdict(
        frame=frame,
        timestamp=timestamp,
        level=level,
        message=message,
        n_points=int(obs.n_points),
        stages=stages,
        probabilities=probabilities,
        counters=_counters(new_state),
        faults=new_state.latched,
        new_faults=tuple(new),
        cleared=cleared,
        error=error,
    )


def _warn_message(stages: dict, error: str | None) -> str:
    parts = [f"malformed frame: {error}"] if error else []
    if stages["point_count"]["flag"]:
        parts.append(
            f"too few points ({stages['point_count']['value']} < "
            f"{stages['point_count']['threshold']})"
        )
    if stages["acquisition_time"]["flag"] and stages["acquisition_time"]["value"] is not None:
        parts.append(f"slow acquisition ({stages['acquisition_time']['value']:.3f} s)")
    if stages["model_confidence"]["flag"]:
        parts.append(f"model confidence {stages['model_confidence']['value']:.3f}")
    return "suspected fault: " + "; ".join(parts)


def tick(
    state: VerifierState, now: float, config: VerifierConfig = VerifierConfig()
) -> Verdict | None:
    """A STALE verdict when no frame has arrived yet or none within ``stale_timeout`` of `now`;
    None while frames are arriving."""
    if state.last_timestamp is not None and now - state.last_timestamp <= config.stale_timeout:
        return None
    message = (
        "no frame received yet"
        if state.last_timestamp is None
        else f"no frame for {now - state.last_timestamp:.3f} s"
    )
    return Verdict(
        frame=state.frame,
        timestamp=now,
        level=Level.STALE,
        message=message,
        n_points=None,
        stages={},
        probabilities=None,
        counters=_counters(state),
        faults=state.latched,
    )


def _finite(x) -> bool:
    try:
        return math.isfinite(float(x))
    except (TypeError, ValueError):
        return False


FaultCallback = Callable[[ConcludedFault, Verdict], None]


class Verifier:
    """The stepwise verifier for a stream of sweeps.

    Args:
      predictor: a :class:`jaxfault.predict.Predictor` (or anything with ``preprocess`` and
        ``predict``); None runs stages 1 and 2 only.
      config: thresholds.
      on_fault: called as ``on_fault(fault, verdict)`` once per concluded fault.
      on_clear: called as ``on_clear(fault, verdict)`` when a latched fault clears.
    """

    def __init__(
        self,
        predictor=None,
        config: VerifierConfig = VerifierConfig(),
        *,
        on_fault: FaultCallback | None = None,
        on_clear: FaultCallback | None = None,
    ):
        self.predictor = predictor
        self.config = config
        self.on_fault = on_fault
        self.on_clear = on_clear
        self.state = init(config)

    @property
    def level(self) -> Level:
        if self.state.frame < 0:
            return Level.STALE
        return Level.ERROR if self.state.latched else Level.OK

    def observe(
        self,
        xyz: np.ndarray | None,
        timestamp: float,
        *,
        duration: float | None = None,
        error: str | None = None,
        ring: np.ndarray | None = None,
    ) -> Verdict:
        """Runs one sweep (``xyz`` (N, 3), or None for a frame that could not be read; `ring`
        (N,) the per-point laser ring where the source has one, else rings are estimated from
        elevation). A sweep that comes with an `error` (say, a few truncated packets) is still
        counted and classified; the error marks the frame."""
        n_points, probabilities = 0, None
        if xyz is not None:
            try:
                n_points, probabilities = self._model(xyz, ring)
            except ValueError as exc:
                error = error or str(exc)
        obs = FrameObservation(timestamp, n_points, duration, probabilities, error)
        return self.push(obs)

    def push(self, obs: FrameObservation) -> Verdict:
        """Feeds a ready observation through the core and the callbacks."""
        self.state, verdict = update(self.state, obs, self.config)
        for fault in verdict.new_faults:
            if self.on_fault is not None:
                self.on_fault(fault, verdict)
        for fault in verdict.cleared:
            if self.on_clear is not None:
                self.on_clear(fault, verdict)
        return verdict

    def tick(self, now: float) -> Verdict | None:
        return tick(self.state, now, self.config)

    def warmup(self) -> None:
        """Compiles the model for its input shape, so the first frame's latency does not
        include compilation (a no-op without a model)."""
        if self.predictor is None or not hasattr(self.predictor, "config"):
            return
        data = self.predictor.config.data
        n = data.n_input
        inputs = (np.zeros((1, n, 3), np.float32), np.zeros((1, n), bool))
        if getattr(self.predictor, "uses_grid", False):
            inputs += (np.zeros((1, data.grid.ring_groups, data.grid.sectors, 4), np.float32),)
        self.predictor.predict(*inputs)

    def _model(self, xyz, ring=None):
        xyz = check_sweep(xyz)
        if self.predictor is None:
            return prepare(xyz, DataConfig())[2], None
        points, valid, n_points = self.predictor.prepare(xyz)
        if n_points < count_threshold(self.state, self.config):
            return n_points, None
        inputs = (points[None], valid[None])
        if getattr(self.predictor, "uses_grid", False):
            inputs += (self.predictor.grid(xyz, ring)[None],)
        probs = np.asarray(self.predictor.predict(*inputs)[0])
        return n_points, tuple(float(v) for v in probs)


def dumps(verdict: Verdict, **extra) -> str:
    """One JSON line for a verdict (NaN becomes null)."""
    return json.dumps({**verdict.to_dict(), **extra}, default=_json_default, allow_nan=False)


def _json_default(value):
    if isinstance(value, (np.floating, np.integer, np.bool_)):
        return value.item()
    raise TypeError(f"not JSON serializable: {type(value).__name__}")
