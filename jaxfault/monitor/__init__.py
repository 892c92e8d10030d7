"""The online monitor: the stepwise verifier over a stream of sweeps, and what feeds it.

A file per job:

* :mod:`~jaxfault.monitor.core`: the verifier's pure core (state, :func:`update`,
  :func:`conclude`, :func:`tick`);
* :mod:`~jaxfault.monitor.stages`: its stages, each an ``(init, update)`` pair;
* :mod:`~jaxfault.monitor.verifier`: :class:`Verifier`, the core wrapped for a stream (measures
  each sweep once, calls the model, calls back);
* :mod:`~jaxfault.monitor.diagnostics`: JSON lines and ``DiagnosticStatus``;
* :mod:`~jaxfault.monitor.frames`: frame readers (directory, bag, pcap, simulated drive);
* :mod:`~jaxfault.monitor.inject`: faults injected into a stream;
* :mod:`~jaxfault.monitor.scoring`: fault episodes, frames to alarm, false alarms;
* :mod:`~jaxfault.monitor.run`: the detector loop; :mod:`~jaxfault.monitor.cli`: the CLI
  (``python -m jaxfault.stream``, or ``python -m jaxfault.monitor``).
"""

from jaxfault.config import VerifierConfig
from jaxfault.monitor.core import (
    ConcludedFault,
    FrameObservation,
    Level,
    Verdict,
    VerifierState,
    conclude,
    init,
    tick,
    update,
)
from jaxfault.monitor.diagnostics import describe_location, dumps, to_diagnostic


def __getattr__(name):
    # Verifier measures sweeps with JAX: imported on first use, so that the CLI's --help and
    # the pure core need no JAX.
    if name == "Verifier":
        from jaxfault.monitor.verifier import Verifier

        return Verifier
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = [
    "ConcludedFault",
    "FrameObservation",
    "Level",
    "Verdict",
    "Verifier",
    "VerifierConfig",
    "VerifierState",
    "conclude",
    "describe_location",
    "dumps",
    "init",
    "tick",
    "to_diagnostic",
    "update",
]
