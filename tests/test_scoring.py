"""Episode scoring: one definition for the stream CLI and the stream benchmark."""

import pytest

from jaxfault.monitor.scoring import episodes, false_alarms, in_time


def test_episodes_frames_to_alarm_and_misses():
    labels = ["normal"] * 3 + ["partial_occlusion"] * 4 + ["normal"] * 2 + ["global_occlusion"] * 3
    latched = [False] * 4 + [True] * 4 + [False] * 4  # alarm at frame 4, cleared at frame 8
    found = episodes(labels, latched)
    assert [(e.fault_class, e.onset, e.length, e.alarm, e.early) for e in found] == [
        ("partial_occlusion", 3, 4, 4, False),
        ("global_occlusion", 9, 3, None, False),
    ]
    assert found[0].frames_to_alarm == 2 and found[1].frames_to_alarm is None
    assert in_time(2, l_counter_thresh=0) and not in_time(3, l_counter_thresh=0)
    assert not in_time(None, l_counter_thresh=3)


def test_a_fault_latched_before_the_onset_is_a_miss():
    labels = ["normal", "normal", "channel_failure", "channel_failure"]
    found = episodes(labels, [False, True, True, True])
    assert found[0].early and found[0].alarm is None and found[0].frames_to_alarm is None
    assert found[0].to_dict()["frames_to_alarm"] is None


def test_false_alarms_and_unlabelled_frames():
    assert false_alarms(["normal", None, "global_occlusion"], [True, True, True]) == 2
    assert episodes([None, None], [True, True]) == []
    with pytest.raises(ValueError, match="labels"):
        episodes(["normal"], [])
