"""Stream sources (directory, ROS1/ROS2 bags, HDL-32E pcap, simulated drive) and the CLI.

The bags and the pcap are built here from simulated sweeps: bags with the ``rosbags`` writers,
the pcap with :mod:`jaxfault.sim.pcap`, so no external data is needed.
"""

import io
import json
import types

import numpy as np
import pytest
from scipy.spatial import cKDTree

from jaxfault.config import DataConfig
from jaxfault.io import PointCloud, PointCloudError, write_points
from jaxfault.monitor import Verifier, VerifierConfig
from jaxfault.monitor.cli import main
from jaxfault.monitor.frames import (
    StreamFrame,
    directory_frames,
    pcap_frames,
    pointcloud2_xyz,
    rosbag_frames,
    sim_frames,
)
from jaxfault.monitor.inject import inject_faults, parse_fault
from jaxfault.monitor.run import run_stream
from jaxfault.sim import simulate_scan, simulate_sequence
from jaxfault.sim.pcap import write_pcap
from jaxfault.sim.sensor import HDL32E_20HZ

SMALL = VerifierConfig(n_thresh=100, l_counter_thresh=1, t_counter_thresh=1, clear_frames=2)


def small_cloud(seed, n=300):
    rng = np.random.default_rng(seed)
    xyz = rng.uniform(-20, 20, (n, 3)).astype(np.float32)
    xyz[:, 2] = rng.uniform(-2, 2, n)
    return xyz


def small_file(path, seed, n=300):
    write_points(path, PointCloud(small_cloud(seed, n)))


# --- directory ----------------------------------------------------------------------------


def test_directory_frames_with_side_file_and_a_broken_file(tmp_path):
    for i in range(3):
        small_file(tmp_path / f"{i:03d}.bin", i)
    (tmp_path / "003.bin").write_bytes(b"\x00" * 10)  # not a whole number of records
    (tmp_path / "004.npy").write_bytes(b"")
    (tmp_path / "times.txt").write_text("# stamp duration\n0.0 0.1\n0.1\n0.2 0.3\n0.3\n0.4\n")
    frames = list(directory_frames(str(tmp_path)))
    assert [f.index for f in frames] == [0, 1, 2, 3, 4]
    assert [f.timestamp for f in frames] == [0.0, 0.1, 0.2, 0.3, 0.4]
    assert frames[0].duration == 0.1 and frames[1].duration is None
    np.testing.assert_array_equal(frames[1].xyz, small_cloud(1))
    assert frames[3].xyz is None and "003.bin" in frames[3].origin and frames[3].error
    assert frames[4].xyz is None and frames[4].error


def test_directory_frames_rate_and_bad_side_file(tmp_path):
    for i in range(2):
        small_file(tmp_path / f"{i}.bin", i)
    frames = list(directory_frames(str(tmp_path), rate=20.0))
    assert [f.timestamp for f in frames] == [0.0, 0.05]
    (tmp_path / "t.txt").write_text("0.0\n")
    with pytest.raises(ValueError, match="1 timestamps for 2 scans"):
        list(directory_frames(str(tmp_path), timestamps=str(tmp_path / "t.txt")))
    (tmp_path / "t.txt").write_text("0.0\nabc\n")
    with pytest.raises(ValueError, match="t.txt:2"):
        list(directory_frames(str(tmp_path), timestamps=str(tmp_path / "t.txt")))


# --- ROS bags ----------------------------------------------------------------------------


def _typestore(ros1):
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)


def _cloud_msg(ts, xyz, stamp, *, fields=("x", "y", "z", "time"), step=16, data=None):
    PointField = ts.types["sensor_msgs/msg/PointField"]
    Header = ts.types["std_msgs/msg/Header"]
    Time = ts.types["builtin_interfaces/msg/Time"]
    Cloud = ts.types["sensor_msgs/msg/PointCloud2"]
    n = len(xyz)
    if data is None:
        records = np.zeros((n, 4), np.float32)
        records[:, :3] = xyz
        records[:, 3] = np.linspace(0.0, 0.05, n) if n else []
        data = records.view(np.uint8).reshape(-1)
    time = Time(sec=int(stamp), nanosec=int(round(stamp % 1 * 1e9)))
    extra = {"seq": 0} if "seq" in Header.__dataclass_fields__ else {}
    header = Header(stamp=time, frame_id="velodyne", **extra)
    pf = [PointField(name=nm, offset=4 * i, datatype=7, count=1) for i, nm in enumerate(fields)]
    return Cloud(
        header=header, height=1, width=n, fields=pf, is_bigendian=False, point_step=step,
        row_step=step * n, data=data, is_dense=True,
    )  # fmt: skip


def _write_bag(path, ros1, messages, topic="/velodyne_points"):
    ts = _typestore(ros1)
    msgtype = "sensor_msgs/msg/PointCloud2"
    if ros1:
        from rosbags.rosbag1 import Writer

        writer = Writer(path)
    else:
        from rosbags.rosbag2 import Writer

        writer = Writer(path, version=8)
    with writer:
        conn = writer.add_connection(topic, msgtype, typestore=ts)
        for i, msg in enumerate(messages):
            cut = isinstance(msg, tuple)  # (message, bytes to keep): a truncated message
            msg, keep = msg if cut else (msg, None)
            raw = ts.serialize_ros1(msg, msgtype) if ros1 else ts.serialize_cdr(msg, msgtype)
            writer.write(conn, int((100 + i) * 1e9), raw[:keep])


@pytest.mark.parametrize("ros1", [True, False], ids=["ros1", "ros2"])
def test_rosbag_frames(tmp_path, ros1):
    ts = _typestore(ros1)
    good = [small_cloud(i) for i in range(2)]
    messages = [
        _cloud_msg(ts, good[0], 5.25),
        _cloud_msg(ts, good[1], 5.35),
        _cloud_msg(ts, good[1], 5.45, fields=("x", "y", "intensity", "time")),  # no z
        _cloud_msg(ts, good[1], 5.55, data=np.zeros(40, np.uint8)),  # truncated data
        _cloud_msg(ts, good[1][:0], 5.65),  # empty sweep
        _cloud_msg(ts, good[0], 5.75),
        (_cloud_msg(ts, good[0], 5.85), 30),  # cut inside the header
    ]
    path = tmp_path / ("drive.bag" if ros1 else "drive")
    _write_bag(path, ros1, messages)
    frames = list(rosbag_frames(str(path)))
    assert len(frames) == 7
    stamps = [f.timestamp for f in frames]
    np.testing.assert_allclose(stamps[:6], [5.25, 5.35, 5.45, 5.55, 5.65, 5.75])
    assert stamps[6] == pytest.approx(106.0)  # the bag's time: the header could not be read
    assert frames[6].xyz is None and "cannot be decoded" in frames[6].error
    np.testing.assert_array_equal(frames[0].xyz, good[0])
    assert frames[0].duration == pytest.approx(0.05)
    assert frames[2].xyz is None and "lacks field(s) z" in frames[2].error
    assert frames[3].xyz is None and "needs 4800" in frames[3].error
    assert frames[4].error == "empty sweep (no points)" and len(frames[4].xyz) == 0
    assert frames[5].error is None
    with pytest.raises(ValueError, match="no PointCloud2 topic '/other'"):
        list(rosbag_frames(str(path), topic="/other"))


def test_rosbag_not_a_bag(tmp_path):
    (tmp_path / "x.bag").write_bytes(b"not a bag")
    with pytest.raises(ValueError, match="cannot open the bag"):
        list(rosbag_frames(str(tmp_path / "x.bag")))


def _fields(*specs):
    return [types.SimpleNamespace(name=n, offset=o, datatype=d, count=1) for n, o, d in specs]


def _msg(fields, n=2, step=12, data=None, height=1):
    data = np.zeros(step * n, np.uint8) if data is None else data
    return types.SimpleNamespace(
        fields=fields, width=n // height, height=height, point_step=step,
        row_step=step * n // height, data=data, is_bigendian=False,
    )  # fmt: skip


def test_pointcloud2_errors_and_layouts():
    xyz_f = _fields(("x", 0, 7), ("y", 4, 7), ("z", 8, 7))
    with pytest.raises(PointCloudError, match="unknown datatype 9"):
        pointcloud2_xyz(_msg(_fields(("x", 0, 9), ("y", 4, 7), ("z", 8, 7))))
    with pytest.raises(PointCloudError, match="ends beyond point_step 8"):
        pointcloud2_xyz(_msg(xyz_f, step=8))
    with pytest.raises(PointCloudError, match="not a float"):
        pointcloud2_xyz(_msg(_fields(("x", 0, 7), ("y", 4, 7), ("z", 8, 5))))
    # Big-endian float64 organised cloud (2 rows) with NaN placeholders and a ns time field.
    rec = np.dtype([("x", ">f8"), ("y", ">f8"), ("z", ">f8"), ("t", ">u4")])
    values = np.zeros(4, rec)
    values["x"] = [1, 2, np.nan, 4]
    values["z"] = [0.5, 0.5, 0.5, -1]
    values["t"] = [0, 1_000, 2_000, 40_000_000]
    fields = _fields(("x", 0, 8), ("y", 8, 8), ("z", 16, 8), ("t", 24, 6))
    msg = _msg(fields, n=4, step=28, data=values.view(np.uint8).reshape(-1), height=2)
    msg.is_bigendian = True
    xyz, duration = pointcloud2_xyz(msg)
    np.testing.assert_array_equal(xyz[:, 0], [1, 2, 4])
    assert duration == pytest.approx(0.04)


# --- pcap ---------------------------------------------------------------------------------


def test_pcap_frames_roundtrip_and_truncated_packet(tmp_path):
    frames = simulate_sequence(3, 3, "urban", sensor=HDL32E_20HZ, returns_only=False)
    path = tmp_path / "drive.pcap"
    packets = write_pcap(path, frames, HDL32E_20HZ, epoch=1_700_000_000.0)
    assert packets == 3 * 1084 // 12
    decoded = list(pcap_frames(str(path)))
    assert len(decoded) >= 2
    first = decoded[0]
    assert first.error is None
    assert first.duration == pytest.approx(0.05, abs=0.002)
    assert first.timestamp == pytest.approx(1_700_000_000.05, abs=0.002)
    original = frames[0].cloud.xyz[np.linalg.norm(frames[0].cloud.xyz, axis=1) > 0]
    distance, _ = cKDTree(original).query(first.xyz)
    assert np.median(distance) < 0.03  # same geometry, up to 2 mm quantisation and calibration
    assert abs(len(first.xyz) - len(original)) < 0.02 * len(original)

    # Truncate one data packet of the second sweep: that sweep says so, the stream goes on.
    import dpkt

    with open(path, "rb") as fh:
        records = list(dpkt.pcap.Reader(fh))
    broken = tmp_path / "broken.pcap"
    with open(broken, "wb") as fh:
        writer = dpkt.pcap.Writer(fh)
        for i, (stamp, buf) in enumerate(records):
            if i == 120:
                eth = dpkt.ethernet.Ethernet(buf)
                eth.data.data.data = eth.data.data.data[:600]
                buf = bytes(eth)
            writer.writepkt(buf, ts=stamp)
    again = list(pcap_frames(str(broken)))
    assert len(again) == len(decoded)
    assert again[0].error is None and "1 truncated data packet(s)" in again[1].error
    assert len(again[1].xyz) < len(decoded[1].xyz)


def test_real_vlp16_pcap_decodes_with_rings_and_raises_no_alarm(realdata, tmp_path, capsys):
    path = realdata / "vlp16_veloview.pcap"
    frames = list(pcap_frames(str(path), sensor="vlp16"))
    assert len(frames) >= 50
    whole = [f for f in frames if f.error is None and len(f.xyz) > 10_000]
    assert len(whole) >= 49
    assert all(f.ring is not None and set(np.unique(f.ring)) <= set(range(16)) for f in whole)
    assert whole[1].duration == pytest.approx(0.05, abs=0.005)  # 20 Hz
    with pytest.raises(ValueError, match="pcap.s sensor"):
        list(pcap_frames(str(path), sensor="hdl99"))
    # The shipped model through the CLI: a real normal recording raises no fault.
    out = tmp_path / "lines.jsonl"
    args = ["--source", "pcap", "--path", str(path), "--sensor", "vlp16"]
    assert main([*args, "--output", str(out)]) == 0
    summary = json.loads(out.read_text().splitlines()[-1])["summary"]
    assert summary["frames"] >= 50 and summary["faults"] == [], summary["faults"]
    assert summary["levels"]["ERROR"] == 0


def test_pcap_not_a_pcap(tmp_path):
    path = tmp_path / "x.pcap"
    path.write_bytes(b"not a pcap at all")
    with pytest.raises(ValueError, match="not a pcap"):
        list(pcap_frames(str(path)))


# --- simulated drive ----------------------------------------------------------------------


def test_sim_frames_faults_and_determinism():
    faults = (parse_fault("global_occlusion@2:4"),)
    a = list(sim_frames(5, faults=faults, seed=3, rotation_hz=20.0, segment=3))
    b = list(sim_frames(5, faults=faults, seed=3, rotation_hz=20.0, segment=3))
    assert [f.label for f in a] == ["normal", "normal"] + ["global_occlusion"] * 2 + ["normal"]
    assert [f.index for f in a] == list(range(5))
    np.testing.assert_allclose([f.timestamp for f in a], np.arange(5) * 0.05)
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x.xyz, y.xyz)
    assert len(a[2].xyz) < 0.75 * len(a[1].xyz)
    assert a[0].origin == "sim/urban/3" and a[3].origin == "sim/urban/4"


@pytest.mark.parametrize(
    "spec",
    ["partial@3", "global_occlusion", "global_occlusion@x", "channel_failure/pixels@3",
     "global_occlusion/rings@3"],
)  # fmt: skip
def test_parse_fault_errors(spec):
    with pytest.raises(ValueError):
        parse_fault(spec)


def test_faults_are_injected_into_any_source_with_their_parameters():
    assert parse_fault("channel_failure/rings@10") == ("channel_failure/rings", 10, None)
    frames = list(sim_frames(4, seed=2, rotation_hz=20.0))
    faults = (parse_fault("channel_failure/rings@2"),)
    injected = list(inject_faults(iter(frames), faults, seed=5))
    assert [f.label for f in injected] == ["normal", "normal", "channel_failure", "channel_failure"]
    assert injected[0].fault is None and injected[1].xyz is frames[1].xyz
    dead = np.flatnonzero(injected[2].fault["dropped_rings"])
    assert dead.size and np.array_equal(dead, np.flatnonzero(injected[3].fault["dropped_rings"]))
    assert not np.isin(injected[2].ring, dead).any() and np.isin(frames[2].ring, dead).any()
    broken = StreamFrame(7, 0.7, None, error="unreadable")
    assert list(inject_faults([broken], faults)) == [broken]


@pytest.mark.parametrize(
    "fault", ["channel_failure/rings", "channel_failure/clusters", "global_occlusion",
              "partial_occlusion"],
)  # fmt: skip
def test_real_vlp16_pcap_with_a_fault_from_frame_10_is_concluded_and_located(
    realdata, tmp_path, fault
):
    path = str(realdata / "vlp16_veloview.pcap")
    out = tmp_path / "lines.jsonl"
    argv = ["--source", "pcap", "--path", path, "--sensor", "vlp16", "--fault",
            f"{fault}@10", "--output", str(out)]  # fmt: skip
    assert main(argv) == 0
    summary = json.loads(out.read_text().splitlines()[-1])["summary"]
    (onset,) = summary["onsets"]
    assert onset["onset"] == 10 and onset["frames_to_alarm"] <= 5, onset
    (concluded,) = [f for f in summary["faults"] if f["kind"] == "lidar_fault"]
    truth = next(f for f in inject_faults(
        pcap_frames(path, sensor="vlp16"), (parse_fault(f"{fault}@10"),)
    ) if f.fault is not None).fault  # fmt: skip
    location = concluded["location"]
    if fault == "channel_failure/rings":
        assert location["rings"] == np.flatnonzero(truth["dropped_rings"]).tolist()
    elif fault == "global_occlusion":
        assert location["kind"] == "whole_sweep"
    elif fault == "partial_occlusion":
        k = truth["n_sectors"]
        centres = np.asarray(truth["centre_deg"][:k])
        for start, end in location["azimuth_deg"]:
            middle = (start + ((end - start) % 360 or 360) / 2) % 360
            offset = np.abs((centres - middle + 180) % 360 - 180)
            assert np.any(offset <= ((end - start) % 360 + np.asarray(truth["width_deg"][:k])) / 2)


def test_boolean_verifier_options_on_the_command_line(tmp_path):
    out = tmp_path / "lines.jsonl"
    argv = ["--source", "sim", "--frames", "3", "--model", "none", "--occupancy", "false",
            "--output", str(out)]  # fmt: skip
    assert main(argv) == 0
    line = json.loads(out.read_text().splitlines()[0])
    assert line["stages"]["occupancy"]["flag"] is None
    with pytest.raises(SystemExit):
        main(["--source", "sim", "--occupancy", "maybe"])


# --- detector loop and CLI -----------------------------------------------------------------


def test_run_stream_counts_onsets_and_stale(tmp_path):
    class Fixed:
        data = DataConfig(n_input=4)
        uses_grid = False

        def __init__(self):
            self.probs = np.array([[0.9, 0.05, 0.03, 0.02]])

        def predict_measured(self, sweep):
            return self.probs[0]

        def warmup(self):
            pass

    predictor = Fixed()
    xyz = small_cloud(0)

    def frames():
        for i in range(8):
            label = "partial_occlusion" if 3 <= i < 6 else "normal"
            fault = [0.1, 0.1, 0.1, 0.7]
            predictor.probs = np.array([fault if label != "normal" else [0.9, 0.05, 0.03, 0.02]])
            stamp = 0.1 * i + (1.0 if i == 7 else 0.0)  # a gap before the last frame
            yield StreamFrame(i, stamp, xyz, 0.1, label=label)

    out = io.StringIO()
    summary = run_stream(frames(), Verifier(predictor, SMALL), out=out)
    lines = [json.loads(line) for line in out.getvalue().splitlines()]
    assert summary["frames"] == 8 and summary["levels"]["STALE"] == 1
    assert [line["level"] for line in lines].count("STALE") == 1
    assert summary["onsets"] == [
        {
            "fault_class": "partial_occlusion",
            "onset": 3,
            "length": 3,
            "alarm": 4,
            "early": False,
            "frames_to_alarm": 2,
        }
    ]
    assert summary["alarms_on_normal_frames"] == 0
    assert all("latency_ms" in line for line in lines if line["level"] != "STALE")


def test_cli_directory_without_model(tmp_path, capsys):
    for i in range(3):
        small_file(tmp_path / f"{i}.bin", i, n=50 if i == 2 else 300)
    code = main(
        ["--source", "directory", "--path", str(tmp_path), "--model", "none", "--n-thresh", "100"]
    )
    assert code == 0
    lines = [json.loads(line) for line in capsys.readouterr().out.splitlines()]
    assert [line.get("level") for line in lines[:3]] == ["OK", "OK", "WARN"]
    assert "too few points (50 < 100)" in lines[2]["message"]
    assert lines[-1]["summary"]["frames"] == 3


def test_cli_reports_bad_arguments(tmp_path, capsys):
    assert main(["--source", "pcap", "--model", "none"]) == 2
    assert "needs --path" in capsys.readouterr().err
    assert main(["--source", "sim", "--model", "none", "--c-thresh", "2"]) == 2
    assert "c_thresh" in capsys.readouterr().err


def test_cli_sim_with_shipped_model_diagnostics(capsys):
    code = main(
        ["--source", "sim", "--frames", "3", "--rotation-hz", "20", "--diagnostic", "--seed", "1"]
    )
    assert code == 0
    lines = [json.loads(line) for line in capsys.readouterr().out.splitlines()]
    assert len(lines) == 4
    for diag in lines[:3]:
        assert set(diag) == {"level", "name", "message", "hardware_id", "values"}
        keys = {kv["key"] for kv in diag["values"]}
        assert {"p.normal", "model_confidence.value", "counter.lidar"} <= keys
    assert lines[-1]["summary"]["frames"] == 3


def test_simulated_sweep_passes_default_count_threshold():
    from jaxfault.sweep import measure

    for hz, sensor in ((20, HDL32E_20HZ),):
        cloud = simulate_scan(0, "highway", sensor=sensor)
        sweep = measure(cloud.xyz, cloud.ring, DataConfig(), cells=False)
        assert sweep.n_points > VerifierConfig().n_thresh, hz


def test_cli_user_errors_are_one_line_and_exit_2(tmp_path, capsys):
    small_file(tmp_path / "a.bin", 0)
    cases = [
        (["--source", "directory", "--path", str(tmp_path), "--rate", "0"], "--rate"),
        (["--source", "sim", "--fault", "partial_occlusion@5:2"], "START < STOP"),
        (["--source", "directory", "--path", str(tmp_path / "a.bin")], "is a file"),
    ]
    for argv, message in cases:
        assert main([*argv, "--model", "none"]) == 2
        err = capsys.readouterr().err
        assert message in err and "Traceback" not in err and err.count("\n") == 1


def test_cli_reads_a_verifier_config_file_and_flags_override_it(tmp_path):
    config = tmp_path / "front.py"
    config.write_text(
        "from jaxfault.config import VerifierConfig\n\n"
        "def get_config():\n"
        "    return VerifierConfig(hardware_id='front_lidar', name='front')\n"
    )
    out = tmp_path / "out.jsonl"
    argv = ["--source", "sim", "--frames", "2", "--model", "none", "--diagnostic"]
    argv += ["--config", str(config), "--name", "front lidar", "--output", str(out)]
    assert main(argv) == 0
    lines = [json.loads(line) for line in out.read_text().splitlines()]
    assert {(d["hardware_id"], d["name"]) for d in lines[:-1]} == {("front_lidar", "front lidar")}
    not_a_config = tmp_path / "notes.py"
    not_a_config.write_text("def get_config():\n    return 3\n")
    assert main(["--source", "sim", "--model", "none", "--config", str(not_a_config)]) == 2


@pytest.mark.parametrize("module", ["jaxfault.stream", "jaxfault.monitor", "jaxfault.export"])
def test_cli_help_needs_no_jax(module):
    import subprocess
    import sys

    code = (
        "import runpy, sys\n"
        f"sys.argv = ['{module}', '--help']\n"
        "try:\n"
        f"    runpy.run_module('{module}', run_name='__main__', alter_sys=True)\n"
        "except SystemExit as exit:\n"
        "    assert exit.code in (0, None)\n"
        "print('jax' in sys.modules)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip().splitlines()[-1] == "False", out.stdout[-500:] + out.stderr


def test_the_monitor_and_its_alias_name_themselves_in_their_usage(capsys):
    import subprocess
    import sys

    from jaxfault.monitor.cli import main

    with pytest.raises(SystemExit):
        main(["--help"])
    assert capsys.readouterr().out.startswith("usage: python -m jaxfault.monitor ")
    alias = subprocess.run(
        [sys.executable, "-m", "jaxfault.stream", "--help"], capture_output=True, text=True
    )
    assert alias.returncode == 0 and alias.stdout.startswith("usage: python -m jaxfault.stream ")
