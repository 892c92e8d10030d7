"""The verifier's stages: the temporal occupancy stage, fault location, and composition."""

import dataclasses
import json

import numpy as np
import pytest

from jaxfault import monitor as v
from jaxfault.grid import RingCells
from jaxfault.monitor import stages, to_diagnostic

CONFIG = v.VerifierConfig()
NORMAL = (0.97, 0.01, 0.01, 0.01)
R, S, SLOTS = 32, 36, 30  # rings, sectors, firing slots per ring and sector


def analyse(occupancy, baseline=None):
    baseline = np.ones((R, S)) if baseline is None else baseline
    return stages.analyse_occupancy(np.asarray(occupancy, float), baseline, CONFIG)


def test_an_unchanged_sweep_and_sky_from_the_top_down_are_not_flagged():
    assert not analyse(np.ones((R, S)))["flag"]
    # A building ends: its sectors lose the upper ten rings (open sky), the ground stays.
    occupancy = np.ones((R, S))
    occupancy[22:, 0:10] = 0.0
    assert not analyse(occupancy)["flag"]
    # Small random losses everywhere (dropout) are not a fault either.
    noisy = np.random.default_rng(0).uniform(0.9, 1.0, (R, S))
    assert not analyse(noisy)["flag"]


def test_dead_rings_are_found_and_named():
    occupancy = np.ones((R, S))
    occupancy[[3, 10, 11]] = 0.0
    found = analyse(occupancy)
    assert found["flag"] and found["dead_rings"] == [3, 10, 11]
    assert found["fault_class"] == "channel_failure"
    assert found["location"] == {"kind": "rings", "rings": [3, 10, 11]}
    assert not found["azimuth_deg"] and not found["whole_sweep"]


def test_a_top_ring_is_dead_when_it_falls_silent_at_once_not_when_it_fades():
    baseline = np.zeros((R, S))
    baseline[:, :] = 1.0
    baseline[R - 3 :, 12:] = 0.0  # the upper rings see a truck or buildings on one side only
    occupancy = baseline.copy()
    occupancy[R - 3 :] = 0.0
    # Between two sweeps: dead.
    found = stages.analyse_occupancy(occupancy, baseline, CONFIG, previous=baseline)
    assert found["dead_rings"] == [R - 3, R - 2, R - 1]
    # Already half gone in the last clean sweep (the truck drives off): sky, not a fault.
    fading = baseline.copy()
    fading[R - 3 :, 4:] = 0.0
    assert not stages.analyse_occupancy(occupancy, baseline, CONFIG, previous=fading)["flag"]
    # Only the odd return in the baseline (under two sectors' worth): nothing to judge.
    sparse = np.ones((R, S))
    sparse[R - 1, 1:] = 0.0
    quiet = sparse.copy()
    quiet[R - 1] = 0.0
    assert not stages.analyse_occupancy(quiet, sparse, CONFIG, previous=sparse)["flag"]


def test_blocked_sectors_become_azimuth_ranges():
    occupancy = np.ones((R, S))
    occupancy[:, 5:9] = 0.2  # 50-90 degrees, every ring
    occupancy[:16, 20:23] = 0.0  # 200-230: the ground within some radius, the upper rings live
    found = analyse(occupancy)
    assert found["fault_class"] == "partial_occlusion" and found["dead_rings"] == []
    assert found["azimuth_deg"] == [[50.0, 90.0], [200.0, 230.0]]
    assert found["location"] == {"kind": "sectors", "azimuth_deg": [[50.0, 90.0], [200.0, 230.0]]}


def test_a_blocked_range_across_zero_wraps():
    occupancy = np.ones((R, S))
    occupancy[:, [35, 0, 1]] = 0.0
    assert analyse(occupancy)["azimuth_deg"] == [[350.0, 20.0]]


def test_a_thinned_sweep_is_the_whole_sweep():
    occupancy = np.random.default_rng(1).uniform(0.55, 0.65, (R, S))
    found = analyse(occupancy)
    assert found["whole_sweep"] and found["fault_class"] == "global_occlusion"
    assert found["location"] == {"kind": "whole_sweep"} and found["azimuth_deg"] == []
    assert found["lost"] == pytest.approx(0.4, abs=0.02)


def test_cells_the_baseline_never_filled_are_not_judged():
    baseline = np.ones((R, S))
    baseline[:, 10:20] = 0.3  # open sky or far range there: not reliable
    occupancy = baseline.copy()
    occupancy[:, 10:20] = 0.0
    assert not analyse(occupancy, baseline)["flag"]


# --- the stage inside the verifier ---------------------------------------------------------


def cells(dead=(), thin=1.0, sectors=()):
    """Returns per ring and sector of a synthetic sweep: every slot back, times `thin`, with
    `dead` rings and blocked `sectors` empty."""
    counts = np.full((R, S), float(SLOTS)) * thin
    counts[list(dead)] = 0.0
    counts[:, list(sectors)] = 0.0
    zero = np.zeros((R, S))
    return RingCells(counts, zero, zero, zero, SLOTS * S, R)


def observe(state, i, sweep, probs=NORMAL, config=CONFIG, hz=10.0):
    obs = v.FrameObservation(i / hz, 50_000, 1 / hz, probs, None, sweep)
    return v.update(state, obs, config)


def drive(sweeps, probs=NORMAL, config=CONFIG):
    state, verdicts = v.init(config), []
    for i, sweep in enumerate(sweeps):
        state, verdict = observe(state, i, sweep, probs, config)
        verdicts.append(verdict)
    return state, verdicts


def test_dead_rings_are_concluded_and_located_by_the_occupancy_stage_alone():
    _, verdicts = drive([cells()] * 10 + [cells(dead=(4, 7))] * 5)
    flags = [d.stages["occupancy"]["flag"] for d in verdicts]
    assert flags[:5] == [None] * 5  # no baseline yet
    assert flags[5:10] == [False] * 5 and flags[10:] == [True] * 5
    (fault,) = verdicts[13].new_faults  # the fourth flagged frame (l_counter_thresh 3)
    assert fault.fault_class == "channel_failure"
    assert fault.location == {"kind": "rings", "rings": [4, 7]}
    assert "rings 4, 7" in fault.message
    assert verdicts[10].level is v.Level.WARN and "returns missing" in verdicts[10].message
    # The model saw nothing (p(normal) 0.97): the occupancy stage's vote names the class.
    assert verdicts[13].stages["model_confidence"]["flag"] is False


def test_location_reaches_the_diagnostic_and_the_json_line():
    _, verdicts = drive([cells()] * 10 + [cells(sectors=(12, 13, 14))] * 4)
    fault = verdicts[-1].faults[0]
    assert fault.location == {"kind": "sectors", "azimuth_deg": [[120.0, 150.0]]}
    values = {kv["key"]: kv["value"] for kv in to_diagnostic(verdicts[-1])["values"]}
    assert values["fault.blockage_range_deg"] == "120,150"
    assert values["fault.location"] == "azimuth 120-150 deg"
    assert values["fault.class"] == "partial_occlusion"
    line = json.loads(v.dumps(verdicts[-1]))
    assert line["fault"]["location"]["azimuth_deg"] == [[120.0, 150.0]]
    assert line["stages"]["occupancy"]["detail"]["azimuth_deg"] == [[120.0, 150.0]]
    _, thinned = drive([cells()] * 10 + [cells(thin=0.6)] * 4)
    values = {kv["key"]: kv["value"] for kv in to_diagnostic(thinned[-1])["values"]}
    assert values["fault.location"] == "whole sweep" and values["fault.class"] == "global_occlusion"


def test_a_fault_from_the_first_frame_is_left_to_the_model():
    faulty = (0.02, 0.9, 0.04, 0.04)
    _, verdicts = drive([cells(dead=(4, 7))] * 6, probs=faulty)
    assert all(d.stages["occupancy"]["flag"] is None for d in verdicts[:5])
    (fault,) = verdicts[3].new_faults
    assert fault.fault_class == "channel_failure" and fault.location is None
    # ...and the faulty frames never become the occupancy baseline.
    state, _ = drive([cells(dead=(4, 7))] * 6, probs=faulty)
    assert state.stage("occupancy").history == ()


def test_flagged_and_latched_frames_do_not_enter_the_baseline():
    state, _ = drive([cells()] * 10 + [cells(dead=(4,))] * 6)
    history = state.stage("occupancy").history
    assert len(history) == CONFIG.occupancy_frames
    assert all(np.all(h[4] == 1.0) for h in history)  # ring 4 still live in every one


def test_an_old_baseline_is_dropped_and_learnt_again():
    state, _ = drive([cells()] * 10)
    later = 10 + CONFIG.occupancy_max_age_s * 10 + 5  # frame index at 10 Hz, past the max age
    state, verdict = observe(state, later, cells(dead=(4,)))
    assert verdict.stages["occupancy"]["flag"] is None
    assert len(state.stage("occupancy").history) == 1


def test_a_different_sensor_rate_restarts_the_baseline():
    state, _ = drive([cells()] * 10)
    sweep = cells()
    faster = dataclasses.replace(sweep, firings=sweep.firings // 2, counts=sweep.counts / 2)
    state, verdict = observe(state, 10, faster)
    assert verdict.stages["occupancy"]["flag"] is None
    assert state.stage("occupancy").firings == faster.firings


def test_occupancy_stage_off_runs_the_papers_three_stages():
    off = dataclasses.replace(CONFIG, occupancy=False)
    _, verdicts = drive([cells()] * 10 + [cells(dead=(4, 7))] * 5, config=off)
    assert all(d.stages["occupancy"]["flag"] is None for d in verdicts)
    assert all(not d.faults for d in verdicts)


def test_the_core_stays_pure_with_the_occupancy_state():
    state, _ = drive([cells()] * 8)
    obs = v.FrameObservation(0.8, 50_000, 0.1, NORMAL, None, cells(dead=(2,)))
    a, da = v.update(state, obs, CONFIG)
    b, db = v.update(state, obs, CONFIG)
    assert v.dumps(da) == v.dumps(db)
    assert len(state.stage("occupancy").history) == 8  # the input state is untouched
    with pytest.raises(ValueError):
        state.stage("occupancy").history[0][0, 0] = 0.0  # read-only arrays


def test_a_new_stage_is_one_entry_in_the_list(monkeypatch):
    def always(state, frame, config):
        return state + 1, stages.StageResult(True, state, 0, votes=(0.0, 0.0, 1.0))

    extra = stages.Stage("always_flags", lambda config: 0, always)
    monkeypatch.setattr(stages, "STAGES", (*stages.STAGES, extra))
    state, verdicts = drive([None] * 4)
    assert verdicts[0].stages["always_flags"] == {"flag": True, "value": 0, "threshold": 0}
    assert state.stage("always_flags") == 4
    assert verdicts[3].new_faults[0].fault_class == "partial_occlusion"


def test_config_checks_the_occupancy_fields():
    with pytest.raises(ValueError, match="occupancy_sector_drop"):
        v.VerifierConfig(occupancy_sector_drop=0.0)
    with pytest.raises(ValueError, match="occupancy_min_frames"):
        v.VerifierConfig(occupancy_min_frames=20)


# --- on simulated drives of every sensor preset ----------------------------------------------


@pytest.mark.parametrize("preset", ["hdl32e", "vlp16", "vlp32c", "hdl64e", "os1_64", "os1_128"])
def test_every_preset_holds_when_normal_and_locates_dead_rings(preset):
    """Twenty 20 Hz sweeps of an urban drive with traffic, dead lasers from frame 12 (no model:
    the occupancy stage alone). Rings come from the sweep's ring field, then from the preset's
    elevation table as for data without one."""
    from jaxfault.monitor.frames import sim_frames
    from jaxfault.monitor.inject import parse_fault
    from jaxfault.sim import PRESETS

    faults = (parse_fault("channel_failure/rings@12"),)
    frames = list(sim_frames(20, faults=faults, seed=3, rotation_hz=20.0, sensor=preset))
    dead = np.flatnonzero(frames[-1].fault["dropped_rings"]).tolist()
    for use_ring in (True, False):
        verifier = v.Verifier(None, CONFIG, elevations_deg=PRESETS[preset].elevations_deg)
        verdicts = [
            verifier.observe(f.xyz, f.index / 20.0, ring=f.ring if use_ring else None)
            for f in frames
        ]
        flags = [d.stages["occupancy"]["flag"] for d in verdicts]
        assert flags[5:12] == [False] * 7, (preset, use_ring, flags)
        assert all(flags[12:]), (preset, use_ring, flags)
        (fault,) = [f for d in verdicts for f in d.new_faults]
        assert fault.frame == 15 and fault.fault_class == "channel_failure"
        # Every reported ring is dead; a dead ring that returned nothing before may go unseen.
        assert set(fault.location["rings"]) <= set(dead) and fault.location["rings"], preset


def test_a_dirty_window_on_a_dual_return_unit_is_the_whole_sweep():
    """A dual-return unit reports every firing twice: removing 40 % of its returns empties
    only 16 % of its firings. The stage judges returns per firing of the unit's return mode,
    so the thinning is seen as what it is."""
    from jaxfault.sim import HDL32E_20HZ, simulate_sequence

    dual = dataclasses.replace(HDL32E_20HZ, returns=2)
    frames = simulate_sequence(4, 18, "urban", sensor=dual)
    rng = np.random.default_rng(0)
    verifier = v.Verifier(None, CONFIG)
    verdicts = []
    for i, frame in enumerate(frames):
        cloud = frame.cloud
        if i >= 12:
            cloud = cloud.select(rng.random(len(cloud)) > 0.4)
        verdicts.append(verifier.observe(cloud, frame.timestamp))
    flags = [d.stages["occupancy"]["flag"] for d in verdicts]
    assert flags[5:12] == [False] * 7 and all(flags[12:]), flags
    (fault,) = [f for d in verdicts for f in d.new_faults]
    assert fault.fault_class == "global_occlusion" and fault.location["kind"] == "whole_sweep"


def test_observe_takes_a_point_cloud_with_its_rings_and_time():
    from jaxfault.sim import HDL32E_20HZ, simulate_sequence

    frames = simulate_sequence(2, 8, "rural", sensor=HDL32E_20HZ)
    by_cloud, by_array = v.Verifier(None, CONFIG), v.Verifier(None, CONFIG)
    for f in frames:
        a = by_cloud.observe(f.cloud, f.timestamp)
        b = by_array.observe(f.cloud.xyz, f.timestamp, ring=f.cloud.ring, duration=0.05)
        assert a.stages["acquisition_time"]["value"] == pytest.approx(0.05, abs=0.001)
        assert a.stages["occupancy"] == b.stages["occupancy"]


def test_a_fault_only_the_occupancy_stage_sees_stays_latched():
    # 60 faulty frames (6 s at 10 Hz, past occupancy_max_age_s): still latched at the end.
    _, verdicts = drive([cells()] * 10 + [cells(dead=(4, 7))] * 60)
    assert all(d.level is v.Level.ERROR for d in verdicts[13:])
    assert verdicts[-1].stages["occupancy"]["flag"] is True
    # Repaired: clean frames against the old baseline clear it.
    _, verdicts = drive([cells()] * 10 + [cells(dead=(4,))] * 30 + [cells()] * 12)
    assert verdicts[-1].level is v.Level.OK and verdicts[-3].cleared
