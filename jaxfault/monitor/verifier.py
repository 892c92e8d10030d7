"""The verifier for a stream of sweeps: measures each sweep once, runs the core, calls back.

:class:`Verifier` wraps the pure core (:mod:`jaxfault.monitor.core`): it measures a sweep
(:func:`jaxfault.sweep.measure`: points in range, rings kept from sweep to sweep, returns per
ring and sector, the model's input), calls the model only when the point count passes, and
delivers concluded faults to callbacks.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor

import jax
import numpy as np

from jaxfault import c_model
from jaxfault.config import DataConfig, VerifierConfig
from jaxfault.grid import returns_mask
from jaxfault.io import PointCloud
from jaxfault.monitor import stages
from jaxfault.monitor.core import (
    ConcludedFault,
    FrameObservation,
    Level,
    Verdict,
    init,
    tick,
    update,
)
from jaxfault.rig import Rig, RigError, field_layout
from jaxfault.rings import Rings, RingTracker
from jaxfault.ros import time_span
from jaxfault.sweep import Sweep, check_sweep, measure, rings_of

__all__ = ["LEARN_C_MODEL", "FaultCallback", "Verifier"]

# A frame teaches a stream's learnt rig only when the generic model calls it normal with
# c_model below this (well under the verifier's c_thresh): a doubtful frame is no reference.
LEARN_C_MODEL = 0.5

FaultCallback = Callable[[ConcludedFault, Verdict], None]


class Verifier:
    """The stepwise verifier for a stream of sweeps.

    Args:
      predictor: a :class:`jaxfault.predict.Predictor`, or any model with its four members:
        ``data`` (the :class:`jaxfault.config.DataConfig` that sweeps are measured with),
        ``uses_grid`` (whether it reads the grid), ``predict_measured(sweep) -> probs (4,)``
        and ``warmup()``; None runs stages 1 and 2 only. A model that also has
        ``has_point_half`` true and ``start(points, valid) -> pooled`` (the Predictor of a
        hybrid) gets its point half run on a second thread while the host measures the
        sweep's cells, and ``predict_measured(sweep, pooled=...)`` then.
      config: thresholds.
      on_fault: called as ``on_fault(fault, verdict)`` once per concluded fault.
      on_clear: called as ``on_clear(fault, verdict)`` when a latched fault clears.
      elevations_deg: the sensor's laser elevation table (say, a catalogue entry's
        ``elevations_deg``): sweeps that come without rings get theirs from it
        (:func:`jaxfault.rings.table_rings`, reported as ``source="table"``) instead of from
        their own elevation peaks, so that dead lowest or highest lasers do not shift the ids.
      rig: a :class:`jaxfault.rig.Rig` of the stream's unit: ring-less sweeps are numbered by
        its layout and the model judges every sweep against it. Without one, the verifier
        learns one from its first `learn_rig` frames that the generic model calls normal
        with ``c_model`` below :data:`LEARN_C_MODEL` (a fault there from the first frame is
        flagged, so it is never learnt as the rig's normal); ``learn_rig=0`` does not learn.
      learn_rig: how many such frames the learnt rig is made from.
    """

    def __init__(
        self,
        predictor=None,
        config: VerifierConfig = VerifierConfig(),
        *,
        on_fault: FaultCallback | None = None,
        on_clear: FaultCallback | None = None,
        elevations_deg=None,
        rig: Rig | None = None,
        learn_rig: int = 10,
    ):
        self.predictor = predictor
        self.rig = rig
        self.rig_source = "given" if rig is not None else None
        self.learn_rig = 0 if rig is not None or predictor is None else int(learn_rig)
        self._taught: list = []  # (cells, frame) of the frames that teach the rig
        self._learnt_from: list[int] = []
        self._field_reference = None  # (xyz, Rings) of a learnt rig's last ring-field frame
        self.elevations_deg = None if elevations_deg is None else tuple(map(float, elevations_deg))
        self.config = config
        self.on_fault = on_fault
        self.on_clear = on_clear
        self.state = init(config)
        self.last_observation: FrameObservation | None = None
        self.rings = RingTracker()  # keeps ring ids from sweep to sweep
        self.last_rings: Rings | None = None
        # Milliseconds of the last observe's phases: rings, sampling, cells (and grid), model,
        # stages (the core and its callbacks); "rings" inside measure is 0 (given).
        self.last_timings: dict[str, float] = {}
        # A model with a point half (Predictor.start) runs it on this thread while the host
        # measures the sweep's rings and cells.
        self._model_thread: ThreadPoolExecutor | None = None
        self._started: Future | None = None  # the point half of the sweep being measured

    def close(self) -> None:
        """Waits for the model's work still in flight and stops its thread. A stream calls it
        when it ends (``python -m jaxfault.stream`` does): a point half still computing on
        the device when the interpreter exits can abort the process on its way out. The
        verifier starts a new thread if it observes again; ``with Verifier(...) as verifier:``
        closes it on the way out. Work that failed and that no verdict read (a sweep not
        judged) is dropped: its frame has reported already."""
        started, self._started = self._started, None
        try:
            if started is not None and started.exception() is None:
                jax.block_until_ready(started.result())
        finally:
            if self._model_thread is not None:
                self._model_thread.shutdown(wait=True)
                self._model_thread = None

    def __enter__(self) -> Verifier:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    @property
    def level(self) -> Level:
        if self.state.frame < 0:
            return Level.STALE
        return Level.ERROR if self.state.latched else Level.OK

    def observe(
        self,
        xyz,
        timestamp: float,
        *,
        duration: float | None = None,
        error: str | None = None,
        ring: np.ndarray | None = None,
    ) -> Verdict:
        """Runs one sweep: ``xyz`` (N, 3) or a :class:`jaxfault.io.PointCloud` (its ring and,
        without `duration`, the span of its time field are used), or None for a frame that
        could not be read; `ring` (N,) the per-point laser ring where the source has one, else
        rings come from `elevations_deg` or the sweep's own elevation peaks. A sweep that
        comes with an `error` (say, a few truncated packets) is still counted and classified;
        the error marks the frame."""
        if isinstance(xyz, PointCloud):
            cloud = xyz
            xyz, ring = cloud.xyz, cloud.ring if ring is None else ring
            duration = time_span(cloud.time) if duration is None else duration
        n_points, probabilities, cells = 0, None, None
        self.last_timings = {}
        if xyz is not None:
            try:
                n_points, probabilities, cells = self._measure(xyz, ring)
            except ValueError as exc:
                error = error or str(exc)
        obs = FrameObservation(timestamp, n_points, duration, probabilities, error, cells)
        start = time.perf_counter()
        verdict = self.push(obs)
        self.last_timings["stages"] = (time.perf_counter() - start) * 1e3
        return verdict

    def push(self, obs: FrameObservation) -> Verdict:
        """Feeds a ready observation through the core and the callbacks."""
        self.last_observation = obs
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
        if self.predictor is not None:
            self.predictor.warmup()

    def _measure(self, xyz, ring=None):
        """``(points in range, probabilities or None, cells or None)`` of one sweep, measured
        once (:func:`jaxfault.sweep.measure`) for the stages and the model alike; the model is
        not run when the point count fails."""
        timings = self.last_timings
        self._started = None
        start = time.perf_counter()
        xyz = check_sweep(xyz)
        if ring is None and self._field_reference is not None and self.rig is not None:
            reference, field = self._field_reference
            keep = returns_mask(reference, self.predictor.data.grid_min_range)
            layout = field_layout(np.asarray(reference, np.float64), keep, field)
            self.rig, self._field_reference = dataclasses.replace(self.rig, layout=layout), None
        rings = rings_of(
            xyz, ring, self.rig, tracker=self.rings, elevations_deg=self.elevations_deg
        )
        self.last_rings = rings
        timings["rings"] = (time.perf_counter() - start) * 1e3
        model = self.predictor
        data = DataConfig() if model is None else model.data
        needs_grid = model is not None and model.uses_grid
        # The sampling runs on the device while the host measures the cells, and so does the
        # network's point half where the model has one.
        cells = self.config.occupancy or needs_grid

        def on_sampled(points, valid):
            if self._model_thread is None:
                self._model_thread = ThreadPoolExecutor(1, thread_name_prefix="jaxfault-model")
            self._started = self._model_thread.submit(model.start, points, valid)

        split = getattr(model, "has_point_half", False)
        rig = self.rig  # a sweep that does not fit it: RigError, the frame's error
        sweep = measure(
            xyz, rings, data, cells=cells, on_device=True, timings=timings,
            on_sampled=on_sampled if split else None, rig=rig,
        )  # fmt: skip
        n_points = sweep.n_points
        judged = model is not None and n_points >= stages.count_threshold(
            self.state.reference, self.config
        )
        if not sweep.judged:
            # Rings that could not be recovered: the occupancy stage and a model that reads
            # the firing grid do not judge this sweep (no "dead rings" that do not exist).
            if needs_grid or not judged:
                return n_points, None, None
            return n_points, self._probabilities(sweep), None
        probabilities = self._probabilities(sweep) if judged else None
        if self.rig is None and self.learn_rig and probabilities is not None:
            self._teach(sweep, rings, probabilities, xyz)
        return n_points, probabilities, sweep.cells

    @property
    def rig_status(self) -> dict | None:
        """Where the rig comes from, for each output line: ``given``, ``learnt`` (from the
        frames named) or ``learning`` (frames so far of `learn_rig`); None without a model."""
        if self.rig_source == "given":
            return {"source": "given", "sensor": self.rig.sensor}
        if self.rig is not None:
            return {"source": "learnt", "frames": self._learnt_from, "sensor": self.rig.sensor}
        if not self.learn_rig:
            return None
        return {"source": "learning", "frames": len(self._taught), "of": self.learn_rig}

    def _teach(self, sweep: Sweep, rings: Rings, probabilities, xyz) -> None:
        """Keeps a frame the generic model calls clearly normal; with `learn_rig` of them,
        learns the rig (ring ids: the tracker's layout or the field, so they stay the same)."""
        if c_model(probabilities) >= LEARN_C_MODEL or sweep.cells is None:
            return
        if sweep.cells.firings == 0 or sweep.cells.n_rings == 0:
            return
        self._taught.append((sweep.cells, self.state.frame + 1))
        if len(self._taught) < self.learn_rig:
            return
        layout = rings.layout
        # A field's ids for later ring-less frames: the layout is made when the first such
        # frame comes (it recovers the rings once, 0.1-1 s), not in a frame of a field stream.
        self._field_reference = (xyz, rings) if layout is None and rings.source == "field" else None
        cells = [c for c, _ in self._taught]
        try:
            self.rig = Rig.from_cells(
                cells, n_rings=rings.n_rings, layout=layout,
                ring_field=rings.source == "field",
            )  # fmt: skip
        except RigError:
            self._taught = []  # the frames disagree (another rate or grid): learn again
            return
        self.rig_source = "learnt"
        self._learnt_from = [f for _, f in self._taught]
        self._taught = []

    def _probabilities(self, sweep: Sweep) -> tuple[float, ...]:
        start = time.perf_counter()
        if self._started is not None:
            pooled = self._started.result()
            probs = self.predictor.predict_measured(sweep, pooled=pooled)
        else:
            probs = self.predictor.predict_measured(sweep)
        probs = tuple(float(v) for v in np.asarray(probs))
        self.last_timings["model"] = (time.perf_counter() - start) * 1e3
        return probs
