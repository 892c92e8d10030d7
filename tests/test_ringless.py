"""Sweeps without a ring field in the user's hands: the stream passes a file's ring field
through (its verdict equals ``predict_cloud``), a ring-less drive raises no false alarm, and the
one-file check says where the rings came from."""

import json
import shutil

import numpy as np
import pytest
from conftest import REALDATA

from jaxfault import CLASSES, check
from jaxfault.io import is_scan_file, read_points, write_points
from jaxfault.monitor import Verifier, VerifierConfig
from jaxfault.monitor.frames import directory_frames
from jaxfault.predict import DEFAULT_MODEL, load_predictor
from jaxfault.rings import ring_accuracy


@pytest.fixture(scope="module")
def shipped():
    return load_predictor(DEFAULT_MODEL)


def _real_sweeps():
    if not REALDATA.is_dir():
        return [pytest.param(None, marks=pytest.mark.skip(reason=f"no real sweeps at {REALDATA}"))]
    return sorted(p.name for p in REALDATA.iterdir() if is_scan_file(p))


@pytest.mark.parametrize("name", _real_sweeps())
def test_stream_directory_verdict_equals_predict_cloud(shipped, name, tmp_path):
    shutil.copy(REALDATA / name, tmp_path / name)
    frame = next(directory_frames(str(tmp_path)))
    cloud = read_points(REALDATA / name)
    assert (frame.ring is None) == (cloud.ring is None)
    verifier = Verifier(shipped, VerifierConfig(n_thresh=0))
    verdict = verifier.observe(frame.xyz, frame.timestamp, ring=frame.ring)
    expected = shipped.predict_cloud(cloud)
    if verifier.last_rings.trusted:
        got = [verdict.probabilities[name] for name in CLASSES]
        np.testing.assert_allclose(got, expected, atol=1e-5)
    else:  # rings not recovered: the model does not judge
        assert verdict.probabilities is None


@pytest.mark.parametrize("name", _real_sweeps())
def test_ringless_stream_keeps_judging_once_the_layout_is_learnt(shipped, name):
    """The same ring-less sweep, frame after frame: the first frames (while the layout is
    learnt) are judged exactly as predict_sweep judges the sweep; later ones follow the
    learnt layout, stay as sure, give rings as right as a fresh recovery (against the file's
    ring field, where it has one) and the model's probabilities within 0.01."""
    cloud = read_points(REALDATA / name)
    xyz = cloud.xyz
    alone = shipped.measure(xyz).rings
    verifier = Verifier(shipped, VerifierConfig(n_thresh=0))
    expected = shipped.predict_sweep(xyz)[0]
    for frame in range(5):  # the layout is learnt from the first three
        verdict = verifier.observe(xyz, frame * 0.1)
        rings = verifier.last_rings
        assert rings.trusted == alone.trusted, (frame, rings)
        if alone.trusted:
            got = [verdict.probabilities[c] for c in CLASSES]
            atol = 1e-5 if frame < verifier.rings.learn else 0.01
            np.testing.assert_allclose(got, expected, atol=atol, err_msg=f"frame {frame}")
        if cloud.ring is not None and frame >= verifier.rings.learn:
            fresh = ring_accuracy(alone.ring, cloud.ring)
            assert ring_accuracy(rings.ring, cloud.ring) >= fresh - 0.03, (frame, fresh)
    assert frame == 4 and (verifier.rings.layout is not None) == alone.trusted


def test_ringless_kitti_pseudo_stream_raises_no_false_alarm(shipped):
    """A KITTI sweep (xyz only) turning slowly, a few returns dropped per frame: the rings
    keep their ids from frame to frame and no fault is concluded."""
    if not REALDATA.is_dir():
        pytest.skip(f"no real sweeps at {REALDATA}")
    xyz = read_points(REALDATA / "kitti_hdl64e.bin").xyz
    rng = np.random.default_rng(0)
    verifier = Verifier(shipped)
    for frame in range(14):
        angle = np.radians(0.5 * frame)
        turn = np.array([[np.cos(angle), -np.sin(angle), 0], [np.sin(angle), np.cos(angle), 0],
                         [0, 0, 1]])  # fmt: skip
        keep = rng.random(len(xyz)) > 0.01
        verdict = verifier.observe((xyz[keep] @ turn.T).astype(np.float32), frame * 0.1)
        assert verifier.last_rings.n_rings == 64, verifier.last_rings.describe()
        occupancy = verdict.stages.get("occupancy") or {}
        assert not (occupancy.get("detail") or {}).get("dead_rings"), occupancy
        assert not verdict.faults, verdict.message


def test_check_cli_prints_verdict_rings_and_sensor(tmp_path, capsys):
    if not REALDATA.is_dir():
        pytest.skip(f"no real sweeps at {REALDATA}")
    path = REALDATA / "nuscenes_hdl32e.pcd.bin"
    assert check.main([str(path), "--drop-ring"]) == 0
    text = capsys.readouterr().out
    assert "NORMAL" in text and "(firing blocks)" in text and "sensor: HDL-32E" in text
    assert check.main([str(path), "--json"]) == 0
    row = json.loads(capsys.readouterr().out)
    assert row["verdict"] == "normal" and row["rings"]["source"] == "field"
    assert set(row["probabilities"]) == {"normal", "channel_failure", "global_occlusion",
                                         "partial_occlusion"}  # fmt: skip


def test_check_cli_names_bad_files_and_noise(tmp_path, capsys):
    broken = tmp_path / "broken.bin"
    broken.write_bytes(b"\x00" * 7)
    noise = tmp_path / "noise.npy"
    rng = np.random.default_rng(0)
    from jaxfault.io import PointCloud

    write_points(noise, PointCloud(xyz=(rng.normal(size=(5000, 3)) * 10).astype(np.float32)))
    assert check.main([str(broken), str(noise)]) == 1
    text = capsys.readouterr().out
    assert "broken.bin: UNREADABLE" in text
    assert "noise.npy: NOT JUDGED" in text and "not trusted" in text


def test_a_closed_verifier_has_no_model_thread_and_observes_again(shipped):
    """close() waits for the point half in flight and stops the model's thread (the stream
    calls it at its end); observing again after it gives the same verdict."""
    import threading

    from jaxfault.sim import simulate_scan

    xyz = simulate_scan(3, "urban").xyz
    before = set(threading.enumerate())  # other tests' verifiers may keep theirs
    verifier = Verifier(shipped, VerifierConfig(n_thresh=0))
    first = verifier.observe(xyz, 0.0).probabilities
    assert shipped.has_point_half  # else the verifier starts no thread and this tests nothing
    mine = [t for t in threading.enumerate() if t not in before]
    mine = [t for t in mine if t.name.startswith("jaxfault-model")]
    assert mine
    verifier.close()
    assert not any(t.is_alive() for t in mine)
    again = verifier.observe(xyz, 0.1).probabilities
    np.testing.assert_allclose(list(again.values()), list(first.values()), atol=1e-6)
    verifier.close()
    verifier.close()  # twice: nothing left to wait for
