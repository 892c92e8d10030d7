"""The stepwise verifier's core: point count -> acquisition timer -> model confidence -> occupancy.

The core is pure: :func:`init` gives a small immutable :class:`VerifierState`, and
:func:`update` ``(state, FrameObservation) -> (state, Verdict)`` runs the stages of
:data:`jaxfault.monitor.stages.STAGES` in order (each an ``(init, update)`` pair over its own
state), then :func:`conclude` turns their results into counters, conclusions, latching and
clearing. :func:`tick` reports STALE when frames stop arriving.
:class:`jaxfault.monitor.Verifier` wraps the core for a stream.

Stages and counters (``c`` is a :class:`VerifierConfig`):

1. Point count. ``n_points < stages.count_threshold(state.reference, c)`` (an empty sweep
   included) fails the frame: a fault is suspected, the model is not run on so sparse a cloud,
   and the frame counts as a lidar-fault flag. The threshold is relative to the sensor:
   ``c.n_thresh_fraction`` of the median point count of its first ``c.reference_frames`` clean
   frames (an absolute floor ``c.n_thresh`` before and after).

2. Acquisition time. ``duration >= c.t_thresh`` sets a timer flag; a malformed frame (bad
   fields, truncated packets) also sets it, since its data did not arrive whole. More than
   ``c.t_counter_thresh`` consecutive timer flags conclude a data acquisition error. A frame
   without a known duration neither sets nor clears the flag.
3. Model confidence. ``c_model = 1 - p(normal)``; ``c_model >= c.c_thresh`` sets a lidar-fault
   flag.
4. Occupancy (beyond the paper; ``c.occupancy``). The share of the sensor's firing slots that
   came back, per ring and 10-degree sector, against the median of its last
   ``c.occupancy_frames`` clean frames: dead rings, blocked sectors or the whole sweep thinning
   set a lidar-fault flag and say where (:func:`jaxfault.occupancy.analyse_occupancy`). It judges
   nothing until ``c.occupancy_min_frames`` clean frames are known, so a fault present from the
   first frame is left to stages 1 and 3, which need no history.

More than ``c.l_counter_thresh`` consecutive lidar-fault flags (stage 1, 3 or 4) conclude a
lidar fault, named by the class with most votes over the flagged run and located by stage 4.

A frame without a flag resets the counter it would have raised. A concluded fault stays latched
(level ERROR) until ``c.clear_frames`` consecutive frames pass every stage; then it clears and
the ``on_clear`` callback runs. Levels follow ``diagnostic_msgs/DiagnosticStatus``: OK (no
flag), WARN (a flag, nothing concluded), ERROR (a fault latched), STALE (no frame yet, or none
within ``c.stale_timeout`` seconds).
"""

from __future__ import annotations

import dataclasses
import enum

import numpy as np

from jaxfault import CLASSES
from jaxfault.config import VerifierConfig
from jaxfault.monitor import stages

__all__ = [
    "ConcludedFault",
    "FrameObservation",
    "Level",
    "Verdict",
    "VerifierConfig",
    "VerifierState",
    "conclude",
    "describe_location",
    "init",
    "run_stages",
    "tick",
    "update",
]


class Level(enum.IntEnum):
    """``diagnostic_msgs/DiagnosticStatus`` levels."""

    OK = 0
    WARN = 1
    ERROR = 2
    STALE = 3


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
      cells: the sweep's returns per ring and sector (:class:`jaxfault.grid.RingCells`) for
        the occupancy stage, None when not measured (the stage then does not judge).
    """

    timestamp: float
    n_points: int
    duration: float | None = None
    probabilities: tuple[float, ...] | None = None
    error: str | None = None
    cells: object | None = None


@dataclasses.dataclass(frozen=True)
class ConcludedFault:
    """A concluded fault: ``kind`` is ``lidar_fault`` or ``acquisition_error``; ``fault_class``
    names the most likely fault class (lidar faults) or None; frame and time of conclusion;
    ``location`` where the returns went missing, from the occupancy stage (None when it found
    nothing): ``{"kind": "rings" | "sectors" | "whole_sweep", "rings": [...],
    "azimuth_deg": [[start, end], ...]}``."""

    kind: str
    fault_class: str | None
    frame: int
    timestamp: float | None
    message: str
    location: dict | None = None

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


@dataclasses.dataclass(frozen=True)
class VerifierState:
    """The verifier's whole memory between frames: the counters, the class votes and the
    location of the current run of lidar-fault flags, the latched faults, and each stage's own
    state (``stages``: ``(name, state)`` pairs in :data:`jaxfault.stages.STAGES` order)."""

    frame: int = -1
    last_timestamp: float | None = None
    timer_counter: int = 0
    lidar_counter: int = 0
    clean_counter: int = 0
    class_votes: tuple[float, ...] = (0.0,) * len(stages.FAULT_CLASSES)
    location: dict | None = None
    latched: tuple[ConcludedFault, ...] = ()
    stages: tuple[tuple[str, object], ...] = ()

    def stage(self, name: str):
        """The state of stage `name` (None before the first frame)."""
        return dict(self.stages).get(name)

    @property
    def reference(self) -> tuple[int, ...]:
        """Point counts of the first clean frames (the point-count stage's state)."""
        return self.stage("point_count") or ()


@dataclasses.dataclass(frozen=True)
class Verdict:
    """The verifier's answer for one frame (or for a STALE tick).

    ``stages`` maps each stage's name (``point_count``, ``acquisition_time``,
    ``model_confidence``, ``occupancy``) to a dict with ``flag`` (True, False, or None when
    the stage did not run or could not judge), the value, the threshold and, for some, a
    ``detail``.
    ``new_faults`` are the faults concluded at this frame, ``faults`` all latched.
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


def describe_location(location: dict | None) -> str:
    """A fault location in words: ``rings 3, 7``, ``azimuth 120-160 deg``, ``whole sweep``."""
    if not location:
        return "unknown"
    parts = []
    if location.get("rings"):
        parts.append("rings " + ", ".join(map(str, location["rings"])))
    if location.get("kind") == "whole_sweep":
        parts.append("whole sweep")
    for a, b in location.get("azimuth_deg") or ():
        parts.append(f"azimuth {a:g}-{b:g} deg")
    return "; ".join(parts) or "unknown"


def init(config: VerifierConfig = VerifierConfig()) -> VerifierState:
    """The state before the first frame (its level is STALE)."""
    return VerifierState(stages=tuple((s.name, s.init(config)) for s in stages.STAGES))


def _counters(state: VerifierState) -> dict:
    return {
        "timer": state.timer_counter,
        "lidar": state.lidar_counter,
        "clean": state.clean_counter,
    }


def _frame_checks(state: VerifierState, obs: FrameObservation, config: VerifierConfig):
    """``(timestamp or None, error or None, notes)``: a frame's own validity."""
    notes = []
    error = obs.error
    timestamp = obs.timestamp if stages.is_finite(obs.timestamp) else None
    if timestamp is None:
        error = error or f"frame timestamp is not a finite number ({obs.timestamp!r})"
    if (
        state.last_timestamp is not None
        and timestamp is not None
        and timestamp - state.last_timestamp > config.stale_timeout
    ):
        notes.append(f"{timestamp - state.last_timestamp:.3f} s since the previous frame")
    return timestamp, error, notes


def run_stages(
    state: VerifierState, obs: FrameObservation, error: str | None, config: VerifierConfig
) -> tuple[tuple[tuple[str, object], ...], dict[str, stages.StageResult]]:
    """Every stage of :data:`jaxfault.stages.STAGES` in order: their new states and results."""
    own = dict(state.stages)
    new_states, results = [], {}
    for stage in stages.STAGES:
        frame = stages.StageInput(obs, dict(results), bool(state.latched), error)
        stage_state = own[stage.name] if stage.name in own else stage.init(config)
        stage_state, results[stage.name] = stage.update(stage_state, frame, config)
        new_states.append((stage.name, stage_state))
    return tuple(new_states), results


def conclude(
    state: VerifierState,
    results: dict[str, stages.StageResult],
    error: str | None,
    frame: int,
    timestamp: float | None,
    config: VerifierConfig,
) -> tuple[VerifierState, tuple[ConcludedFault, ...], tuple[ConcludedFault, ...], bool]:
    """Counters, conclusions, latching and clearing over one frame's stage results.

    * A lidar-fault flag is any flag of a stage on the ``lidar`` counter (point count, model
      confidence, occupancy); more than ``l_counter_thresh`` consecutive ones conclude a
      lidar fault.
    * A timer flag (acquisition time, or a malformed frame) feeds the timer counter; more than
      ``t_counter_thresh`` consecutive ones conclude a data acquisition error. A timer result
      of None (duration unknown) leaves that counter as it is.
    * The fault class is the one with the most votes over the run of flags: each flagged
      frame's model probabilities, plus one vote for the class the occupancy stage names
      (dead rings: channel failure; the whole sweep thinning: global occlusion; blocked
      sectors: partial occlusion). Where both speak, a clear occupancy finding (one vote a
      frame) outweighs an unsure model; a confident model can still outvote it.
    * The location is the occupancy stage's latest in the run (None if it found none).
    * A frame with no flag and no error is clean; ``clear_frames`` clean frames in a row clear
      every latched fault.

    Returns:
      ``(new state without stage states, new faults, cleared faults, clean)``.
    """
    lidar_flag = any(r.flag for r in results.values() if r.counter == "lidar")
    timer_flags = [r.flag for r in results.values() if r.counter == "timer"]
    timer_flag = any(timer_flags)
    timer_counter = state.timer_counter
    if timer_flag:
        timer_counter += 1
    elif any(f is not None for f in timer_flags):
        timer_counter = 0

    votes = np.zeros(len(stages.FAULT_CLASSES))
    location = None
    if lidar_flag:
        if state.lidar_counter:
            votes, location = np.asarray(state.class_votes), state.location
        for result in results.values():
            if result.counter == "lidar" and result.votes is not None and result.flag is not None:
                votes = votes + np.asarray(result.votes)
            if result.flag and result.location:
                location = dict(result.location)
    lidar_counter = state.lidar_counter + 1 if lidar_flag else 0

    latched = list(state.latched)
    kinds = {f.kind for f in latched}
    new = []
    if timer_counter > config.t_counter_thresh and "acquisition_error" not in kinds:
        why = error or f"acquisition took >= {config.t_thresh} s"
        message = f"data acquisition error: {timer_counter} consecutive timer flags ({why})"
        new.append(ConcludedFault("acquisition_error", None, frame, timestamp, message))
    if lidar_counter > config.l_counter_thresh and "lidar_fault" not in kinds:
        fault_class = stages.FAULT_CLASSES[int(np.argmax(votes))] if np.any(votes > 0) else None
        named = fault_class or "too few points"
        where = f" at {describe_location(location)}" if location else ""
        message = f"lidar fault ({named}){where}: {lidar_counter} consecutive flagged frames"
        new.append(ConcludedFault("lidar_fault", fault_class, frame, timestamp, message, location))
    latched += new
    clean = not (lidar_flag or timer_flag or error)
    clean_counter = state.clean_counter + 1 if clean else 0
    cleared = ()
    if latched and clean_counter >= config.clear_frames:
        cleared, latched = tuple(latched), []
    new_state = dataclasses.replace(
        state,
        frame=frame,
        last_timestamp=timestamp if timestamp is not None else state.last_timestamp,
        timer_counter=timer_counter,
        lidar_counter=lidar_counter,
        clean_counter=clean_counter,
        class_votes=tuple(float(v) for v in votes),
        location=location,
        latched=tuple(latched),
    )
    return new_state, tuple(new), cleared, clean


def _level(latched, clean, cleared, clean_counter, results, error) -> tuple[Level, str]:
    if latched:
        message = latched[0].message
        if len(latched) > 1:
            message += "; " + "; ".join(f.message for f in latched[1:])
        return Level.ERROR, message
    if not clean:
        return Level.WARN, _warn_message(results, error)
    if cleared:
        return Level.OK, f"ok: cleared after {clean_counter} clean frames"
    return Level.OK, "ok"


def update(
    state: VerifierState, obs: FrameObservation, config: VerifierConfig = VerifierConfig()
) -> tuple[VerifierState, Verdict]:
    """Applies every stage to one frame; returns the new state and the frame's verdict.

    Phases: the frame's own checks, the stages (:func:`run_stages`), then counters,
    conclusions, latching and clearing (:func:`conclude`), then the level and message.
    """
    frame = state.frame + 1
    timestamp, error, notes = _frame_checks(state, obs, config)
    stage_states, results = run_stages(state, obs, error, config)
    error = error or next((r.error for r in results.values() if r.error), None)
    new_state, new, cleared, clean = conclude(state, results, error, frame, timestamp, config)
    new_state = dataclasses.replace(new_state, stages=stage_states)
    level, message = _level(
        new_state.latched, clean, cleared, new_state.clean_counter, results, error
    )
    if notes:
        message += f" ({'; '.join(notes)})"
    p = results["model_confidence"]
    probabilities = None
    if p.flag is not None:
        probabilities = dict(zip(CLASSES, map(float, obs.probabilities), strict=True))
    return new_state, Verdict(
        frame=frame,
        timestamp=timestamp,
        level=level,
        message=message,
        n_points=int(obs.n_points),
        stages={name: r.to_dict() for name, r in results.items()},
        probabilities=probabilities,
        counters=_counters(new_state),
        faults=new_state.latched,
        new_faults=new,
        cleared=cleared,
        error=error,
    )


def _warn_message(results: dict, error: str | None) -> str:
    parts = [f"malformed frame: {error}"] if error else []
    count, timer = results["point_count"], results["acquisition_time"]
    if count.flag:
        parts.append(f"too few points ({count.value} < {count.threshold})")
    if timer.flag and timer.value is not None:
        parts.append(f"slow acquisition ({timer.value:.3f} s)")
    occupancy = results.get("occupancy")
    if occupancy is not None and occupancy.flag:
        parts.append(f"returns missing ({describe_location(occupancy.location)})")
    model = results["model_confidence"]
    if model.flag:
        parts.append(f"model confidence {model.value:.3f}")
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
