"""The rig's error: a rig that cannot be learnt, read or used with a sweep."""

from __future__ import annotations

__all__ = ["RigError"]


class RigError(ValueError):
    """A rig that cannot be learnt, read or used with a sweep; the message is one line."""
