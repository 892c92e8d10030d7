"""The fleet audit (``python -m jaxfault.audit``): tables, episodes, resume, error rows, engines.

The recordings are short simulated drives written to folders of ``.npz`` sweeps (one with
dead lasers injected from its ninth frame), a simulated pcap cut inside a record, a file that
is no bag and a path that does not exist. Ray runs on one local 2-CPU session for the module.
"""

import dataclasses
import json
import os
import struct
import warnings

import numpy as np
import pyarrow.compute as pc
import pyarrow.parquet as pq
import pytest

from jaxfault import DEFAULT_MODEL
from jaxfault.audit.cli import main
from jaxfault.audit.runner import run_audit
from jaxfault.audit.tables import EPISODE_SCHEMA, FRAME_SCHEMA, EpisodeTracker, frame_row
from jaxfault.audit.worker import AuditSettings, thread_env
from jaxfault.config import DataConfig, VerifierConfig
from jaxfault.io import PointCloud, write_points

FAULT_START = 7  # the faulty drive's dead lasers, from this frame on
DRIVES = {"drive_a": (6, 1, None), "drive_b": (5, 2, None), "faulty": (13, 3, FAULT_START)}


@pytest.fixture(scope="module")
def drives(tmp_path_factory):
    """name -> (folder of .npz sweeps, frame count)."""
    from jaxfault.monitor.frames import sim_frames

    root = tmp_path_factory.mktemp("drives")
    out = {}
    for name, (count, seed, fault) in DRIVES.items():
        faults = (("channel_failure/rings", fault, None),) if fault is not None else ()
        folder = root / name
        folder.mkdir()
        for frame in sim_frames(count, seed=seed, faults=faults):
            write_points(folder / f"{frame.index:04d}.npz", PointCloud(frame.xyz, ring=frame.ring))
        out[name] = (folder, count)
    return out


@pytest.fixture(scope="module")
def ray_session():
    import ray  # the test extra installs it: CI runs the Ray path

    # A loaded 2-core machine (xdist runs other files beside this one) starts Ray's helpers
    # slowly: the raylet is given two minutes, and a start that times out is tried once more.
    options = {"num_cpus": 2, "include_dashboard": False, "logging_level": "WARNING",
               "_system_config": {"raylet_start_wait_time_s": 120}}  # fmt: skip
    with warnings.catch_warnings():  # Ray forks its helpers, then execs them: no JAX runs there
        warnings.filterwarnings("ignore", "os.fork", RuntimeWarning)
        try:
            ray.init(**options)
        except Exception as exc:  # Ray raises a bare Exception on a node start that timed out
            if "timed out" not in str(exc):
                raise
            ray.shutdown()
            ray.init(**options)
    yield ray
    ray.shutdown()


def _logs(drives, *names):
    return [str(drives[name][0]) for name in names]


def _frames(out):
    return pq.read_table(out / "frames.parquet")


@pytest.fixture(scope="module")
def shipped_local(drives, tmp_path_factory):
    """The three drives audited here with the shipped model: (out folder, summary)."""
    out = tmp_path_factory.mktemp("local")
    settings = AuditSettings(str(DEFAULT_MODEL))
    return out, _audit(_logs(drives, *DRIVES), out, settings)


def _audit(logs, out, settings, **options):
    """An audit without its report (drawn once, through the CLI: its pictures take seconds)."""
    return run_audit(logs, out, settings, progress=False, report=False, **options)


def test_tables_summary_and_an_injected_fault_as_an_episode(drives, shipped_local):
    out, summary = shipped_local
    frames = _frames(out)
    assert frames.schema.names == ["recording", *FRAME_SCHEMA.names]
    counts = {name: count for name, (_, count) in drives.items()}
    logs = _logs(drives, *DRIVES)
    # One row per frame, recording by recording in the order given, frames in order.
    expected = [log for log, n in zip(logs, counts.values(), strict=True) for _ in range(n)]
    assert frames["recording"].to_pylist() == expected
    for log, count in zip(logs, counts.values(), strict=True):
        rows = frames.filter(pc.equal(frames["recording"], log))
        assert rows["frame"].to_pylist() == list(range(count))
    probabilities = np.array([frames[f"p_{c}"].to_pylist() for c in ("normal", "channel_failure",
                              "global_occlusion", "partial_occlusion")], float)  # fmt: skip
    judged = ~np.isnan(probabilities[0])
    assert judged.sum() >= 0.9 * frames.num_rows  # the model ran on (almost) every frame
    np.testing.assert_allclose(probabilities[:, judged].sum(axis=0), 1.0, atol=1e-5)
    c_model = np.array(frames["c_model"].to_pylist(), float)
    np.testing.assert_allclose(c_model[judged], 1.0 - probabilities[0, judged], atol=1e-6)
    assert set(frames["ring_source"].to_pylist()) == {"field"}  # the .npz ring column

    totals = summary["totals"]
    assert totals["recordings"] == 3 and totals["errors"] == 0 and summary["errors"] == []
    assert totals["frames"] == frames.num_rows == sum(counts.values())
    assert sum(v for k, v in totals["levels"].items() if k != "STALE") == frames.num_rows
    assert [r["frames"] for r in summary["recordings"]] == list(counts.values())
    assert json.loads((out / "summary.json").read_text())["totals"] == totals

    # The dead lasers: one lidar fault, concluded a few frames after they died, located at
    # rings, still latched at the end; the normal drives conclude nothing.
    episodes = pq.read_table(out / "episodes.parquet")
    assert episodes.schema.names == ["recording", *EPISODE_SCHEMA.names]
    rows = episodes.to_pylist()
    assert [r["recording"] for r in rows] == [logs[2]], rows
    episode = rows[0]
    assert episode["kind"] == "lidar_fault" and episode["class"] == "channel_failure"
    assert FAULT_START <= episode["start_frame"] < episode["concluded_frame"] <= FAULT_START + 5
    assert episode["end_frame"] == counts["faulty"] - 1 and not episode["cleared"]
    assert episode["frames"] == episode["end_frame"] - episode["start_frame"] + 1
    assert episode["start_time"] == pytest.approx(0.1 * episode["start_frame"])
    assert episode["location_kind"] == "rings" and episode["rings"]
    faulty = frames.slice(counts["drive_a"] + counts["drive_b"])
    assert episode["peak_c_model"] == pytest.approx(
        max(c for c in faulty["c_model"].to_pylist()[episode["start_frame"] :] if c is not None)
    )
    levels = faulty["level"].to_pylist()
    assert levels[episode["concluded_frame"]] == "ERROR" and "ERROR" not in levels[:FAULT_START]
    assert faulty["fault_class"].to_pylist()[-1] == "channel_failure"
    assert summary["recordings"][2]["worst_frame"] >= FAULT_START


def test_an_audit_against_a_rig_shades_its_static_mask_on_the_worst_frame(tmp_path):
    from jaxfault.rig import Rig
    from jaxfault.sim import PRESETS, simulate_scan

    # A VLP-32C whose mount hides 170-230 degrees from every laser: its rig, learnt from two
    # sweeps, masks those cells; the audited drive is three other sweeps of the same unit.
    hidden = dataclasses.replace(
        PRESETS["vlp32c"], mount_block_deg=90.0, mount_block_azimuth=(200.0, 60.0)
    )
    rig = Rig.learn([simulate_scan(seed, "urban", sensor=hidden) for seed in (1, 2)])
    rig.save(tmp_path / "rig.json")
    drive = tmp_path / "drive"
    drive.mkdir()
    for i, seed in enumerate((3, 4, 5)):
        write_points(drive / f"{i:04d}.npz", simulate_scan(seed, "urban", sensor=hidden))
    settings = AuditSettings(str(DEFAULT_MODEL), rig=str(tmp_path / "rig.json"))
    summary = run_audit([str(drive)], tmp_path / "out", settings, progress=False)
    recording = summary["recordings"][0]
    grid, mask = np.array(recording["worst_grid"]), np.array(recording["worst_mask"], bool)
    np.testing.assert_array_equal(mask, rig.mask)
    assert grid.shape == mask.shape and mask.any()
    hidden_sectors = slice(18, 22)  # 180-220 degrees, inside the hidden 170-230
    assert mask[:, hidden_sectors].all()
    assert grid[:, hidden_sectors].max() < 0.05 < np.median(grid[~mask])
    page = (tmp_path / "out" / "report.html").read_text()
    assert "shaded: the rig&#x27;s static mask" in page or "shaded: the rig's static mask" in page

    # Without a rig (nor frames enough to learn one) there is no mask to shade.
    bare = run_audit([str(drive)], tmp_path / "bare", AuditSettings(str(DEFAULT_MODEL)),
                     progress=False, report=False)  # fmt: skip
    assert bare["recordings"][0]["worst_mask"] is None


# Ray Data's DataContext() warns of its own defaults (use_push_based_shuffle, use_polars, ...
# in Ray 2.61).
@pytest.mark.filterwarnings("ignore::DeprecationWarning:ray.data.context")
def test_local_and_ray_give_the_same_frame_rows(drives, shipped_local, ray_session, tmp_path):
    out, summary = shipped_local
    settings = AuditSettings(str(DEFAULT_MODEL))
    ray_summary = _audit(_logs(drives, *DRIVES), tmp_path, settings, engine="ray", workers=2)
    assert ray_summary["engine"] == "ray" and ray_summary["audited"] == 3
    local, remote = _frames(out), _frames(tmp_path)
    assert remote.drop(["latency_ms"]).equals(local.drop(["latency_ms"]))
    assert pq.read_table(tmp_path / "episodes.parquet").equals(
        pq.read_table(out / "episodes.parquet")
    )
    assert ray_summary["totals"] == summary["totals"]


def _cut_pcap(tmp_path):
    """A simulated pcap cut inside the header of a record two thirds of the way in."""
    from jaxfault.sim import simulate_sequence
    from jaxfault.sim.pcap import write_pcap
    from jaxfault.sim.sensor import HDL32E_20HZ

    frames = simulate_sequence(4, 3, "urban", sensor=HDL32E_20HZ, returns_only=False)
    whole = tmp_path / "whole.pcap"
    packets = write_pcap(whole, frames, HDL32E_20HZ, epoch=1_700_000_000.0)
    data = whole.read_bytes()
    offset = 24  # the global header, then (16-byte header, caplen bytes) records
    for _ in range(packets * 2 // 3):
        offset += 16 + struct.unpack_from("<I", data, offset + 8)[0]
    cut = tmp_path / "cut.pcap"
    cut.write_bytes(data[: offset + 5])
    return cut


def test_unreadable_recordings_give_error_rows_and_the_others_are_complete(drives, tmp_path):
    cut = _cut_pcap(tmp_path)
    not_a_bag = tmp_path / "junk.bag"
    not_a_bag.write_bytes(b"this is not a bag")
    missing = tmp_path / "missing"
    logs = [str(drives["drive_a"][0]), str(cut), str(not_a_bag), str(missing)]
    logs.append(str(drives["drive_b"][0]))
    out = tmp_path / "audit"
    # Through the user's door, on a pool of two processes.
    code = main([*logs, "--out", str(out), "--model", "none", "--no-progress", "--workers", "2"])
    assert code == 1  # done, and some recordings were not read to the end
    page = (out / "report.html").read_text()
    assert all(f'data-recording="{log}"' in page for log in logs)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["totals"]["recordings"] == 5 and summary["totals"]["errors"] == 3
    assert summary["workers"] == 2
    assert [r["status"] for r in summary["recordings"]] == ["ok", "error", "error", "error", "ok"]
    errors = {e["recording"]: e["error"] for e in summary["errors"]}
    assert set(errors) == set(logs[1:4])
    assert errors[str(cut)].startswith("after ") and "cut.pcap" in errors[str(cut)]
    assert "junk.bag" in errors[str(not_a_bag)]
    assert errors[str(missing)] == f"FileNotFoundError: {missing}: no such recording"
    frames = _frames(out)
    for log, count in ((logs[0], drives["drive_a"][1]), (logs[4], drives["drive_b"][1])):
        rows = frames.filter(pc.equal(frames["recording"], log)).to_pylist()
        assert [r["frame"] for r in rows] == list(range(count))
        assert all(r["error"] is None and r["level"] in ("OK", "WARN") for r in rows)
    for log in logs[1:4]:  # each closes with one row holding only its error
        rows = frames.filter(pc.equal(frames["recording"], log)).to_pylist()
        assert rows[-1]["error"] == errors[log] and rows[-1]["frame"] is None
        assert all(r["error"] is None and r["frame"] is not None for r in rows[:-1])
    cut_rows = summary["recordings"][1]
    assert (
        cut_rows["frames"] >= 1
        and cut_rows["frames"] == len(frames.filter(pc.equal(frames["recording"], str(cut)))) - 1
    )
    assert summary["totals"]["frames"] == sum(r["frames"] for r in summary["recordings"])


def test_a_resumed_audit_skips_what_is_done_and_redoes_a_removed_part(drives, tmp_path):
    logs = _logs(drives, "drive_a", "drive_b")
    settings = AuditSettings(None)
    first = _audit(logs, tmp_path, settings)
    parts = sorted((tmp_path / "recordings").glob("*.parquet"))
    assert first["audited"] == 2 and len(parts) == 2
    stamps = {p: p.stat().st_mtime_ns for p in parts}
    whole = _frames(tmp_path)

    again = _audit(logs, tmp_path, settings)
    assert again["audited"] == 0 and again["already_done"] == 2
    assert {p: p.stat().st_mtime_ns for p in parts} == stamps  # nothing touched
    assert _frames(tmp_path).equals(whole) and again["totals"] == first["totals"]

    parts[0].unlink()
    redone = _audit(logs, tmp_path, settings)
    assert redone["audited"] == 1 and parts[0].is_file()
    assert parts[1].stat().st_mtime_ns == stamps[parts[1]]
    assert _frames(tmp_path).drop(["latency_ms"]).equals(whole.drop(["latency_ms"]))
    assert not list((tmp_path / "recordings").glob(".*"))  # no temporary file left

    # Other thresholds are another audit: refused in one line naming the field.
    other = AuditSettings(None, VerifierConfig(l_counter_thresh=5))
    with pytest.raises(ValueError, match=r"other settings \(config.l_counter_thresh\)"):
        _audit(logs, tmp_path, other)


def test_episode_rows_follow_the_verifier_from_the_flagged_run_to_the_clear():
    from jaxfault.monitor import Verifier
    from jaxfault.monitor.frames import StreamFrame
    from jaxfault.monitor.run import steps

    class Scripted:  # the model's answers, frame by frame
        data = DataConfig(n_input=4)
        uses_grid = False
        answers = iter([0.01] * 3 + [0.95] * 4 + [0.02] * 5)

        def predict_measured(self, sweep):
            fault = next(self.answers)
            return np.array([1 - fault, fault * 0.2, fault * 0.7, fault * 0.1])

        def warmup(self):
            pass

    xyz = np.random.default_rng(0).uniform(-20, 20, (600, 3)).astype(np.float32)
    xyz[:, 2] /= 10  # within the sensor's elevations
    config = VerifierConfig(n_thresh=100, l_counter_thresh=1, clear_frames=3, occupancy=False)
    verifier = Verifier(Scripted(), config, learn_rig=0)
    tracker, rows = EpisodeTracker(), []
    frames = (StreamFrame(i, 10.0 + 0.1 * i, xyz, 0.1) for i in range(12))
    for step in steps(frames, verifier):
        rows.append(frame_row(step, verifier))
        tracker.add(rows[-1], step)
    (episode,) = tracker.rows()
    # Flags at frames 3-6; the second flag concludes (counter 2 > 1); frames 7-9 are clean
    # and the third of them clears it: it was latched from 4 to 8.
    assert (episode["start_frame"], episode["concluded_frame"]) == (3, 4)
    assert (episode["end_frame"], episode["cleared"], episode["frames"]) == (8, True, 6)
    assert episode["start_time"] == pytest.approx(10.3) and episode["end_time"] == pytest.approx(
        10.8
    )
    assert episode["class"] == "global_occlusion"
    assert episode["peak_c_model"] == pytest.approx(0.95)
    assert [r["level"] for r in rows][3:10] == ["WARN"] + ["ERROR"] * 5 + ["OK"]
    assert [r["concluded"] for r in rows].index(True) == 4 and rows[9]["cleared"]


def test_thread_limit_environment():
    assert thread_env(False) == {}
    env = thread_env(True)
    assert "--xla_cpu_multi_thread_eigen=false" in env["XLA_FLAGS"]
    assert "intra_op_parallelism_threads=1" in env["XLA_FLAGS"]
    assert env["OMP_NUM_THREADS"] == env["OPENBLAS_NUM_THREADS"] == env["MKL_NUM_THREADS"] == "1"


@pytest.mark.skipif(
    not hasattr(os, "sched_getaffinity") or len(os.sched_getaffinity(0)) < 2,
    reason="pinning two workers needs two CPUs this process may use",
)
def test_one_core_workers_pin_themselves_to_different_cpus(tmp_path):
    import subprocess
    import sys

    code = (
        "import os, sys\n"
        "from jaxfault.audit.worker import pin_to_a_free_cpu\n"
        "cpu = pin_to_a_free_cpu()\n"
        "import jax, jax.numpy as jnp\n"  # threads JAX starts after the pin keep it
        "jnp.ones(4).block_until_ready()\n"
        "tasks = os.listdir('/proc/self/task')\n"
        "pinned = all(os.sched_getaffinity(int(t)) == {cpu} for t in tasks)\n"
        "print(cpu, pinned, len(tasks), flush=True)\n"
        "sys.stdin.read()\n"  # holds its CPU until the test closes its input
    )
    env = {**os.environ, "TMPDIR": str(tmp_path)}  # this test's own CPU locks
    children = []
    try:
        for _ in range(2):
            child = subprocess.Popen(
                [sys.executable, "-c", code], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                text=True, env=env,
            )  # fmt: skip
            children.append(child)
            cpu, pinned, threads = child.stdout.readline().split()
            children[-1].cpu = int(cpu)
            assert pinned == "True" and int(threads) > 1
    finally:
        for child in children:
            child.communicate("")
    assert children[0].cpu != children[1].cpu
    assert {c.cpu for c in children} <= os.sched_getaffinity(0)


def test_cli_user_errors_are_one_line(tmp_path, capsys, monkeypatch):
    cases = [
        (["sim:x", "--out", str(tmp_path / "a")], "sim:SEED[:FRAMES]"),
        (["sim:1:2", "sim:1:2", "--out", str(tmp_path / "b")], "given twice"),
        (["sim:1:2", "--out", str(tmp_path / "c"), "--config", "nope.py"], "nope.py"),
        (["sim:1:2", "--out", str(tmp_path / "d"), "--model", str(tmp_path)], "config.json"),
    ]
    monkeypatch.setitem(__import__("sys").modules, "ray", None)  # as if Ray were not installed
    cases.append((["sim:1:2", "--out", str(tmp_path / "e"), "--engine", "ray"], "pip install"))
    for argv, message in cases:
        extra = [] if "--model" in argv else ["--model", "none"]
        assert main([*argv, *extra, "--no-progress"]) == 2, argv
        err = capsys.readouterr().err
        assert message in err and "Traceback" not in err and err.count("\n") == 1, err


def test_cli_help_needs_no_jax():
    import subprocess
    import sys

    code = (
        "import runpy, sys\n"
        "sys.argv = ['jaxfault.audit', '--help']\n"
        "try:\n"
        "    runpy.run_module('jaxfault.audit', run_name='__main__', alter_sys=True)\n"
        "except SystemExit as exit:\n"
        "    assert exit.code in (0, None)\n"
        "print('jax' in sys.modules)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert (
        out.stdout.startswith("usage: python -m jaxfault.audit ") and "LOG [LOG ...]" in out.stdout
    )
    assert out.stdout.strip().splitlines()[-1] == "False", out.stdout[-500:] + out.stderr
