"""The check that decides: a predictor on real sweeps, normal and with synthesised faults.

``check_sweeps(predictor, clouds)`` classifies each real sweep as it is (it must be called
normal) and with `draws` keyed draws of every fault generator on it (channel failure by
clusters and by rings, global occlusion, partial occlusion), the faults applied to every
return of the sweep and the model's points range-filtered afterwards, as the dataset builder
does. ``benchmarks/real.py`` prints the table of
``../shared/realdata/``; the tests use the same function on a few sweeps.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping

import jax
import numpy as np

from jaxfault import C_THRESH, CLASSES, c_model
from jaxfault.faults import FAULT_VARIANTS, FaultConfig, apply_fault, fault_variant
from jaxfault.io import PointCloud
from jaxfault.rig import RigError
from jaxfault.rig.against import against_rig, judge
from jaxfault.sweep import returns

__all__ = ["FAULT_VARIANTS", "SweepResult", "check_sweeps", "fault_variants", "summarise"]


def fault_variants(base: FaultConfig) -> list[tuple[str, int, FaultConfig]]:
    """The variants of :data:`jaxfault.faults.FAULT_VARIANTS` as (name, class id, config)."""
    return [(name, *fault_variant(name, base)) for name in FAULT_VARIANTS]


@dataclasses.dataclass(frozen=True)
class SweepResult:
    """One classified example.

    Attributes:
      sweep: name of the real sweep; variant: ``normal`` or a :data:`FAULT_VARIANTS` entry;
      seed: the fault draw (-1 for normal); label, predicted: class ids (predicted: the
        model's most likely class, or, where that is normal, the fault that the marks against
        the rig name; -1: not judged, as ``check`` says: the sweep did not fit its rig, or its
        rings may not be judged; a miss); probabilities:
        (4,), the model's, NaN when not judged; removed: the share of the sweep's returns the
        fault removed (0 for normal); marked: the fault the marks against the rig name
        (:func:`jaxfault.rig.against.against_rig`), None for none or without a rig;
        sectors: the blocked sectors marked against the rig (``[start, end]`` degrees).
    """

    sweep: str
    variant: str
    seed: int
    label: int
    predicted: int
    probabilities: tuple[float, ...]
    removed: float = 0.0
    marked: str | None = None
    sectors: tuple[tuple[float, float], ...] = ()

    @property
    def c_model(self) -> float:
        return c_model(self.probabilities)

    def verdict(self, c_thresh: float = C_THRESH) -> str:
        """The verdict ``check`` gives this example (:func:`jaxfault.rig.against.judge`;
        ``not judged`` where it was not)."""
        if self.predicted < 0:
            return "not judged"
        marks = {"fault_class": self.marked, "azimuth_deg": self.sectors}
        return judge(self.probabilities, marks, c_thresh)[0]


def check_sweeps(
    predictor,
    clouds: Mapping[str, PointCloud],
    *,
    draws: int = 12,
    seed: int = 0,
    rigs: Mapping | None = None,
    frame: Callable[[np.ndarray], np.ndarray] | None = None,
    variants: tuple[str, ...] | list[str] | None = None,
) -> list[SweepResult]:
    """Classifies every sweep as it is and with `draws` draws of each fault variant (of
    `variants`).

    Args:
      predictor: a :class:`jaxfault.predict.Predictor`.
      clouds: name -> raw real sweep (its ``ring`` field used where present).
      draws: fault draws per variant and sweep; draw ``i`` of variant ``v`` on sweep ``s`` uses
        the key ``fold_in(fold_in(fold_in(key(seed), s), v), i)``, so results are reproducible.
      seed: base seed of the draws.
      rigs: name -> :class:`jaxfault.rig.Rig` that the sweep (and its faulted copies) is
        judged against; sweeps without one are judged without a rig.
      frame: where given, a function of (N, 3) points giving them in the frame a user's cloud
        holds them (a tilted unit's vehicle frame, say): the faults act in the sensor's own
        frame, as they happen, and the sweep and each faulted copy are then moved by it and
        judged without a ring field, each numbered afresh (no rig: not with `rigs`).
      variants: the :data:`FAULT_VARIANTS` to draw (all by default); a draw's key does not
        depend on which others are drawn.
    """
    if frame is not None and rigs is not None:
        raise ValueError("a frame judges without a rig: give frame or rigs, not both")
    if isinstance(variants, str):
        raise TypeError(f"variants is a list of fault variants, got the string {variants!r}")
    unknown = set(variants or ()) - set(FAULT_VARIANTS)
    if unknown:
        raise ValueError(f"unknown fault variants {sorted(unknown)}; known: {FAULT_VARIANTS}")
    data = predictor.config.data
    results = []
    root = jax.random.key(seed)
    for s, (name, cloud) in enumerate(clouds.items()):
        rig = None if rigs is None else rigs.get(name)
        # A ring-less sweep judged against a rig is numbered by its layout, as a user's is
        # (check --drop-ring --rig): the faults act on those rings, and each faulted copy is
        # numbered again, by the layout, without them.
        ringless = rig is not None and cloud.ring is None
        if ringless:
            cloud = dataclasses.replace(cloud, ring=rig.rings(cloud.xyz).ring)
        cloud = returns(cloud, data)
        results.append(
            _result(name, "normal", -1, 0, *_judge(predictor, cloud, rig, ringless, frame))
        )
        for v, (variant, class_id, config) in enumerate(fault_variants(data.faults)):
            if variants is not None and variant not in variants:
                continue
            for i in range(draws):
                key = jax.random.fold_in(jax.random.fold_in(jax.random.fold_in(root, s), v), i)
                faulted, _ = apply_fault(class_id, cloud, key, config)
                removed = 1.0 - len(faulted.xyz) / max(len(cloud.xyz), 1)
                judged = _judge(predictor, faulted, rig, ringless, frame)
                results.append(_result(name, variant, i, class_id, *judged, removed))
    return results


def _result(
    name: str, variant: str, seed: int, label: int, probs, marks: dict | None, removed=0.0
) -> SweepResult:
    """One example's :class:`SweepResult` from the model's `probs` and the `marks` against
    the rig (:func:`_judge`)."""
    marked = None if marks is None else marks["fault_class"]
    sectors = () if marks is None else tuple(tuple(a) for a in marks["azimuth_deg"])
    return SweepResult(name, variant, seed, label, _predicted(probs, marked), _tuple(probs),
                       removed, marked, sectors)  # fmt: skip


def _judge(predictor, cloud: PointCloud, rig, ringless: bool, frame=None):
    """``(probabilities, the marks against the rig)``
    (:func:`jaxfault.rig.against.against_rig`; None without a rig); probabilities NaN where
    the sweep is not judged, as ``check`` would not judge it (it does not fit its rig, or its
    rings may not be judged: :func:`jaxfault.sweep.may_judge`). With a `frame`, the sweep is
    moved by it and judged without its ring field, and without a rig."""
    if frame is not None:
        cloud = dataclasses.replace(cloud, xyz=frame(cloud.xyz), ring=None)
        rig, ringless = None, True
    try:
        sweep = predictor.measure(cloud.xyz, None if ringless else cloud.ring, rig=rig)
    except RigError:
        return np.full(len(CLASSES), np.nan, np.float32), None
    if not sweep.judged:
        return np.full(len(CLASSES), np.nan, np.float32), None
    marks = None if rig is None else against_rig(sweep.cells, rig)
    return predictor.predict_measured(sweep), marks


def _predicted(probs, marked: str | None) -> int:
    """The model's most likely class; where that is normal, the fault the rig's marks name."""
    if np.isnan(probs).any():
        return -1
    predicted = int(np.argmax(probs))
    return CLASSES.index(marked) if predicted == 0 and marked is not None else predicted


def _tuple(probs) -> tuple[float, ...]:
    return tuple(float(p) for p in np.asarray(probs))


def summarise(results: list[SweepResult], c_thresh: float = C_THRESH) -> dict:
    """Per sweep: accuracy over all its examples, recall per class, the normal sweep's
    ``c_model`` and whether ``check`` calls it normal at `c_thresh` (:meth:`SweepResult.verdict`:
    ``c_model < c_thresh``, and against a rig nothing its marks name)."""
    out = {}
    for name in dict.fromkeys(r.sweep for r in results):
        rows = [r for r in results if r.sweep == name]
        normal = next(r for r in rows if r.variant == "normal")
        recall = {}
        for class_id, cls in enumerate(CLASSES):
            members = [r for r in rows if r.label == class_id]
            recall[cls] = float(np.mean([r.predicted == r.label for r in members]))
        variants = {}
        for variant in FAULT_VARIANTS:
            members = [r for r in rows if r.variant == variant]
            variants[variant] = float(np.mean([r.predicted == r.label for r in members]))
        out[name] = {
            "examples": len(rows),
            "accuracy": float(np.mean([r.predicted == r.label for r in rows])),
            "recall": recall,
            "variants": variants,
            "normal_c_model": normal.c_model,
            "normal_ok": normal.verdict(c_thresh) == "normal",
        }
    return out
