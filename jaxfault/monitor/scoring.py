"""Scoring a labelled stream: fault episodes, frames to alarm, false alarms. One definition,
used by the stream CLI's summary and by ``benchmarks/stream.py``.

A stream is scored from two per-frame sequences: the true label of each frame (``normal`` or a
fault class) and whether a lidar fault was latched after that frame. An *episode* is a run of
frames with the same fault label. Its alarm is the first of its frames at which a lidar fault
is latched; frames to alarm count from the onset, inclusive (1 = the onset frame itself). A
fault already latched on the frame before the onset is not an alarm for this episode: the
episode is *missed* (``early``), as it is when no alarm comes while it lasts.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

__all__ = ["Episode", "episodes", "false_alarms", "in_time"]


@dataclasses.dataclass(frozen=True)
class Episode:
    """One fault episode of a labelled stream.

    Attributes:
      fault_class: its label; onset: index of its first frame; length: its frames.
      alarm: index of the frame that raised the alarm, None when missed.
      early: a lidar fault was latched already before the onset (then ``alarm`` is None).
    """

    fault_class: str
    onset: int
    length: int
    alarm: int | None
    early: bool

    @property
    def frames_to_alarm(self) -> int | None:
        return None if self.alarm is None else self.alarm - self.onset + 1

    def to_dict(self) -> dict:
        return {**dataclasses.asdict(self), "frames_to_alarm": self.frames_to_alarm}


def episodes(labels: Sequence[str | None], latched: Sequence[bool]) -> list[Episode]:
    """The fault episodes of a stream (see the module docstring).

    Args:
      labels: the true label of each frame; None (unlabelled) counts as normal.
      latched: whether a lidar fault was latched after each frame.
    """
    if len(labels) != len(latched):
        raise ValueError(f"{len(labels)} labels for {len(latched)} frames")
    out = []
    i = 0
    while i < len(labels):
        label = labels[i] or "normal"
        if label == "normal":
            i += 1
            continue
        end = i
        while end < len(labels) and (labels[end] or "normal") == label:
            end += 1
        early = i > 0 and bool(latched[i - 1])
        alarm = None
        if not early:
            alarm = next((j for j in range(i, end) if latched[j]), None)
        out.append(Episode(label, i, end - i, alarm, early))
        i = end
    return out


def false_alarms(labels: Sequence[str | None], new_faults: Sequence[bool]) -> int:
    """Lidar faults concluded on normal (or unlabelled) frames."""
    return sum(bool(new) for label, new in zip(labels, new_faults, strict=True)
               if (label or "normal") == "normal")  # fmt: skip


def in_time(frames_to_alarm: int | None, l_counter_thresh: int) -> bool:
    """Whether an episode with these frames to alarm (None: missed) was concluded within
    ``l_counter_thresh + 2`` frames of its onset (one frame more than the fewest the verifier
    can need)."""
    return frames_to_alarm is not None and frames_to_alarm <= l_counter_thresh + 2
