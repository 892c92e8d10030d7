"""What the command-line entry points share (train.py, evaluate.py, ``python -m jaxfault.*``).

:func:`log_to_stderr` is their logging: this package's INFO messages (what is being built,
resumed or skipped, and where) on stderr, other libraries' warnings and errors only.
"""

from __future__ import annotations

import logging
import sys

__all__ = ["LOG_FORMAT", "log_to_stderr"]

LOG_FORMAT = "%(levelname)s %(name)s: %(message)s"


class _Stderr(logging.StreamHandler):
    """A stream handler writing to whatever ``sys.stderr`` is when a record comes, so that a
    caller that swaps it (a test capturing output) never leaves it a closed stream."""

    @property
    def stream(self):
        return sys.stderr

    @stream.setter
    def stream(self, value):
        pass


def log_to_stderr(*names: str) -> None:
    """Sends the INFO messages of ``jaxfault`` and of the loggers `names` (an entry point's
    own) to stderr, and the warnings and errors of every other logger.

    The root logger's handlers are replaced, not added to: importing orbax has already given it
    one (orbax logs through absl at import, and absl's logging then calls
    ``logging.basicConfig()``), and while one exists ``logging.basicConfig`` does nothing, so
    INFO messages never appeared. Other libraries stay at WARNING: at INFO, jax and orbax log
    every backend probe and checkpoint read.
    """
    handler = _Stderr()
    handler.setFormatter(logging.Formatter(LOG_FORMAT))
    logging.basicConfig(handlers=[handler], force=True)
    for name in ("jaxfault", *names):
        logging.getLogger(name).setLevel(logging.INFO)
