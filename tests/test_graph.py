"""Exact kNN against brute force, for both algorithms, on random, duplicate-heavy, padded clouds."""

import functools

import hypothesis.extra.numpy as hnp
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from jaxfault.graph import gather_neighbours, knn, knn_query

N, K = 48, 6
METHODS = ["tree", "blocked"]

_knn = {
    m: jax.jit(functools.partial(knn, method=m, block_size=16), static_argnums=1) for m in METHODS
}


def brute_force_distances(points, valid, k):
    """Sorted distances to the k nearest other valid points, in float64; inf where fewer."""
    p = points.astype(np.float64)
    d = np.sqrt(np.sum((p[:, None] - p[None]) ** 2, axis=-1))
    d[:, ~valid] = np.inf
    np.fill_diagonal(d, np.inf)
    return np.sort(d, axis=1)[:, :k]


def check_knn(points, valid, k, idx):
    """Asserts every rule of graph.knn's contract for one cloud."""
    idx = np.asarray(idx)
    n = len(points)
    assert idx.shape == (n, k) and idx.dtype == np.int32
    truth = brute_force_distances(points, valid, k)
    p = points.astype(np.float64)
    got = np.sqrt(np.sum((p[idx] - p[:, None]) ** 2, axis=-1))
    for i in range(n):
        if not valid[i]:
            assert np.all(idx[i] == i), "rows of padded points hold their own index"
            continue
        m = int(np.isfinite(truth[i]).sum())
        row = idx[i]
        assert np.all(valid[row[:m]]), "a padded point was returned"
        assert not np.any(row[:m] == i), "self was returned"
        assert len(set(row[:m].tolist())) == m, "a neighbour was returned twice"
        np.testing.assert_allclose(got[i, :m], truth[i, :m], rtol=1e-6, atol=1e-6)
        expected_fill = row[0] if m > 0 else i
        assert np.all(row[m:] == expected_fill), "fill rule"


clouds = hnp.arrays(np.float32, (N, 3), elements=st.floats(-10, 10, width=32))
masks = hnp.arrays(np.bool_, (N,))


@pytest.mark.parametrize("method", METHODS)
@given(points=clouds, valid=masks)
def test_matches_brute_force(method, points, valid):
    check_knn(points, valid, K, _knn[method](points, K, valid))


@pytest.mark.parametrize("method", METHODS)
@given(
    sites=hnp.arrays(np.float32, (5, 3), elements=st.floats(-3, 3, width=32)),
    choice=hnp.arrays(np.int64, (N,), elements=st.integers(0, 4)),
    valid=masks,
)
def test_duplicate_heavy(method, sites, choice, valid):
    # Up to N points on 5 sites: many exact duplicates, many exact distance ties.
    points = sites[choice]
    check_knn(points, valid, K, _knn[method](points, K, valid))


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("n_padded", [0, 2])
def test_all_duplicates_self_excluded(method, n_padded):
    # Regression: a cloud of identical points once crashed the KD-tree build in the callback.
    points = np.full((N, 3), -0.0, np.float32)
    valid = np.arange(N) >= n_padded
    idx = np.asarray(_knn[method](points, K, valid))
    assert not np.any(idx[valid] == np.arange(N)[valid, None])
    check_knn(points, valid, K, idx)


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("n_valid", [0, 1, 2, K, K + 1])
def test_fewer_than_k_valid(method, n_valid):
    points = np.random.default_rng(n_valid).normal(size=(N, 3)).astype(np.float32)
    valid = np.zeros(N, bool)
    valid[np.random.default_rng(1).permutation(N)[:n_valid]] = True
    check_knn(points, valid, K, _knn[method](points, K, valid))


@pytest.mark.parametrize("method", METHODS)
def test_k_larger_than_n(method):
    points = np.random.default_rng(0).normal(size=(5, 3)).astype(np.float32)
    check_knn(points, np.ones(5, bool), 8, knn(points, 8, method=method))


@pytest.mark.parametrize("method", METHODS)
@given(points=clouds, valid=masks, seed=st.integers(0, 2**32 - 1))
def test_permutation_equivariance(method, points, valid, seed):
    perm = np.random.default_rng(seed).permutation(N)
    inverse = np.argsort(perm)
    idx = np.asarray(_knn[method](points, K, valid))
    idx_p = np.asarray(_knn[method](points[perm], K, valid[perm]))
    # Neighbour of permuted row j is perm-index; map back and compare neighbour distances.
    mapped = perm[idx_p][inverse]
    p = points.astype(np.float64)
    d = np.linalg.norm(p[idx] - p[:, None], axis=-1)
    d_p = np.linalg.norm(p[mapped] - p[:, None], axis=-1)
    np.testing.assert_allclose(d, d_p, rtol=1e-6, atol=1e-6)


@pytest.mark.parametrize("method", METHODS)
def test_jit_equals_no_jit_and_vmap(method):
    points = np.random.default_rng(0).normal(size=(3, N, 3)).astype(np.float32)
    valid = np.random.default_rng(1).random((3, N)) > 0.2
    eager = knn(points, K, valid, method=method, block_size=16)
    jitted = _knn[method](points, K, valid)
    np.testing.assert_array_equal(eager, jitted)
    vmapped = jax.vmap(lambda p, v: knn(p, K, v, method=method, block_size=16))(points, valid)
    np.testing.assert_array_equal(eager, vmapped)
    for b in range(3):
        check_knn(points[b], valid[b], K, eager[b])


def test_methods_agree_without_ties():
    points = np.random.default_rng(0).normal(size=(300, 3)).astype(np.float32)
    valid = np.random.default_rng(1).random(300) > 0.1
    a = knn(points, 16, valid, method="tree")
    b = knn(points, 16, valid, method="blocked", block_size=64)
    np.testing.assert_array_equal(a, b)


def test_bad_arguments():
    with pytest.raises(ValueError, match="method"):
        knn(jnp.zeros((4, 3)), 2, method="kd")
    with pytest.raises(ValueError, match="shape"):
        knn(jnp.zeros((4, 2)), 2)
    with pytest.raises(ValueError, match="valid"):
        knn(jnp.zeros((4, 3)), 2, jnp.ones(5, bool))
    with pytest.raises(ValueError, match="k must"):
        knn(jnp.zeros((4, 3)), 0)


def test_gather_neighbours():
    values = jnp.arange(12.0).reshape(2, 3, 2)
    idx = jnp.array([[[1], [2], [0]], [[0], [0], [1]]])
    out = gather_neighbours(values, idx)
    assert out.shape == (2, 3, 1, 2)
    np.testing.assert_array_equal(out[1, 2, 0], values[1, 1])


@pytest.mark.parametrize("method", METHODS)
@given(
    queries=hnp.arrays(np.float32, (12, 3), elements=st.floats(-10, 10, width=32)),
    points=clouds,
    valid=masks,
)
def test_knn_query_matches_brute_force(method, queries, points, valid):
    idx = np.asarray(_knn_query[method](queries, points, K, valid))
    assert idx.shape == (12, K)
    m = min(K, int(valid.sum()))
    q, p = queries.astype(np.float64), points.astype(np.float64)
    d = np.linalg.norm(q[:, None] - p[None], axis=-1)
    d[:, ~valid] = np.inf
    truth = np.sort(d, axis=1)[:, :m]
    got = np.linalg.norm(p[idx] - q[:, None], axis=-1)
    np.testing.assert_allclose(got[:, :m], truth, rtol=1e-6, atol=1e-6)
    assert np.all(valid[idx[:, :m]])
    if m == 0:
        assert np.all(idx == 0)
    else:
        assert np.all(idx[:, m:] == idx[:, :1])


_knn_query = {
    m: jax.jit(functools.partial(knn_query, method=m, block_size=8), static_argnums=2)
    for m in METHODS
}


def test_knn_query_vmaps():
    points = np.random.default_rng(0).normal(size=(2, 40, 3)).astype(np.float32)
    queries = points[:, :5]
    a = jax.vmap(lambda q, p: knn_query(q, p, 3, method="tree"))(queries, points)
    b = jax.vmap(lambda q, p: knn_query(q, p, 3, method="blocked"))(queries, points)
    np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(a[:, :, 0], np.broadcast_to(np.arange(5), (2, 5)))
