"""The recording formats fleets keep, read by the frame readers: MCAP ROS 2 bags, Velodyne
packets in bags (``velodyne_msgs/VelodyneScan``), Ouster pcaps with their metadata JSON.

Each recording is written here from known sweeps and must give back the same points and
rings; the Ouster reader is also held to a real capture (``ouster_os1_128.pcap``, whose first
sweep is ``ouster_os1_128.npz``). A cut or corrupt file of each format gives one line that
names the file.
"""

import json
import struct

import dpkt
import numpy as np
import pytest
from scipy.spatial import cKDTree

from jaxfault.monitor.frames import pcap_frames, rosbag_frames
from jaxfault.ouster import read_metadata
from jaxfault.ros import VELODYNE_SCAN, typestore
from jaxfault.sim import simulate_sequence
from jaxfault.sim.pcap import encode_packets, write_pcap
from jaxfault.sim.sensor import HDL32E_20HZ

# --- MCAP ROS 2 bags of PointCloud2 ---------------------------------------------------------

# A Velodyne driver's layout: x y z intensity (float32), ring (uint16), time (float32).
_VELODYNE_POINT = np.dtype(
    {"names": ["x", "y", "z", "intensity", "ring", "time"],
     "formats": ["<f4", "<f4", "<f4", "<f4", "<u2", "<f4"],
     "offsets": [0, 4, 8, 12, 16, 18], "itemsize": 22}
)  # fmt: skip
_PF = {"<f4": 7, "<u2": 4}


def _sweeps(count=3, n=500):
    rng = np.random.default_rng(4)
    out = []
    for _ in range(count):
        xyz = rng.uniform(-30, 30, (n, 3)).astype(np.float32)
        out.append((xyz, rng.integers(0, 32, n).astype(np.int32)))
    return out


def _cloud(ts, xyz, ring, stamp):
    types = ts.types
    records = np.zeros(len(xyz), _VELODYNE_POINT)
    for axis, name in enumerate("xyz"):
        records[name] = xyz[:, axis]
    records["ring"], records["time"] = ring, np.linspace(0.0, 0.1, len(xyz))
    fields = [
        types["sensor_msgs/msg/PointField"](
            name=name, offset=_VELODYNE_POINT.fields[name][1], count=1,
            datatype=_PF[_VELODYNE_POINT.fields[name][0].str],
        )
        for name in _VELODYNE_POINT.names
    ]  # fmt: skip
    header = types["std_msgs/msg/Header"](
        stamp=types["builtin_interfaces/msg/Time"](sec=int(stamp), nanosec=int(stamp % 1 * 1e9)),
        frame_id="velodyne",
    )
    return types["sensor_msgs/msg/PointCloud2"](
        header=header, height=1, width=len(xyz), fields=fields, is_bigendian=False,
        point_step=_VELODYNE_POINT.itemsize, row_step=_VELODYNE_POINT.itemsize * len(xyz),
        data=records.view(np.uint8).reshape(-1), is_dense=True,
    )  # fmt: skip


def _write_ros2(path, msgtype, messages, *, mcap, topic="/points"):
    """A ROS 2 bag: MCAP storage (with the definitions, version 9), or SQLite3 without them
    (version 8), so that the reader's own type store must know the type."""
    from rosbags.rosbag2 import StoragePlugin, Writer

    ts = typestore()
    plugin = StoragePlugin.MCAP if mcap else StoragePlugin.SQLITE3
    with Writer(path, version=9 if mcap else 8, storage_plugin=plugin) as writer:
        conn = writer.add_connection(topic, msgtype, typestore=ts)
        for i, msg in enumerate(messages):
            writer.write(conn, int((50 + i) * 1e9), ts.serialize_cdr(msg, msgtype))


def test_mcap_bag_of_pointcloud2_round_trips_points_rings_and_times(tmp_path):
    ts = typestore()
    sweeps = _sweeps()
    stamps = [7.1, 7.2, 7.3]
    messages = [_cloud(ts, xyz, ring, s) for (xyz, ring), s in zip(sweeps, stamps, strict=True)]
    path = tmp_path / "drive"
    _write_ros2(path, "sensor_msgs/msg/PointCloud2", messages, mcap=True)
    (storage,) = path.glob("*.mcap")
    for source in (path, storage):  # the bag folder, and the bare .mcap file
        frames = list(rosbag_frames(str(source)))
        assert len(frames) == 3
        for frame, (xyz, ring), stamp in zip(frames, sweeps, stamps, strict=True):
            assert frame.error is None
            np.testing.assert_array_equal(frame.xyz, xyz)
            np.testing.assert_array_equal(frame.ring, ring)
            assert frame.timestamp == pytest.approx(stamp)
            assert frame.duration == pytest.approx(0.1)


def test_truncated_mcap_gives_one_line_naming_the_file(tmp_path):
    ts = typestore()
    messages = [_cloud(ts, xyz, ring, 1.0 + i) for i, (xyz, ring) in enumerate(_sweeps(4))]
    _write_ros2(tmp_path / "drive", "sensor_msgs/msg/PointCloud2", messages, mcap=True)
    (storage,) = (tmp_path / "drive").glob("*.mcap")
    data = storage.read_bytes()
    for keep in (len(data) // 2, 40):  # cut inside the messages; cut inside the header
        cut = tmp_path / f"cut{keep}.mcap"
        cut.write_bytes(data[:keep])
        with pytest.raises(ValueError, match=f"{cut.name}.*(truncated|cannot open)") as info:
            list(rosbag_frames(str(cut)))
        assert "\n" not in str(info.value)


# --- velodyne_msgs/VelodyneScan in bags ------------------------------------------------------


def _scan_messages(ts, frames):
    """One VelodyneScan per sweep, from the project's own packet writer: a packet goes with
    the sweep of its first firing."""
    Packet, Scan = ts.types["velodyne_msgs/msg/VelodynePacket"], ts.types[VELODYNE_SCAN]
    Time, Header = ts.types["builtin_interfaces/msg/Time"], ts.types["std_msgs/msg/Header"]
    per_sweep = HDL32E_20HZ.firings_per_rev
    groups = {}
    for k, (stamp, payload) in enumerate(encode_packets(frames, HDL32E_20HZ)):
        time = Time(sec=int(stamp), nanosec=int(round(stamp % 1 * 1e9)))
        packet = Packet(stamp=time, data=np.frombuffer(payload, np.uint8).copy())
        groups.setdefault(k * 12 // per_sweep, []).append(packet)
    extra = {"seq": 0} if "seq" in Header.__dataclass_fields__ else {}  # ROS 1's header
    return [
        Scan(header=Header(stamp=packets[-1].stamp, frame_id="velodyne", **extra), packets=packets)
        for _, packets in sorted(groups.items())
    ]


def _joined(frames):
    frames = list(frames)
    return np.concatenate([f.xyz for f in frames]), np.concatenate([f.ring for f in frames])


def _sorted(xyz, ring):
    """Returns as rows (x, y, z, ring) in one order, to compare sweeps cut differently."""
    rows = np.column_stack([xyz.astype(np.float64), ring])
    return rows[np.lexsort(rows.T[::-1])]


@pytest.fixture(scope="module")
def packet_drive():
    return list(simulate_sequence(3, 3, "urban", sensor=HDL32E_20HZ, returns_only=False))


@pytest.mark.parametrize("kind", ["ros1", "ros2-sqlite", "ros2-mcap"])
def test_velodyne_scan_bag_round_trips_points_and_rings(tmp_path, packet_drive, kind):
    ts = typestore(ros1=kind == "ros1")
    messages = _scan_messages(ts, packet_drive)
    if kind == "ros1":
        from rosbags.rosbag1 import Writer

        path = tmp_path / "drive.bag"
        with Writer(path) as writer:
            conn = writer.add_connection("/velodyne_packets", VELODYNE_SCAN, typestore=ts)
            for i, msg in enumerate(messages):
                writer.write(conn, int((10 + i) * 1e9), ts.serialize_ros1(msg, VELODYNE_SCAN))
    else:
        path = tmp_path / "drive"
        _write_ros2(path, VELODYNE_SCAN, messages, mcap=kind == "ros2-mcap")
    frames = list(rosbag_frames(str(path)))
    assert len(frames) == len(messages) == 3
    assert all(f.error is None for f in frames)
    # The same packets in a pcap give the same returns, exactly (one decoder, other cuts).
    write_pcap(tmp_path / "drive.pcap", packet_drive, HDL32E_20HZ)
    decoded, rings = (np.concatenate([getattr(f, a) for f in frames]) for a in ("xyz", "ring"))
    np.testing.assert_array_equal(
        _sorted(decoded, rings), _sorted(*_joined(pcap_frames(str(tmp_path / "drive.pcap"))))
    )
    # And the source's returns: each on its ring, within the decoder's calibration of the
    # simulator's beams (under 1 % of the range); every return but the last partial packet's.
    source = [f.cloud for f in packet_drive]
    xyz = np.concatenate([c.xyz for c in source])
    hit = np.linalg.norm(xyz, axis=1) > 0
    distance, nearest = cKDTree(xyz[hit]).query(decoded)
    assert np.quantile(distance / np.linalg.norm(decoded, axis=1), 0.99) < 0.01
    np.testing.assert_array_equal(np.concatenate([c.ring for c in source])[hit][nearest], rings)
    assert hit.sum() - 12 * 32 <= len(decoded) <= hit.sum()
    for frame, msg in zip(frames, messages, strict=True):
        stamp = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
        assert frame.timestamp == pytest.approx(stamp)
        assert 0.0 < frame.duration < 0.06  # one 20 Hz sweep


def test_velodyne_scan_bag_with_a_cut_message_and_a_cut_file(tmp_path, packet_drive):
    from rosbags.rosbag2 import StoragePlugin, Writer

    ts = typestore()
    path = tmp_path / "drive"
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        conn = writer.add_connection("/velodyne_packets", VELODYNE_SCAN, typestore=ts)
        for i, msg in enumerate(_scan_messages(ts, packet_drive)):
            raw = ts.serialize_cdr(msg, VELODYNE_SCAN)
            writer.write(conn, int((10 + i) * 1e9), raw[:5000] if i == 1 else raw)
    frames = list(rosbag_frames(str(path)))
    assert [f.error is None for f in frames] == [True, False, True]
    assert frames[1].xyz is None and "message cannot be decoded" in frames[1].error
    (storage,) = path.glob("*.mcap")
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(storage.read_bytes()[: storage.stat().st_size * 2 // 3])
    with pytest.raises(
        ValueError, match="cut.mcap: (cannot open the bag|truncated or corrupt bag)"
    ):
        list(rosbag_frames(str(cut)))


# --- Ouster pcap + metadata JSON -------------------------------------------------------------


def test_real_ouster_capture_gives_the_published_sweep(realdata, tmp_path):
    frames = list(pcap_frames(str(realdata / "ouster_os1_128.pcap")))  # its JSON lies beside
    assert len(frames) == 3 and all(f.error is None for f in frames)
    assert all("1024/1024 columns" in f.origin for f in frames)
    truth = np.load(realdata / "ouster_os1_128.npz")
    first = frames[0]
    assert len(first.xyz) == len(truth["xyz"])
    distance, nearest = cKDTree(truth["xyz"]).query(first.xyz)
    assert distance.max() < 1e-4  # the same points, to float32 rounding
    assert len(np.unique(nearest)) == len(nearest)
    np.testing.assert_array_equal(first.ring, truth["ring"][nearest])
    assert first.duration == pytest.approx(0.1, abs=0.001)  # 1024x10: 10 Hz
    np.testing.assert_allclose(np.diff([f.timestamp for f in frames]), 0.1, atol=0.001)
    # The same packets in a pcapng file, the metadata given from elsewhere: the same sweeps.
    with (
        open(realdata / "ouster_os1_128.pcap", "rb") as fh,
        open(tmp_path / "c.pcapng", "wb") as out,
    ):
        writer = dpkt.pcapng.Writer(out)
        for stamp, buf in dpkt.pcap.Reader(fh):
            writer.writepkt(buf, ts=stamp)
    meta = realdata / "ouster_os1_128.json"
    again = list(pcap_frames(str(tmp_path / "c.pcapng"), metadata=str(meta)))
    np.testing.assert_array_equal(again[2].xyz, frames[2].xyz)
    np.testing.assert_array_equal(again[2].ring, frames[2].ring)


def test_real_ouster_capture_cut_short_or_with_broken_metadata(realdata, tmp_path):
    data = (realdata / "ouster_os1_128.pcap").read_bytes()
    meta = str(realdata / "ouster_os1_128.json")
    cut = tmp_path / "cut.pcap"
    cut.write_bytes(data[:-100])  # the last record's data cut short
    frames = list(pcap_frames(str(cut), metadata=meta))
    assert frames[-1].error == "1 truncated lidar packet(s)"
    cut.write_bytes(data[: len(data) - 8490 - 5])  # cut inside a record header
    with pytest.raises(ValueError, match="cut.pcap: truncated or corrupt capture after"):
        list(pcap_frames(str(cut), metadata=meta))
    broken = tmp_path / "cut.json"
    broken.write_text((realdata / "ouster_os1_128.json").read_text()[:3000])
    with pytest.raises(ValueError, match="cut.json: cannot read the Ouster metadata JSON"):
        list(pcap_frames(str(cut)))  # the broken JSON beside it is taken as Ouster's, and named


def _tiny_metadata(profile, nested):
    """An 8-beam, 32-column sensor whose beams start on the lidar axis (no offset) and whose
    lidar frame is the sensor frame, so each point lies at its range along its beam."""
    altitude = [10.0, 7.0, 4.0, 1.0, -2.0, -5.0, -8.0, -11.0]
    azimuth = [3.0, -1.0, 2.0, -3.0, 1.0, -2.0, 0.5, -0.5]
    fmt = {"columns_per_frame": 32, "columns_per_packet": 16, "pixels_per_column": 8,
           "column_window": [0, 31], "udp_profile_lidar": profile}  # fmt: skip
    identity = np.eye(4).reshape(-1).tolist()
    if not nested:
        return {"beam_altitude_angles": altitude, "beam_azimuth_angles": azimuth,
                "lidar_origin_to_beam_origin_mm": 0.0, "lidar_to_sensor_transform": identity,
                "data_format": fmt, "udp_port_lidar": 7502, "prod_line": "OS-T-8"}  # fmt: skip
    return {"sensor_info": {"prod_line": "OS-T-8"}, "lidar_data_format": fmt,
            "config_params": {"udp_port_lidar": 7502, "udp_profile_lidar": profile},
            "beam_intrinsics": {"beam_altitude_angles": altitude, "beam_azimuth_angles": azimuth,
                                "lidar_origin_to_beam_origin_mm": 0.0,
                                "beam_to_lidar_transform": identity},
            "lidar_intrinsics": {"lidar_to_sensor_transform": identity}}  # fmt: skip


def _ouster_packet(profile, frame_id, first_column, stamp_ns, ranges_mm):
    """One lidar packet of 16 columns; `ranges_mm` (16, returns, 8), in the profile's units
    (two returns for the dual profile, one for the others)."""
    columns = []
    for c, column in enumerate(ranges_mm):
        measurement, stamp = first_column + c, stamp_ns + c * 1000
        if profile == "RNG19_RFL8_SIG16_NIR16_DUAL":  # both returns' range words, then the rest
            head = struct.pack("<QHH", stamp, measurement, 1)
            pixels = b"".join(
                struct.pack("<IIHHHH", int(a) | 7 << 24, int(b) | 5 << 24, 8, 6, 9, 0)
                for a, b in column.T
            )
            columns.append(head + pixels)
            continue
        column = column[0]
        if profile == "LEGACY":
            head = struct.pack("<QHHI", stamp, measurement, frame_id, 0)
            pixels = b"".join(struct.pack("<IHHHH", int(r), 7, 8, 9, 0) for r in column)
            columns.append(head + pixels + b"\xff" * 4)
        elif profile == "RNG15_RFL8_NIR8":
            head = struct.pack("<QHH", stamp, measurement, 1)
            columns.append(head + b"".join(struct.pack("<HBB", int(r) // 8, 7, 8) for r in column))
        else:  # RNG19_RFL8_SIG16_NIR16
            head = struct.pack("<QHH", stamp, measurement, 1)
            pixels = b"".join(struct.pack("<IHHHH", int(r) | 7 << 24, 8, 9, 0, 0) for r in column)
            columns.append(head + pixels)
    body = b"".join(columns)
    if profile == "LEGACY":
        return body
    return struct.pack("<HH", 1, frame_id) + bytes(28) + body + bytes(32)


def _fragments(payload, ident, mtu=1500):
    """Ethernet frames of one UDP datagram, split into IPv4 fragments as a wire capture has."""
    udp = struct.pack(">HHHH", 7502, 7502, 8 + len(payload), 0) + payload
    step = (mtu - 20) // 8 * 8
    out = []
    for start in range(0, len(udp), step):
        ip = dpkt.ip.IP(src=bytes([10, 0, 0, 2]), dst=bytes([10, 0, 0, 1]), p=17, id=ident)
        ip.mf, ip.offset = int(start + step < len(udp)), start // 8
        ip.data = udp[start : start + step]
        ip.len = 20 + len(ip.data)
        eth = dpkt.ethernet.Ethernet(dst=b"\xff" * 6, src=b"\x02" * 6, type=0x0800, data=ip)
        out.append(bytes(eth))
    return out


@pytest.mark.parametrize(
    "profile,nested",
    [("LEGACY", False), ("RNG19_RFL8_SIG16_NIR16", True), ("RNG15_RFL8_NIR8", False),
     ("RNG19_RFL8_SIG16_NIR16_DUAL", True)],
)  # fmt: skip
def test_tiny_ouster_capture_round_trips_points_and_rings(tmp_path, profile, nested):
    meta_path = tmp_path / "tiny.json"
    meta_path.write_text(json.dumps(_tiny_metadata(profile, nested)))
    meta = read_metadata(meta_path)
    rng = np.random.default_rng(5)
    # Two sweeps; ranges in 8 mm steps (what every profile stores exactly); a few no-returns,
    # and for the dual profile a second return behind the first on about a third of the pixels.
    returns = 2 if profile.endswith("_DUAL") else 1
    ranges = rng.integers(100, 5000, (2, 32, returns, 8)) * 8
    ranges[rng.random(ranges.shape) < 0.1] = 0
    if returns == 2:
        second = (rng.random((2, 32, 8)) < 0.35) & (ranges[:, :, 0] > 0)
        ranges[:, :, 1] = np.where(second, ranges[:, :, 0] + 4000, 0)
    with open(tmp_path / "tiny.pcap", "wb") as fh:
        writer = dpkt.pcap.Writer(fh)
        for sweep in range(2):
            for half in range(2):
                payload = _ouster_packet(
                    profile, 40 + sweep, 16 * half, 10**9 * sweep + 16_000 * half,
                    ranges[sweep, 16 * half : 16 * half + 16],
                )  # fmt: skip
                assert len(payload) == meta.packet_size
                for piece in _fragments(payload, ident=4 * sweep + half):
                    writer.writepkt(piece, ts=100.0 + 0.1 * sweep + 0.05 * half)
    frames = list(pcap_frames(str(tmp_path / "tiny.pcap")))
    assert len(frames) == 2 and all(f.error is None for f in frames)
    altitude, azimuth = np.asarray(meta.altitude_deg), np.asarray(meta.azimuth_deg)
    for sweep, frame in enumerate(frames):
        column, _, beam = np.nonzero(ranges[sweep])  # column by column, return by return
        r = ranges[sweep][np.nonzero(ranges[sweep])] / 1000.0
        angle = np.deg2rad(360.0 * (1 - column / 32) - azimuth[beam])
        up = np.deg2rad(altitude[beam])
        truth = np.stack(
            [r * np.cos(up) * np.cos(angle), r * np.cos(up) * np.sin(angle), r * np.sin(up)], -1
        )
        np.testing.assert_allclose(frame.xyz, truth, atol=1e-4)
        np.testing.assert_array_equal(frame.ring, 7 - beam)  # beam 7 is the lowest
        assert frame.timestamp == pytest.approx(100.05 + 0.1 * sweep)
        assert frame.duration == pytest.approx(31e-6)


def test_velodyne_pcap_cut_inside_a_record_header_names_the_file(tmp_path, packet_drive):
    write_pcap(tmp_path / "drive.pcap", packet_drive, HDL32E_20HZ)
    data = (tmp_path / "drive.pcap").read_bytes()
    cut = tmp_path / "cut.pcap"
    cut.write_bytes(data[: 24 + 100 * (16 + 1248) + 7])  # 100 whole records, then 7 bytes
    frames = []
    with pytest.raises(ValueError, match=r"cut.pcap: truncated or corrupt capture after 100 "):
        frames.extend(pcap_frames(str(cut)))
    assert len(frames) == 1 and frames[0].error is None  # the sweep before the cut came through


# --- one reading layer: training's recording source ------------------------------------------


def test_training_reads_a_recording_through_the_frame_readers(realdata, tmp_path):
    from jaxfault.sources import SourceConfig, iter_scans, list_scans, load_scan

    config = SourceConfig(kind="recording", path=str(realdata / "ouster_os1_128.pcap"))
    ids = list_scans(config)
    assert ids == [f"ouster_os1_128.pcap/{i:06d}" for i in range(3)]
    frames = list(pcap_frames(config.path))
    skipped = []
    scans = list(iter_scans(config, [ids[2], ids[0], "ouster_os1_128.pcap/000009"], skipped))
    assert [s for s, _ in scans] == [ids[2], ids[0]]
    for (_, cloud), frame in zip(scans, (frames[2], frames[0]), strict=True):
        np.testing.assert_array_equal(cloud.xyz, frame.xyz)
        np.testing.assert_array_equal(cloud.ring, frame.ring)
    assert [s.scan_id for s in skipped] == ["ouster_os1_128.pcap/000009"]
    np.testing.assert_array_equal(load_scan(config, ids[1]).xyz, frames[1].xyz)
    with pytest.raises(ValueError, match="recording source needs a path"):
        SourceConfig(kind="recording")
    (tmp_path / "notes.txt").write_text("x")
    with pytest.raises(ValueError, match="notes.txt: not a recording"):
        list_scans(SourceConfig(kind="recording", path=str(tmp_path / "notes.txt")))


def test_captures_with_vlan_tags_or_linux_cooked_headers_give_the_same_datagrams(
    realdata, tmp_path
):
    from jaxfault.udp import udp_datagrams

    with open(realdata / "ouster_os1_128.pcap", "rb") as fh:
        records = list(dpkt.pcap.Reader(fh))[:5]
    plain = tmp_path / "plain.pcap"
    tagged, cooked = tmp_path / "vlan.pcap", tmp_path / "sll.pcap"
    with open(plain, "wb") as a, open(tagged, "wb") as b, open(cooked, "wb") as c:
        writers = [
            dpkt.pcap.Writer(a), dpkt.pcap.Writer(b),
            dpkt.pcap.Writer(c, linktype=dpkt.pcap.DLT_LINUX_SLL),
        ]  # fmt: skip
        sll = struct.pack(">HHH8sH", 0, 1, 6, b"\x02" * 6 + b"\0\0", 0x0800)
        for stamp, buf in records:
            writers[0].writepkt(buf, ts=stamp)
            writers[1].writepkt(buf[:12] + b"\x81\x00\x00\x05" + buf[12:], ts=stamp)  # 802.1Q
            writers[2].writepkt(sll + buf[14:], ts=stamp)
    expected = list(udp_datagrams(str(plain)))
    assert len(expected) == 5
    assert list(udp_datagrams(str(tagged))) == expected
    assert list(udp_datagrams(str(cooked))) == expected
