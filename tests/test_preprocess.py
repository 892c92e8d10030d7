"""Range filter, distance sampling and FPS against numpy references."""

import functools

import hypothesis.extra.numpy as hnp
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from jaxfault.io import read_points
from jaxfault.preprocess import (
    DEFAULT_BOX,
    distance_sample,
    farthest_point_indices,
    farthest_point_sample,
    range_filter,
)

N = 64
coords = hnp.arrays(np.float32, (N, 3), elements=st.floats(-80, 80, width=32))
masks = hnp.arrays(np.bool_, (N,))

_range_filter = jax.jit(range_filter)
_distance_sample = jax.jit(distance_sample, static_argnums=2)
_fps = jax.jit(farthest_point_sample, static_argnums=2)


@given(coords, masks)
def test_range_filter_matches_box(points, valid):
    keep = np.asarray(_range_filter(points, valid))
    (x0, x1), (y0, y1), (z0, z1) = DEFAULT_BOX
    x, y, z = points.T
    expected = (
        valid
        & (x >= x0)
        & (x <= x1)
        & (y >= y0)
        & (y <= y1)
        & (z >= z0)
        & (z <= z1)
        & (np.sum(points.astype(np.float32) ** 2, axis=1) >= 1.0)
    )
    np.testing.assert_array_equal(keep, expected)
    kept = points[keep]
    assert np.all(np.abs(kept[:, :2]) <= 50) and np.all(np.abs(kept[:, 2]) <= 3)


def test_range_filter_drops_nonfinite_and_origin():
    points = jnp.array([[np.nan, 0, 0], [0.1, 0.1, 0], [5, 5, 1], [np.inf, 1, 1]], jnp.float32)
    np.testing.assert_array_equal(range_filter(points), [False, False, True, False])


def test_range_filter_custom_box_vmaps():
    points = jnp.array([[[2.0, 0, 0], [20.0, 0, 0]]] * 3)
    out = jax.vmap(lambda p: range_filter(p, box=((-10, 10), (-10, 10), (-1, 1))))(points)
    assert out.shape == (3, 2) and out[:, 0].all() and not out[:, 1].any()


@given(coords, masks, st.sampled_from([1, 16, 63, 64]))
def test_distance_sample_is_the_n_nearest(points, valid, n):
    out, out_valid = (np.asarray(a) for a in _distance_sample(points, valid, n))
    rng_sq = np.sum(points**2, axis=1)
    order = np.argsort(np.where(valid, rng_sq, np.inf), kind="stable")[:n]
    count = min(n, valid.sum())
    assert out_valid.sum() == count
    np.testing.assert_array_equal(out[:count], points[order[:count]])
    assert np.all(out[count:] == 0) and not out_valid[count:].any()
    # Every kept point is at least as close as every valid point left out.
    if 0 < count < valid.sum():
        left_out = np.setdiff1d(np.flatnonzero(valid), order[:count])
        assert np.max(rng_sq[order[:count]]) <= np.min(rng_sq[left_out])


def test_distance_sample_pads_and_breaks_ties_by_index():
    points = jnp.array([[2.0, 0, 0], [0, 2.0, 0], [1.0, 0, 0]])
    out, valid = distance_sample(points, None, 5)
    np.testing.assert_array_equal(out[:3], [[1, 0, 0], [2, 0, 0], [0, 2, 0]])
    np.testing.assert_array_equal(valid, [True, True, True, False, False])


def test_distance_sample_real_scan(realdata):
    cloud = read_points(realdata / "nuscenes_hdl32e.pcd.bin")
    keep = range_filter(cloud.xyz)
    # About a quarter of a nuScenes sweep is no-returns near the origin; none may survive.
    assert 0.15 < 1 - float(keep.mean()) < 0.4
    out, valid = distance_sample(cloud.xyz, keep, 12_000)
    assert int(valid.sum()) == 12_000
    assert float(jnp.min(jnp.linalg.norm(out, axis=1))) >= 1.0


def _fps_reference(points, valid, start, n):
    chosen = [start]
    d = np.where(valid, np.inf, -np.inf)
    for _ in range(n - 1):
        d = np.where(d >= 0, np.minimum(d, np.sum((points - points[chosen[-1]]) ** 2, 1)), d)
        d[chosen] = -1
        chosen.append(int(np.argmax(d)))
    return np.array(chosen)


_fps_indices = jax.jit(farthest_point_indices, static_argnums=2)


@given(coords, masks, st.integers(0, N - 1))
def test_fps_matches_reference(points, valid, start):
    n = 16
    if not valid[start]:
        return
    idx, chosen = (np.asarray(a) for a in _fps_indices(points, valid, n, start))
    count = min(n, valid.sum())
    assert chosen.sum() == count and chosen[:count].all()
    expected = _fps_reference(points, valid, start, count)
    np.testing.assert_array_equal(idx[:count], expected)
    assert len(set(expected.tolist())) == count  # never the same input point twice


@given(coords, masks, st.integers(0, 2**31 - 1))
def test_fps_sample_is_fps_from_a_valid_start(points, valid, seed):
    out, out_valid = (np.asarray(a) for a in _fps(points, valid, 16, jax.random.key(seed)))
    count = min(16, valid.sum())
    assert out_valid.sum() == count
    if count == 0:
        return
    # The start is some valid point and the rest is the FPS sequence from it. With duplicate
    # coordinates the start index is ambiguous, so one of the duplicates must reproduce it.
    starts = np.flatnonzero(np.all(points == out[0], axis=1) & valid)
    assert starts.size
    assert any(
        np.array_equal(out[:count], points[_fps_reference(points, valid, int(s), count)])
        for s in starts
    )


def test_fps_keyed_start_and_determinism():
    points = jax.random.normal(jax.random.key(0), (200, 3))
    a = farthest_point_sample(points, None, 10, jax.random.key(1))[0]
    b = farthest_point_sample(points, None, 10, jax.random.key(1))[0]
    c = farthest_point_sample(points, None, 10, jax.random.key(2))[0]
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a[0], c[0])


@pytest.mark.parametrize("fn", ["distance", "fps"])
def test_samplers_vmap(fn):
    points = jax.random.normal(jax.random.key(0), (3, 50, 3))
    valid = jnp.ones((3, 50), bool)
    if fn == "distance":
        out, ov = jax.vmap(lambda p, v: distance_sample(p, v, 20))(points, valid)
    else:
        keys = jax.random.split(jax.random.key(0), 3)
        out, ov = jax.vmap(lambda p, v, k: farthest_point_sample(p, v, 20, k))(points, valid, keys)
    assert out.shape == (3, 20, 3) and ov.all()


def test_distance_sample_stride_keeps_the_same_window_thinner():
    points = jax.random.normal(jax.random.key(3), (300, 3)) * 10
    full, _ = distance_sample(points, None, 120)
    thin, valid = distance_sample(points, None, 40, stride=3)
    np.testing.assert_array_equal(thin, full[::3])
    assert valid.all()
    short, short_valid = distance_sample(points[:50], None, 40, stride=3)  # 50 < 120
    assert int(short_valid.sum()) == 17 and not np.asarray(short[17:]).any()


@pytest.mark.parametrize("stride", [1, 12])
def test_host_sampling_equals_distance_sample(stride):
    from jaxfault.data import DataConfig
    from jaxfault.sim import simulate_scan
    from jaxfault.sweep import measure

    def prepare(xyz, data):
        sweep = measure(xyz, None, data, cells=False)
        return sweep.points, sweep.valid, sweep.n_points

    xyz = simulate_scan(2, "urban").xyz
    xyz = np.concatenate([xyz, xyz[:500], np.full((3, 3), np.nan, np.float32)])  # ties, NaN
    data = DataConfig(n_input=1024, stride=stride)
    points, valid, count = prepare(xyz, data)
    keep = range_filter(jnp.asarray(xyz), None, data.box, data.min_range)
    ref_points, ref_valid = distance_sample(jnp.asarray(xyz), keep, 1024, stride)
    # XLA may fuse x*x + y*y + z*z differently from NumPy, so points at equal range (ranges
    # are quantised to 2 mm) can swap places: the range at every position agrees.
    np.testing.assert_array_equal(valid, np.asarray(ref_valid))
    np.testing.assert_allclose(
        np.linalg.norm(points, axis=1), np.linalg.norm(np.asarray(ref_points), axis=1), rtol=1e-5
    )
    assert count == int(np.sum(keep))
    np.testing.assert_array_equal(range_filter(xyz), np.asarray(range_filter(jnp.asarray(xyz))))
    small, small_valid, n = prepare(xyz[:200], data)  # fewer than n_input: zero tail
    assert small_valid.sum() == -(-n // stride) and n <= 200 and not small[~small_valid].any()


def test_fps_per_coordinate_equals_the_sum_over_an_n_by_3_array(realdata):
    """The per-coordinate steps pick what one sum over (N, 3) rows picked (the datasets built
    before stay valid): on a real sweep, every pick the same."""
    xyz = read_points(realdata / "nuscenes_hdl32e.pcd.bin").xyz.astype(np.float32)
    points = jnp.asarray(xyz[:20_000])
    valid = jnp.asarray(np.linalg.norm(xyz[:20_000], axis=1) > 1.0)

    @functools.partial(jax.jit, static_argnums=2)
    def rows(points, valid, n, start):
        def body(i, carry):
            distance, chosen, current = carry
            chosen = chosen.at[i].set(current)
            d = jnp.sum(jnp.square(points - points[current][None, :]), axis=-1)
            distance = jnp.where(distance >= 0, jnp.minimum(distance, d), distance)
            distance = distance.at[current].set(-1.0)
            return distance, chosen, jnp.argmax(distance).astype(jnp.int32)

        init = (jnp.where(valid, jnp.inf, -jnp.inf), jnp.zeros(n, jnp.int32), start)
        return jax.lax.fori_loop(0, n, body, init)[1]

    start = jnp.int32(int(np.flatnonzero(np.asarray(valid))[0]))
    idx, _ = _fps_indices(points, valid, 512, start)
    np.testing.assert_array_equal(np.asarray(idx), np.asarray(rows(points, valid, 512, start)))


@pytest.mark.parametrize("stride", [1, 12])
def test_filtered_sample_host_equals_the_filter_then_the_sampling(realdata, stride):
    from jaxfault.preprocess import distance_sample_host, filtered_sample_host, range_filter_host

    xyz = read_points(realdata / "ouster_os1_128.npz").xyz
    xyz = np.concatenate([xyz, xyz[:700], np.full((2, 3), np.nan, np.float32)])  # ties, NaN
    keep = range_filter_host(xyz, DEFAULT_BOX, 1.0)
    ref_points, ref_valid = distance_sample_host(xyz, keep, 1024, stride)
    points, valid, count = filtered_sample_host(xyz, DEFAULT_BOX, 1.0, 1024, stride)
    np.testing.assert_array_equal(np.asarray(points), ref_points)
    np.testing.assert_array_equal(np.asarray(valid), ref_valid)
    assert int(count) == int(keep.sum()) < len(xyz)
