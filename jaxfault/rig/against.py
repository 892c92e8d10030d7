"""One sweep against its rig: where it lost returns, and the fault that loss names on its own.

``check --rig`` and the real-sweep check (:mod:`jaxfault.realcheck`) judge a single sweep
against a rig learnt from the rig's normal sweeps, which may have been taken in another place
(a depot, another street). :func:`against_rig` compares the sweep's occupancy with the rig's
baseline as the verifier's occupancy stage does (:func:`jaxfault.occupancy.analyse_occupancy`)
and keeps, as a verdict, only the marks that a change of scene between the rig's sweeps and this
one cannot make:

* **dead rings**: a laser dark all round while the rings below and above it still return where
  it went dark. The stage's other rule, a ring that fell silent between two sweeps, is not used:
  the rig's sweeps are not the sweep before, and the upper rings of a 128-beam unit do fall
  silent over a few seconds of a drive.
* **the whole sweep thinned**: at least ``occupancy_whole_drop`` of the judged returns lost,
  spread over three quarters of the sectors. Returns removed at random (global occlusion)
  thin every ring alike; a sweep whose rings lost very different shares lost whole surfaces or
  lasers (channel failure). The two are told apart by the spread of the rings' losses
  (:data:`EVEN_SPREAD`).

Blocked sectors are marked but name no fault on their own: a sector whose returns came from a
parked truck on the rig's reference and from open road now loses as much as a blocked one. Nor
is a band of rings thinned by a third: in open country the rings near the horizon lose that
much against a rig learnt in a street. Measured in benchmarks/README ("A single sweep against
its rig").

:func:`judge` joins this to the model: the model's verdict where it flags the sweep, else the
fault the rig's marks name, else partial occlusion where a blocked sector is marked and the
model's most likely class is partial occlusion too (below its flag threshold: two
independent readings of the same sweep agree; on normal sweeps against a rig of another
sweep the model gave partial occlusion at most 0.026 where a sector was marked), else normal.
A sweep whose firing step is unknown (no occupancy to compare) is marked with nothing.
"""

from __future__ import annotations

import numpy as np

from jaxfault import CLASSES, flags_fault
from jaxfault.occupancy import analyse_occupancy

__all__ = ["EVEN_SPREAD", "against_rig", "judge"]

# The whole sweep thinned evenly (global occlusion) when the rings' losses spread less than
# this (the 90th less the 10th percentile over the rings judged in a quarter of the sectors or
# more); more: channel failure. A rough line, wrong both ways at times: on the shared real
# sweeps returns removed at random spread 0.14 at most with the ring field, up to 0.30 where a
# 128-beam unit's rings come from geometry; whole surfaces removed spread 0.06 to 0.74.
EVEN_SPREAD = 0.2


def against_rig(cells, rig, config=None) -> dict:
    """Where a sweep lost returns against its rig, and the fault that alone names.

    Args:
      cells: the sweep's :class:`jaxfault.grid.RingCells`, ring ids as the rig's.
      rig: a :class:`jaxfault.rig.Rig`.
      config: a :class:`jaxfault.config.VerifierConfig` (its ``occupancy_*`` thresholds;
        default the verifier's).

    Returns:
      ``{"dead_rings": [...], "azimuth_deg": [[start, end], ...], "whole_sweep": bool,
      "lost": share of the judged returns lost, "ring_spread": spread of the rings' losses
      (None where fewer than three rings are judged), "evenly": whether the whole sweep
      thinned evenly over the rings (None unless it thinned), "fault_class": the fault the
      marks name (module docstring) or None}``; azimuths in degrees counter-clockwise from +x.
      Nothing is marked where the sweep's firing step is unknown (``cells.firings`` 0).
    """
    from jaxfault.config import VerifierConfig

    if cells.firings == 0:
        return {"dead_rings": [], "azimuth_deg": [], "whole_sweep": False, "lost": 0.0,
                "ring_spread": None, "evenly": None, "fault_class": None}  # fmt: skip
    config = VerifierConfig() if config is None else config
    found = analyse_occupancy(
        cells.occupancy(rig.n_rings), rig.baseline, config, silent_rings=False
    )
    spread = found["ring_spread"]
    # The stage's class, but for a sweep thinned unevenly over the rings (surfaces or lasers
    # lost, not returns at random), and for blocked sectors, which name nothing here.
    evenly = (spread is None or spread < EVEN_SPREAD) if found["whole_sweep"] else None
    fault_class = {
        "channel_failure": "channel_failure",
        "global_occlusion": "global_occlusion" if evenly else "channel_failure",
    }.get(found["fault_class"])
    marks = {key: found[key] for key in ("dead_rings", "azimuth_deg", "whole_sweep")}
    return {
        **marks,
        "lost": round(float(found["lost"]), 4),
        "ring_spread": None if spread is None else round(spread, 4),
        "evenly": evenly,
        "fault_class": fault_class,
    }


def judge(probabilities, marks: dict | None, c_thresh: float) -> tuple[str, str]:
    """``(verdict, decided_by)`` of one judged sweep: the model's fault where it flags the
    sweep (`probabilities` (4,) over :data:`jaxfault.CLASSES`, ``c_model >= c_thresh``: its
    most likely fault, ``"model"``), else the fault the rig's `marks` name
    (:func:`against_rig`; ``"rig"``), else partial occlusion where the marks hold a blocked
    sector and partial occlusion is the model's most likely class (``"model and rig"``), else
    ``("normal", "model")``.

    Raises:
      ValueError: `probabilities` hold a NaN (a sweep that was not judged has no verdict).
    """
    probabilities = np.asarray(probabilities, np.float64)
    if probabilities.shape != (len(CLASSES),) or np.isnan(probabilities).any():
        raise ValueError(f"judge needs the model's (4,) probabilities, got {probabilities}")
    if flags_fault(probabilities, c_thresh):
        return CLASSES[int(np.argmax(probabilities[1:])) + 1], "model"
    if marks is None:
        return "normal", "model"
    if marks.get("fault_class") is not None:
        return marks["fault_class"], "rig"
    sectors = len(marks.get("azimuth_deg") or ()) > 0
    if sectors and CLASSES[int(np.argmax(probabilities))] == "partial_occlusion":
        return "partial_occlusion", "model and rig"
    return "normal", "model"
