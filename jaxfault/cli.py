"""What the command-line entry points share (train.py, evaluate.py, ``python -m jaxfault.*``).

:func:`entry_point` is their error handling: an error the user can act on (a missing or
malformed file, a bad value: ``OSError``, ``ValueError`` and the project's errors built on it)
is one line on stderr and exit code 2; ``JAXFAULT_DEBUG=1`` raises it with its traceback
instead; Ctrl-C is one line and exit code 130. :func:`log_to_stderr` is their logging: this
package's INFO messages (what is being built, resumed or skipped, and where) on stderr, other
libraries' warnings and errors only.
"""

from __future__ import annotations

import functools
import logging
import os
import sys
from collections.abc import Callable

__all__ = ["LOG_FORMAT", "entry_point", "log_to_stderr"]

# The errors an entry point reports in one line: the user's to fix, not a bug of ours.
USER_ERRORS = (OSError, ValueError)


def entry_point(main: Callable[..., int | None]) -> Callable[..., int]:
    """Wraps a command's ``main(argv)``: its return code (0 for None), or 2 with one
    ``error: ...`` line on stderr for a :data:`USER_ERRORS` (``JAXFAULT_DEBUG=1``: raised,
    with its traceback), or 130 with one line for Ctrl-C. argparse's own usage errors
    (``SystemExit``) pass through."""

    @functools.wraps(main)
    def wrapped(*args, **kwargs) -> int:
        try:
            code = main(*args, **kwargs)
        except USER_ERRORS as exc:
            if os.environ.get("JAXFAULT_DEBUG"):
                raise
            print(f"error: {exc}", file=sys.stderr)
            return 2
        except KeyboardInterrupt:
            if os.environ.get("JAXFAULT_DEBUG"):
                raise
            print("interrupted", file=sys.stderr)
            return 130
        return 0 if code is None else int(code)

    return wrapped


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
