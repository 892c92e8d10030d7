"""Faults injected into a stream, by the project's generators, for a set span of frames.

``class[/method]@start[:stop]`` names a variant of :data:`jaxfault.faults.FAULT_VARIANTS`'s
table (a channel failure's method: clusters, rings or mixed) and the frames it covers.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterable, Iterator

from jaxfault import CLASSES
from jaxfault.io import PointCloud
from jaxfault.recordings import StreamFrame

__all__ = ["inject_faults", "parse_fault"]


def parse_fault(spec: str) -> tuple[str, int, int | None]:
    """``class[/method]@start[:stop]`` -> (class[/method], first frame, stop frame or None);
    ``method`` picks a channel failure's (``clusters``, ``rings`` or ``mixed``)."""
    try:
        name, frames = spec.split("@")
        start, _, stop = frames.partition(":")
        parsed = (name, int(start), int(stop) if stop else None)
    except ValueError:
        raise ValueError(f"fault spec must be class[/method]@start[:stop], got {spec!r}") from None
    _fault_config(name)
    if parsed[1] < 0 or (parsed[2] is not None and parsed[2] <= parsed[1]):
        raise ValueError(f"fault spec {spec!r}: need 0 <= START < STOP")
    return parsed


def _fault_config(name: str):
    from jaxfault.faults import fault_variant  # the generators (and scikit-learn) on demand

    return fault_variant(name)


def inject_faults(
    frames: Iterable[StreamFrame], faults: tuple[tuple[str, int, int | None], ...], seed: int = 0
) -> Iterator[StreamFrame]:
    """`frames` with each fault ``(class[/method], start, stop)`` applied by the project's
    generators from frame index start up to (not including) stop; the first fault that covers
    a frame applies. One key per fault (from `seed` and its place in `faults`) fixes its
    parameters, so a blocked sector or a set of dead channels stays the same while the fault
    lasts. A faulty frame's label is the class, its ``fault`` the drawn parameters; others are
    labelled normal. Frames without a sweep pass through as they are."""
    from jaxfault.faults import apply_fault

    configs = [_fault_config(name) for name, _, _ in faults]
    for frame in frames:
        if frame.xyz is None:
            yield frame
            continue
        label, params, xyz, ring = "normal", None, frame.xyz, frame.ring
        for number, (_, start, stop) in enumerate(faults):
            if frame.index >= start and (stop is None or frame.index < stop):
                class_id, config = configs[number]
                cloud = PointCloud(xyz, ring=ring)
                cloud, info = apply_fault(class_id, cloud, (seed * 1009 + number) % 2**31, config)
                xyz, ring, label, params = cloud.xyz, cloud.ring, CLASSES[class_id], info.params
                break
        yield dataclasses.replace(frame, xyz=xyz, ring=ring, label=label, fault=params)
