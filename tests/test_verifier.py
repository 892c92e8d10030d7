"""The stepwise verifier's pure core, its levels, latching and callbacks."""

import json

import numpy as np
import pytest

from jaxfault import monitor as v
from jaxfault.config import DataConfig
from jaxfault.monitor import stages

CONFIG = v.VerifierConfig(
    n_thresh=100, t_thresh=0.15, t_counter_thresh=2, c_thresh=0.5, l_counter_thresh=2,
    clear_frames=3, stale_timeout=0.5,
)  # fmt: skip
NORMAL = (0.9, 0.05, 0.03, 0.02)
PARTIAL = (0.1, 0.1, 0.2, 0.6)


def run(observations, config=CONFIG):
    state = v.init(config)
    verdicts = []
    for obs in observations:
        state, verdict = v.update(state, obs, config)
        verdicts.append(verdict)
    return state, verdicts


def frames(probs, *, n_points=1000, duration=0.1, start=0.0, dt=0.1):
    return [v.FrameObservation(start + i * dt, n_points, duration, p) for i, p in enumerate(probs)]


def test_stale_before_first_frame_and_after_timeout():
    state = v.init(CONFIG)
    assert v.tick(state, 0.0, CONFIG).level is v.Level.STALE
    state, verdicts = run(frames([NORMAL]))
    assert verdicts[0].level is v.Level.OK
    assert v.tick(state, 0.3, CONFIG) is None
    stale = v.tick(state, 0.7, CONFIG)
    assert stale.level is v.Level.STALE and "0.700 s" in stale.message
    assert v.Verifier(config=CONFIG).level is v.Level.STALE


def test_model_fault_concluded_after_more_than_l_counter_flags():
    _, verdicts = run(frames([NORMAL, PARTIAL, PARTIAL, PARTIAL, PARTIAL]))
    levels = [d.level for d in verdicts]
    assert levels == [v.Level.OK, v.Level.WARN, v.Level.WARN, v.Level.ERROR, v.Level.ERROR]
    assert [d.counters["lidar"] for d in verdicts] == [0, 1, 2, 3, 4]
    (fault,) = verdicts[3].new_faults
    assert fault.kind == "lidar_fault" and fault.fault_class == "partial_occlusion"
    assert fault.frame == 3 and verdicts[4].new_faults == ()  # concluded once
    assert verdicts[1].stages["model_confidence"] == {"flag": True, "value": 0.9, "threshold": 0.5}


def test_clean_frame_resets_counter():
    _, verdicts = run(frames([PARTIAL, PARTIAL, NORMAL, PARTIAL, PARTIAL, NORMAL]))
    assert all(d.level is not v.Level.ERROR for d in verdicts)
    assert [d.counters["lidar"] for d in verdicts] == [1, 2, 0, 1, 2, 0]


def test_latched_until_clear_frames_clean_frames():
    _, verdicts = run(frames([PARTIAL] * 3 + [NORMAL, NORMAL, PARTIAL] + [NORMAL] * 3))
    levels = [d.level.name for d in verdicts]
    assert levels == ["WARN", "WARN", "ERROR", "ERROR", "ERROR", "ERROR", "ERROR", "ERROR", "OK"]
    assert len(verdicts[8].cleared) == 1 and verdicts[8].faults == ()
    assert "cleared" in verdicts[8].message


def test_point_count_stage_skips_model_and_counts_as_flag():
    obs = frames([PARTIAL] * 3, n_points=10)
    _, verdicts = run(obs)
    assert verdicts[0].stages["point_count"]["flag"] is True
    assert verdicts[0].stages["model_confidence"]["flag"] is None
    assert verdicts[0].probabilities is None
    assert "too few points (10 < 100)" in verdicts[0].message
    (fault,) = verdicts[2].new_faults
    assert fault.kind == "lidar_fault" and fault.fault_class is None


def test_fault_class_is_most_likely_over_the_flagged_run():
    channel = (0.2, 0.7, 0.1, 0.0)
    glob = (0.2, 0.0, 0.5, 0.3)
    _, verdicts = run(frames([channel, glob, channel]))
    assert verdicts[2].new_faults[0].fault_class == "channel_failure"


def test_acquisition_error_from_timer_counter():
    obs = frames([NORMAL] * 4, duration=0.2)
    _, verdicts = run(obs)
    assert [d.counters["timer"] for d in verdicts] == [1, 2, 3, 4]
    assert verdicts[1].level is v.Level.WARN and "slow acquisition" in verdicts[1].message
    (fault,) = verdicts[2].new_faults
    assert fault.kind == "acquisition_error" and verdicts[2].level is v.Level.ERROR


def test_unknown_duration_neither_sets_nor_clears_timer():
    obs = frames([NORMAL] * 2, duration=0.2) + frames([NORMAL], duration=None, start=0.2)
    _, verdicts = run(obs)
    assert verdicts[2].stages["acquisition_time"]["flag"] is None
    assert verdicts[2].counters["timer"] == 2


def test_malformed_frames_warn_and_conclude_acquisition_error():
    bad = v.FrameObservation(0.0, 0, None, None, error="truncated packet (100 of 1206 bytes)")
    _, verdicts = run([bad, bad, bad])
    assert verdicts[0].level is v.Level.WARN
    assert "malformed frame: truncated packet" in verdicts[0].message
    assert verdicts[0].error.startswith("truncated packet")
    kinds = {f.kind for f in verdicts[2].new_faults}
    assert kinds == {"acquisition_error", "lidar_fault"}  # 0 points also fails stage 1


@pytest.mark.parametrize(
    "probs, message",
    [((0.5, 0.5), "shape (2,)"), ((np.nan, 0.2, 0.3, 0.5), "not finite")],
)
def test_bad_probabilities_are_reported(probs, message):
    _, (verdict,) = run([v.FrameObservation(0.0, 1000, 0.1, probs)])
    assert message in verdict.error and verdict.level is v.Level.WARN


def test_nonfinite_timestamp_is_reported():
    _, (verdict,) = run([v.FrameObservation(float("nan"), 1000, 0.1, NORMAL)])
    assert verdict.timestamp is None and "timestamp" in verdict.error
    json.loads(v.dumps(verdict))


def test_dumps_writes_nonfinite_floats_as_null():
    _, (verdict,) = run(frames([NORMAL]))
    extra = {
        "latency_ms": float("nan"),
        "nested": {"a": [1.0, float("inf"), (np.float32("nan"), np.float64(-np.inf))]},
        "scalars": [np.float32(0.5), np.int64(3), np.bool_(True)],
        "array": np.array([np.nan, 2.0]),
    }
    line = json.loads(v.dumps(verdict, **extra))  # strict JSON: no NaN or Infinity tokens
    assert line["latency_ms"] is None
    assert line["nested"] == {"a": [1.0, None, [None, None]]}
    assert line["scalars"] == [0.5, 3, True] and line["array"] == [None, 2.0]
    assert line["level"] == "OK" and line["frame"] == 0


def test_timestamps_keep_their_microseconds():
    # A real stamp (seconds since 1970) printed with 6 significant digits read 1.41507e+09.
    _, (verdict,) = run([v.FrameObservation(1_415_070_000.123456, 1000, 0.1, NORMAL)])
    values = {kv["key"]: kv["value"] for kv in v.to_diagnostic(verdict, CONFIG)["values"]}
    assert values["timestamp"] == "1415070000.123456"
    assert json.loads(v.dumps(verdict))["timestamp"] == 1_415_070_000.123456


def test_gap_noted_in_message():
    obs = frames([NORMAL]) + frames([NORMAL], start=2.0)
    _, verdicts = run(obs)
    assert "2.000 s since the previous frame" in verdicts[1].message


def test_diagnostic_status_shape_and_json():
    _, verdicts = run(frames([PARTIAL] * 3))
    diag = v.to_diagnostic(verdicts[2], CONFIG)
    assert set(diag) == {"level", "name", "message", "hardware_id", "values"}
    assert diag["level"] == 2 and diag["hardware_id"] == "lidar"
    values = {kv["key"]: kv["value"] for kv in diag["values"]}
    assert values["fault.class"] == "partial_occlusion" and values["counter.lidar"] == "3"
    assert all(isinstance(kv["value"], str) for kv in diag["values"])
    line = json.loads(v.dumps(verdicts[2], latency_ms=1.5))
    assert line["level"] == "ERROR" and line["fault"]["fault_class"] == "partial_occlusion"
    assert line["latency_ms"] == 1.5


def test_state_is_immutable_and_update_is_pure():
    state = v.init(CONFIG)
    obs = frames([PARTIAL])[0]
    s1, d1 = v.update(state, obs, CONFIG)
    s2, d2 = v.update(state, obs, CONFIG)
    assert s1 == s2 and d1 == d2 and state == v.init(CONFIG)
    with pytest.raises(AttributeError):
        s1.frame = 5


class FakePredictor:
    """The model interface the verifier uses, with fixed probabilities."""

    data = DataConfig(n_input=8)
    uses_grid = False

    def __init__(self, probs):
        self.probs = probs
        self.warm = False

    def predict_measured(self, sweep):
        assert sweep.points.shape == (8, 3)
        return np.asarray(self.probs)

    def warmup(self):
        self.warm = True


def test_verifier_class_callbacks():
    got, cleared = [], []
    ver = v.Verifier(
        FakePredictor(PARTIAL),
        CONFIG,
        on_fault=lambda f, d: got.append((f, d)),
        on_clear=lambda f, d: cleared.append(f),
    )
    xyz = np.ones((500, 3), np.float32)
    for i in range(4):
        verdict = ver.observe(xyz, 0.1 * i, duration=0.1)
    assert len(got) == 1 and got[0][0].fault_class == "partial_occlusion"
    assert verdict.level is v.Level.ERROR and ver.level is v.Level.ERROR
    ver.predictor = FakePredictor(NORMAL)
    for i in range(4, 7):
        ver.observe(xyz, 0.1 * i, duration=0.1)
    assert len(cleared) == 1 and ver.level is v.Level.OK


def test_verifier_reports_bad_array_shape():
    ver = v.Verifier(FakePredictor(NORMAL), CONFIG)
    verdict = ver.observe(np.ones((10, 4)), 0.0)
    assert verdict.level is v.Level.WARN and "(N, 3)" in verdict.error


def test_config_validation():
    with pytest.raises(ValueError, match="c_thresh"):
        v.VerifierConfig(c_thresh=1.5)
    with pytest.raises(ValueError, match="l_counter_thresh"):
        v.VerifierConfig(l_counter_thresh=-1)


def test_warmup_is_a_noop_without_a_model():
    v.Verifier(config=CONFIG).warmup()
    ver = v.Verifier(FakePredictor(NORMAL), CONFIG)
    ver.warmup()
    assert ver.predictor.warm


def test_sweep_with_an_error_is_still_counted_and_classified():
    ver = v.Verifier(FakePredictor(NORMAL), CONFIG)
    verdict = ver.observe(np.ones((500, 3), np.float32), 0.0, error="1 truncated data packet(s)")
    assert verdict.n_points == 500 and verdict.probabilities["normal"] == 0.9
    assert verdict.error == "1 truncated data packet(s)" and verdict.level is v.Level.WARN
    assert verdict.stages["point_count"]["flag"] is False


def test_point_count_threshold_is_learnt_from_the_sensors_clean_frames():
    config = v.VerifierConfig(n_thresh=100, n_thresh_fraction=0.25, reference_frames=3)
    state = v.init(config)
    # The floor until the reference is known.
    assert stages.count_threshold(state.reference, config) == 100
    for n in (40_000, 42_000, 41_000):
        state, verdict = v.update(
            state, v.FrameObservation(0.1 * state.frame, n, 0.1, NORMAL), config
        )
        assert verdict.stages["point_count"]["threshold"] == 100
    assert state.reference == (40_000, 42_000, 41_000)
    assert stages.count_threshold(state.reference, config) == 10_250  # a quarter of the median
    # A sweep that lost four fifths of its returns is now flagged; the floor would not see it.
    state, verdict = v.update(state, v.FrameObservation(0.4, 8_000, 0.1, NORMAL), config)
    assert verdict.stages["point_count"]["flag"] and verdict.level.name == "WARN"
    # A small sensor learns its own, lower reference; flagged frames never enter it.
    small = v.init(config)
    small, _ = v.update(small, v.FrameObservation(0.0, 50, 0.1, NORMAL), config)  # below the floor
    for i, n in enumerate((3_000, 3_200, 2_900), start=1):
        small, _ = v.update(small, v.FrameObservation(0.1 * i, n, 0.1, NORMAL), config)
    assert small.reference == (3_000, 3_200, 2_900)
    assert stages.count_threshold(small.reference, config) == 750
    fixed = v.VerifierConfig(n_thresh=100, reference_frames=0)
    assert stages.count_threshold(state.reference, fixed) == 100
    with pytest.raises(ValueError, match="n_thresh_fraction"):
        v.VerifierConfig(n_thresh_fraction=1.5)
