"""Readers and writers: real-scan round trips and every malformed-input case."""

import numpy as np
import pytest

from jaxfault.io import PointCloud, PointCloudError, infer_format, read_points, write_points


def _assert_same(a: PointCloud, b: PointCloud, fields=("intensity", "ring", "time")):
    np.testing.assert_array_equal(a.xyz, b.xyz)
    for name in fields:
        x, y = getattr(a, name), getattr(b, name)
        assert (x is None) == (y is None), name
        if x is not None:
            np.testing.assert_array_equal(x, y, err_msg=name)


def test_nuscenes_real_sweep(realdata):
    cloud = read_points(realdata / "nuscenes_hdl32e.pcd.bin")
    assert len(cloud) == 34_688
    assert cloud.ring.dtype == np.int32
    assert set(np.unique(cloud.ring)) == set(range(32))
    assert np.bincount(cloud.ring).tolist() == [1084] * 32
    assert cloud.xyz.dtype == np.float32 and cloud.intensity.shape == (34_688,)
    assert cloud.num_dropped == 0
    # No-returns at the origin (the package's convention): the points on the sensor's path.
    # Every other point is as stored, the ego roof's returns within 0.5 m (rings 0-6) included.
    raw = np.fromfile(realdata / "nuscenes_hdl32e.pcd.bin", "<f4").reshape(-1, 5)
    at_origin = np.all(cloud.xyz == 0, axis=1)
    assert at_origin.sum() == 4_393
    np.testing.assert_array_equal(cloud.xyz[~at_origin], raw[~at_origin, :3])
    roof = ~at_origin & (np.linalg.norm(cloud.xyz, axis=1) < 0.5)
    assert roof.sum() == 803 and set(np.unique(cloud.ring[roof])) == set(range(7))


def _nuscenes_file(path, xyz, intensity, ring):
    records = np.column_stack(np.broadcast_arrays(*xyz.T, intensity, ring)).astype("<f4")
    records.tofile(path)
    return records


def test_nuscenes_near_real_return_is_kept(realdata, tmp_path):
    raw = np.fromfile(realdata / "nuscenes_hdl32e.pcd.bin", "<f4").reshape(-1, 5)
    near = np.array([0.21, 0.12, -0.18], np.float32)  # 0.30 m, a low beam's direction
    records = np.concatenate([raw, [[*near, 40.0, 5.0]]]).astype("<f4")
    records.tofile(tmp_path / "x.pcd.bin")
    cloud = read_points(tmp_path / "x.pcd.bin")
    np.testing.assert_array_equal(cloud.xyz[-1], near)
    assert cloud.intensity[-1] == 40.0 and cloud.ring[-1] == 5
    assert np.all(cloud.xyz == 0, axis=1).sum() == 4_393  # the placeholders still recognised


def test_nuscenes_format_from_another_sensor_keeps_its_near_returns(tmp_path):
    # A sweep with many returns within 0.5 m, some repeated exactly (dual returns), in every
    # direction: no sensor path, nothing moved.
    rng = np.random.default_rng(0)
    direction = rng.normal(size=(3_000, 3))
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    distance = np.concatenate([rng.uniform(0.2, 0.5, 40), rng.uniform(0.5, 20.0, 2_960)])
    xyz = direction * distance[:, None]
    xyz[100:110] = xyz[:10]
    records = _nuscenes_file(
        tmp_path / "x.pcd.bin", xyz, rng.integers(0, 256, 3_000), rng.integers(0, 32, 3_000)
    )
    cloud = read_points(tmp_path / "x.pcd.bin")
    np.testing.assert_array_equal(cloud.xyz, records[:, :3])


def test_nuscenes_placeholders_on_a_turning_path(tmp_path):
    # Firings of 4 lasers over a 0.45 m arc of 17 m radius (1.5 mm from its chord) ending at the
    # origin; 2 lasers of each firing miss, the other 2 hit at 5-10 m.
    rng = np.random.default_rng(1)
    firings = 1_000
    arc = np.linspace(0.45, 0.0, firings) / 17.0
    path = np.column_stack([17.0 * np.sin(arc), 17.0 * (1 - np.cos(arc)), 0.01 * arc])
    hits = rng.normal(size=(firings, 2, 3))
    hits *= rng.uniform(5, 10, (firings, 2, 1)) / np.linalg.norm(hits, axis=-1, keepdims=True)
    xyz = np.concatenate([np.repeat(path[:, None], 2, axis=1), hits], axis=1).reshape(-1, 3)
    missing = np.tile([True, True, False, False], firings)
    xyz[-4:-2] = 1e-6  # the last firing: the vehicle's position, within rounding of the origin
    records = _nuscenes_file(tmp_path / "x.pcd.bin", xyz, 10.0, np.tile(np.arange(4), firings))
    cloud = read_points(tmp_path / "x.pcd.bin")
    assert np.all(cloud.xyz[missing] == 0)
    np.testing.assert_array_equal(cloud.xyz[~missing], records[~missing, :3])


def test_kitti_real_sweep(realdata):
    cloud = read_points(realdata / "kitti_hdl64e.bin")
    assert len(cloud) == 115_384
    assert cloud.ring is None
    assert 0.0 <= cloud.intensity.min() and cloud.intensity.max() <= 1.0


def test_pcd_real_sweep(realdata):
    cloud = read_points(realdata / "hdl32e_fastgicp.pcd")
    assert len(cloud) == 69_088
    no_return = np.all(cloud.xyz == 0, axis=1).sum()
    assert 4_000 < no_return < 6_000


@pytest.mark.parametrize(
    "name, fields",
    [
        ("scan.bin", ("intensity",)),
        ("scan.pcd.bin", ("intensity", "ring")),
        ("scan.npy", ("intensity", "ring")),
        ("scan.npz", ("intensity", "ring", "time")),
        ("scan.pcd", ("intensity", "ring", "time")),
    ],
)
def test_round_trip_real_nuscenes(realdata, tmp_path, name, fields):
    cloud = read_points(realdata / "nuscenes_hdl32e.pcd.bin")
    cloud = PointCloud(
        cloud.xyz, cloud.intensity, cloud.ring, time=np.linspace(0, 0.05, len(cloud))
    )
    write_points(tmp_path / name, cloud)
    _assert_same(read_points(tmp_path / name), cloud, fields)


def test_round_trip_kitti_real(realdata, tmp_path):
    cloud = read_points(realdata / "kitti_hdl64e.bin")
    write_points(tmp_path / "out.bin", cloud)
    assert (tmp_path / "out.bin").read_bytes() == (realdata / "kitti_hdl64e.bin").read_bytes()


@pytest.mark.parametrize("data", ["ascii", "binary", "binary_compressed"])
def test_pcd_encodings_real(realdata, tmp_path, data):
    # Real scans compress under LZF, so pypcd4 really writes binary_compressed here (on random
    # clouds it silently falls back to binary); the header check proves which one was tested.
    cloud = read_points(realdata / "hdl32e_fastgicp.pcd")
    path = tmp_path / "out.pcd"
    write_points(path, cloud, pcd_data=data)
    header = path.read_bytes()[:400].decode("latin-1")
    assert f"DATA {data}\n" in header
    back = read_points(path)
    if data == "ascii":  # ascii goes through decimal text
        np.testing.assert_allclose(back.xyz, cloud.xyz, rtol=1e-6, atol=1e-6)
    else:
        _assert_same(back, cloud, ("intensity",))


def test_infer_format():
    assert infer_format("a/b/x.pcd.bin") == "nuscenes"
    assert infer_format("X.BIN") == "kitti"
    assert infer_format("x.pcd") == "pcd"
    with pytest.raises(PointCloudError, match="unknown suffix"):
        infer_format("x.ply")


def test_explicit_format_overrides_suffix(tmp_path):
    cloud = PointCloud(np.arange(15, dtype=np.float32).reshape(5, 3), ring=np.arange(5))
    write_points(tmp_path / "x.dat", cloud, format="nuscenes")
    _assert_same(read_points(tmp_path / "x.dat", format="nuscenes"), cloud, ("ring",))
    with pytest.raises(PointCloudError, match="unknown format"):
        read_points(tmp_path / "x.dat", format="ply")


# --- malformed input -------------------------------------------------------------------------


def test_missing_file(tmp_path):
    with pytest.raises(PointCloudError, match="no such file") as info:
        read_points(tmp_path / "nope.bin")
    assert "nope.bin" in str(info.value)
    assert isinstance(info.value, ValueError)


@pytest.mark.parametrize("name", ["e.bin", "e.pcd.bin", "e.pcd", "e.npy", "e.npz"])
def test_empty_file(tmp_path, name):
    (tmp_path / name).write_bytes(b"")
    with pytest.raises(PointCloudError, match="empty") as info:
        read_points(tmp_path / name)
    assert name in str(info.value)


@pytest.mark.parametrize("name, width", [("t.bin", 4), ("t.pcd.bin", 5)])
def test_size_not_multiple_of_record(tmp_path, name, width):
    np.zeros(width * 3 + 1, np.float32).tofile(tmp_path / name)
    with pytest.raises(PointCloudError, match=f"{4 * width}-byte record"):
        read_points(tmp_path / name)


@pytest.mark.parametrize("name, width", [("t.bin", 4), ("t.pcd.bin", 5)])
def test_stray_bytes_after_the_last_record(tmp_path, name, width):
    # 1,001 records and 3 stray bytes: np.fromfile would drop the partial float silently.
    data = np.zeros(1001 * width, np.float32).tobytes() + b"\x00\x00\x00"
    (tmp_path / name).write_bytes(data)
    with pytest.raises(PointCloudError, match=f"{len(data)} bytes"):
        read_points(tmp_path / name)


def test_a_directory_is_not_a_file(tmp_path):
    (tmp_path / "scans.pcd").mkdir()
    for path in (tmp_path, tmp_path / "scans.pcd"):
        with pytest.raises(PointCloudError, match="is a directory"):
            read_points(path)


def test_text_file_named_pcd_gives_one_line(tmp_path):
    (tmp_path / "scan.pcd").write_text("this is a note, not a point cloud\n")
    with pytest.raises(PointCloudError, match="malformed PCD") as info:
        read_points(tmp_path / "scan.pcd")
    assert "\n" not in str(info.value) and "http" not in str(info.value)


def test_kitti_file_read_as_nuscenes_is_rejected(tmp_path):
    # 4 points x 4 floats = 16 floats: not a multiple of 5, so no silent mis-parse.
    np.zeros(16, np.float32).tofile(tmp_path / "k.pcd.bin")
    with pytest.raises(PointCloudError, match="not a multiple"):
        read_points(tmp_path / "k.pcd.bin")


def test_nuscenes_bad_ring_column(tmp_path):
    data = np.zeros((3, 5), np.float32)
    data[1, 4] = 2.5
    data.tofile(tmp_path / "r.pcd.bin")
    with pytest.raises(PointCloudError, match="ring"):
        read_points(tmp_path / "r.pcd.bin")


def _pcd_header(points=3, data="ascii", fields="x y z"):
    n = len(fields.split())
    return (
        "# .PCD v0.7\nVERSION 0.7\n"
        f"FIELDS {fields}\nSIZE {' '.join(['4'] * n)}\nTYPE {' '.join(['F'] * n)}\n"
        f"COUNT {' '.join(['1'] * n)}\nWIDTH {points}\nHEIGHT 1\n"
        f"VIEWPOINT 0 0 0 1 0 0 0\nPOINTS {points}\nDATA {data}\n"
    )


def test_pcd_broken_header(tmp_path):
    text = _pcd_header().replace("SIZE 4 4 4", "SIZE four").replace("TYPE", "TYP")
    (tmp_path / "b.pcd").write_text(text + "1 2 3\n")
    with pytest.raises(PointCloudError, match="malformed PCD"):
        read_points(tmp_path / "b.pcd")


def test_pcd_not_a_pcd(tmp_path):
    (tmp_path / "b.pcd").write_bytes(b"\x00\x01garbage\xff" * 50)
    with pytest.raises(PointCloudError, match="b.pcd"):
        read_points(tmp_path / "b.pcd")


def test_pcd_ascii_fewer_points_than_declared(tmp_path):
    (tmp_path / "f.pcd").write_text(_pcd_header(points=3) + "1 2 3\n4 5 6\n")
    with pytest.raises(PointCloudError, match="declares 3 points but the data holds 2"):
        read_points(tmp_path / "f.pcd")


@pytest.mark.parametrize("extra_bytes", [0, 5])
def test_pcd_binary_truncated(tmp_path, extra_bytes):
    body = np.arange(6 + extra_bytes // 4 + 1, dtype=np.float32).tobytes()[: 24 + extra_bytes]
    (tmp_path / "f.pcd").write_bytes(_pcd_header(points=3, data="binary").encode() + body)
    with pytest.raises(PointCloudError, match="f.pcd"):
        read_points(tmp_path / "f.pcd")


def test_pcd_without_xyz(tmp_path):
    (tmp_path / "f.pcd").write_text(_pcd_header(points=1, fields="a b c") + "1 2 3\n")
    with pytest.raises(PointCloudError, match="lacks field"):
        read_points(tmp_path / "f.pcd")


def test_nonfinite_dropped_with_count(tmp_path):
    data = np.arange(20, dtype=np.float32).reshape(5, 4)
    data[1, 0] = np.nan
    data[3, 2] = np.inf
    data.tofile(tmp_path / "n.bin")
    cloud = read_points(tmp_path / "n.bin")
    assert len(cloud) == 3 and cloud.num_dropped == 2
    np.testing.assert_array_equal(cloud.xyz, data[[0, 2, 4], :3])
    np.testing.assert_array_equal(cloud.intensity, data[[0, 2, 4], 3])
    with pytest.raises(PointCloudError, match="2 point"):
        read_points(tmp_path / "n.bin", strict=True)


@pytest.mark.parametrize("shape", [(10,), (4, 2), (4, 7), (2, 3, 3)])
def test_npy_wrong_shape(tmp_path, shape):
    np.save(tmp_path / "w.npy", np.zeros(shape, np.float32))
    with pytest.raises(PointCloudError, match="shape"):
        read_points(tmp_path / "w.npy")


def test_npy_garbage(tmp_path):
    (tmp_path / "g.npy").write_bytes(b"not numpy at all")
    with pytest.raises(PointCloudError, match="g.npy"):
        read_points(tmp_path / "g.npy")


def test_npz_without_xyz_and_bad_field(tmp_path):
    np.savez(tmp_path / "a.npz", points=np.zeros((3, 3)))
    with pytest.raises(PointCloudError, match="no 'xyz'"):
        read_points(tmp_path / "a.npz")
    np.savez(tmp_path / "b.npz", xyz=np.zeros((3, 3)), ring=np.zeros(4))
    with pytest.raises(PointCloudError, match="ring must have shape"):
        read_points(tmp_path / "b.npz")


def test_pointcloud_validation_and_select():
    with pytest.raises(PointCloudError, match=r"\(N, 3\)"):
        PointCloud(np.zeros((4, 2)))
    cloud = PointCloud(np.arange(12.0).reshape(4, 3), ring=[0, 1, 2, 3])
    sub = cloud.select(np.array([True, False, True, False]))
    assert sub.ring.tolist() == [0, 2] and sub.xyz.dtype == np.float32


def test_nuscenes_write_needs_ring(tmp_path):
    with pytest.raises(PointCloudError, match="ring"):
        write_points(tmp_path / "x.pcd.bin", PointCloud(np.zeros((2, 3))))
    assert not list(tmp_path.iterdir())  # nothing torn or temporary left behind
