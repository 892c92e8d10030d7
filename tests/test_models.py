"""Models and layers: shapes, invariances, padding, jit, traces, counts, overfitting."""

import functools

import chex
import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest
from flax import nnx

from jaxfault.graph import knn
from jaxfault.models import (
    MODELS,
    SPLIT_MODELS,
    ModelConfig,
    create_model,
    make_predict,
    make_predict_halves,
    param_count,
    range_image,
    sorted_sector_max,
    split_model,
)
from jaxfault.nn.gcn import GraphConv, Pool, SurfaceConv
from jaxfault.nn.sampling import select_subset
from jaxfault.nn.transformer import masked_attention

N = 192
# Small widths so that every model runs in a fraction of a second on the CPU.
SMALL = dict(
    k=8,
    dim=32,
    num_heads=4,
    mlp_dim=64,
    gcn_width=16,
    query_chunk=64,
    gcn3d_widths=(8, 16, 16, 32, 64),
    sa_npoints=(48, 16),
    sa_nsamples=(8, 8),
    next_width=8,
    next_channels=(16, 16, 32, 32),
    cnn_image=(16, 64),
    cnn_channels=(8, 16),
)


# Jitted calls: eager dispatch of these networks is far slower than compiling them.
evaluate = nnx.jit(lambda m, p, v: m(p, v))
train_call = nnx.jit(lambda m, p, v, k: m(p, v, key=k))


def small(name, **kw):
    return ModelConfig(name=name, **{**SMALL, **kw})


def test_sorted_sector_max_rotation_and_empty_sectors():
    points, valid = cloud(4)
    features = jax.random.normal(jax.random.key(0), (2, N, 5))
    out = sorted_sector_max(points, features, valid, 12)
    assert out.shape == (2, 60)
    angle = 2 * np.pi / 12 * 5  # a whole number of sectors
    rot = jnp.array(
        [[np.cos(angle), -np.sin(angle), 0], [np.sin(angle), np.cos(angle), 0], [0, 0, 1]]
    )
    rotated = sorted_sector_max(points @ rot.T.astype(np.float32), features, valid, 12)
    np.testing.assert_allclose(rotated, out, atol=1e-6)
    one_side = points.at[..., 0].set(jnp.abs(points[..., 0]) + 0.1)  # half the sectors empty
    half = np.asarray(sorted_sector_max(one_side, features, valid, 12)).reshape(2, 12, 5)
    assert np.all(np.sum(half == 0.0, axis=1) == 6)  # 6 empty sectors per channel


def test_maxmean_pool_runs():
    points, valid = cloud(5)
    m = create_model(small("hybrid", pool="maxmean"), rngs=nnx.Rngs(0))
    assert evaluate(m, points, valid).shape == (2, 4)


def cloud(seed, b=2, n=N):
    rng = np.random.default_rng(seed)
    points = rng.normal(size=(b, n, 3)).astype(np.float32) * np.array([8, 8, 1], np.float32)
    return jnp.asarray(points), jnp.ones((b, n), bool)


# The hybrid with the CPU configuration's additions (see ModelConfig).
VARIANTS = {"hybrid_cpu": dict(name="hybrid", point_features=True, pool="sectors", gcn_norm=True)}


# The models that read points (the grid model reads the grid alone: see the occupancy test).
POINT_MODELS = tuple(m for m in MODELS if m != "grid")


@pytest.fixture(scope="module", params=POINT_MODELS + tuple(VARIANTS))
def model(request):
    kw = VARIANTS.get(request.param, {"name": request.param})
    return request.param, create_model(small(**kw), rngs=nnx.Rngs(0))


def test_shapes_and_finite(model):
    _, m = model
    points, valid = cloud(0)
    for logits in (evaluate(m, points, valid), train_call(m, points, valid, jax.random.key(1))):
        assert logits.shape == (2, 4) and bool(jnp.all(jnp.isfinite(logits)))


def test_permutation_invariance(model):
    _, m = model
    points, valid = cloud(1)
    perm = np.random.default_rng(0).permutation(N)
    # Jitted; test_jit_equals_eager_and_pure_predict checks the eager call agrees.
    np.testing.assert_allclose(
        evaluate(m, points[:, perm], valid[:, perm]),
        evaluate(m, points, valid),
        rtol=1e-4,
        atol=1e-4,
    )


def test_padding_invariance(model):
    _, m = model
    points, valid = cloud(2)
    garbage = jnp.asarray(np.random.default_rng(3).normal(size=(2, 64, 3)) * 100, jnp.float32)
    padded = jnp.concatenate([points, garbage], axis=1)
    padded_valid = jnp.concatenate([valid, jnp.zeros((2, 64), bool)], axis=1)
    np.testing.assert_allclose(
        evaluate(m, padded, padded_valid), evaluate(m, points, valid), rtol=1e-4, atol=1e-4
    )


def test_jit_equals_eager_and_pure_predict(model):
    _, m = model
    points, valid = cloud(4)
    eager = m(points, valid)
    graphdef, params, rest = split_model(m)
    predict = make_predict(graphdef)
    np.testing.assert_allclose(predict(params, rest, points, valid), eager, rtol=1e-5, atol=1e-5)
    jitted = nnx.jit(lambda mod, p, v: mod(p, v))(m, points, valid)
    np.testing.assert_allclose(jitted, eager, rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("occupancy", [False, True])
def test_predict_halves_equal_the_whole(occupancy):
    kw = {**VARIANTS["hybrid_cpu"], "occupancy": occupancy}
    m = create_model(small(**kw), rngs=nnx.Rngs(0))
    points, valid = cloud(6)
    grid = None
    if occupancy:
        c = small(**kw)
        shape = (2, c.occupancy_groups, 36, 4)
        grid = jnp.asarray(np.random.default_rng(7).random(shape), jnp.float32)
    graphdef, params, rest = split_model(m)
    points_half, head = make_predict_halves(graphdef, "hybrid")
    logits = head(params, rest, points_half(params, rest, points, valid), grid)
    np.testing.assert_allclose(
        logits, make_predict(graphdef)(params, rest, points, valid, grid), rtol=1e-6, atol=1e-6
    )
    assert set(SPLIT_MODELS) == {"hybrid"}
    assert make_predict_halves(graphdef, "gcn3d") is None


def test_knn_method_reaches_every_neighbour_search(model):
    name, m = model
    points, valid = cloud(4)
    graphdef, params, rest = split_model(m)
    logits = {}
    for method in ("tree", "blocked"):
        predict = make_predict(graphdef, knn_method=method)
        jaxpr = str(jax.make_jaxpr(predict)(params, rest, points, valid))
        # A model with a kNN that ignored the argument would keep a host callback.
        # (The CNN has no kNN.)
        assert ("pure_callback" in jaxpr) == (method == "tree" and name != "cnn"), method
        logits[method] = predict(params, rest, points, valid)
    np.testing.assert_allclose(logits["blocked"], logits["tree"], rtol=1e-5, atol=1e-5)
    with pytest.raises(ValueError, match="knn_method"):
        make_predict(graphdef, knn_method="kd")


def test_one_trace_per_shape():
    m = create_model(small("hybrid"), rngs=nnx.Rngs(0))
    graphdef, params, rest = split_model(m)

    @jax.jit
    @chex.assert_max_traces(n=1)
    def predict(params, rest, points, valid):
        return nnx.merge(graphdef, params, rest)(points, valid)

    for seed in range(3):
        predict(params, rest, *cloud(seed)).block_until_ready()


def test_training_mode_is_keyed():
    points, valid = cloud(5)
    graphdef, params, rest = split_model(create_model(small("gcn3d"), rngs=nnx.Rngs(0)))

    @jax.jit
    def call(key):  # training-mode forward from the same state each time
        return nnx.merge(graphdef, params, rest, copy=True)(points, valid, key=key)

    a, b, c = call(jax.random.key(1)), call(jax.random.key(1)), call(jax.random.key(2))
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a, c)
    predict = make_predict(graphdef)
    np.testing.assert_array_equal(
        predict(params, rest, points, valid), predict(params, rest, points, valid)
    )  # evaluation: fixed


@pytest.mark.parametrize(
    "name, expected, rtol",
    [
        ("hybrid", 1_080_000, 0.10),
        ("gcn3d", 881_700, 0.02),
        ("pointnet2", 1_480_000, 0.02),
        ("cnn", 3_320_000, 0.05),
        ("pointnext", 800_000, 0.10),
    ],
)
def test_paper_parameter_counts(name, expected, rtol):
    abstract = nnx.eval_shape(lambda: create_model(ModelConfig(name=name), rngs=nnx.Rngs(0)))
    count = param_count(abstract)
    assert abs(count / expected - 1) <= rtol, count


def test_gcn3d_count_is_exact():
    abstract = nnx.eval_shape(
        lambda: create_model(ModelConfig(name="gcn3d", support_num=1), rngs=nnx.Rngs(0))
    )
    assert param_count(abstract) == 881_700  # the public reference, 4 classes, support_num 1


def test_gcn_layers_translation_invariant_and_mask_padding():
    points, valid = cloud(6, b=1)
    valid = valid.at[0, -10:].set(False)
    nb = knn(points, 8, valid)
    surface = SurfaceConv(8, 2, rngs=nnx.Rngs(0))
    conv = GraphConv(8, 8, 2, rngs=nnx.Rngs(1))
    f = surface(points, nb, valid)
    g = conv(points, nb, valid, f)
    shift = jnp.array([[[100.0, -40.0, 3.0]]])
    np.testing.assert_allclose(surface(points + shift, nb, valid), f, rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(conv(points + shift, nb, valid, f), g, rtol=1e-4, atol=1e-5)
    assert not np.asarray(f)[0, -10:].any() and not np.asarray(g)[0, -10:].any()
    # Changing padded points' coordinates or features changes nothing at valid points.
    moved = points.at[0, -10:].set(1e3)
    f_bad = f.at[0, -10:].set(1e6)
    np.testing.assert_allclose(conv(moved, nb, valid, f_bad)[0, :-10], g[0, :-10], rtol=1e-6)


def test_surface_conv_matches_numpy_reference():
    points, valid = cloud(7, b=1, n=40)
    nb = knn(points, 5, valid)
    layer = SurfaceConv(3, 2, rngs=nnx.Rngs(0))
    out = np.asarray(layer(points, nb, valid))[0]
    p, idx = np.asarray(points[0], np.float64), np.asarray(nb[0])
    d = np.asarray(layer.directions[...], np.float64)
    d = d / np.linalg.norm(d, axis=0, keepdims=True)
    off = p[idx] - p[:, None]
    off /= np.linalg.norm(off, axis=-1, keepdims=True)
    theta = np.maximum(off @ d, 0).max(axis=1).reshape(40, 2, 3).sum(axis=1)
    np.testing.assert_allclose(out, theta, rtol=1e-5, atol=1e-6)


def test_pool_deterministic_order_invariant_and_keyed():
    points, valid = cloud(8, b=1)
    features = jnp.asarray(np.random.default_rng(0).normal(size=(1, N, 4)), jnp.float32)
    pool = Pool(4)
    p1, v1, _ = pool(points, valid, features)
    perm = np.random.default_rng(1).permutation(N)
    p2, v2, _ = pool(points[:, perm], valid[:, perm], features[:, perm])
    assert int(v1.sum()) == N // 4
    assert {tuple(x) for x in np.asarray(p1[0])} == {tuple(x) for x in np.asarray(p2[0])}
    p3, _, _ = pool(points, valid, features, key=jax.random.key(0))
    assert {tuple(x) for x in np.asarray(p3[0])} != {tuple(x) for x in np.asarray(p1[0])}


def test_select_subset_prefers_valid_points():
    points, valid = cloud(9, b=1, n=20)
    valid = valid.at[0, :15].set(False)
    idx, keep = select_subset(points, valid, 8)
    assert int(keep.sum()) == 5 and np.all(np.asarray(idx[0, :5]) >= 15)


def test_masked_attention_chunks_and_mask():
    rng = np.random.default_rng(0)
    q, k, v = (jnp.asarray(rng.normal(size=(2, s, 2, 4)), jnp.float32) for s in (50, 30, 30))
    key_valid = jnp.asarray(rng.random((2, 30)) > 0.3)
    full = masked_attention(q, k, v, key_valid, query_chunk=64)
    chunked = masked_attention(q, k, v, key_valid, query_chunk=16)
    np.testing.assert_allclose(chunked, full, rtol=1e-5, atol=1e-6)
    v_changed = v.at[:, ~np.asarray(key_valid[0])].set(99.0)  # masked keys never matter
    np.testing.assert_allclose(
        masked_attention(q[:1], k[:1], v_changed[:1], key_valid[:1], 64), full[:1], atol=1e-5
    )


def test_pooled_token_set_runs_and_differs():
    points, valid = cloud(10)
    a = evaluate(create_model(small("hybrid"), rngs=nnx.Rngs(0)), points, valid)
    b = evaluate(create_model(small("hybrid", token_set="pooled"), rngs=nnx.Rngs(0)), points, valid)
    assert a.shape == b.shape and not np.allclose(a, b)


@pytest.mark.parametrize("name", MODELS)
def test_occupancy_branch_reads_the_grid_rotation_invariantly(name):
    points, valid = cloud(6)
    m = create_model(small(name, occupancy=True, occupancy_groups=4), rngs=nnx.Rngs(0))
    grid = jax.random.uniform(jax.random.key(0), (2, 4, 36, 4))
    call = nnx.jit(lambda mod, p, v, g: mod(p, v, g))
    out = call(m, points, valid, grid)
    assert out.shape == (2, 4) and bool(jnp.all(jnp.isfinite(out)))
    # Rotating the sweep by whole sectors rolls the grid: the branch does not change.
    np.testing.assert_allclose(call(m, points, valid, jnp.roll(grid, 7, axis=2)), out, atol=1e-5)
    emptied = grid.at[:, :, 10:14, 0].set(0.0)  # a blocked sector
    assert float(jnp.max(jnp.abs(call(m, points, valid, emptied) - out))) > 1e-4
    with pytest.raises(ValueError, match="grid"):
        m(points, valid)
    with pytest.raises(ValueError, match="grid must be"):
        m(points, valid, jnp.zeros((2, 8, 36, 4)))


def test_range_image_projection():
    points = jnp.array([[[10.0, 0.0, 0.0], [0.0, -5.0, -1.0]]])
    image = range_image(points, jnp.array([[True, False]]), (32, 64))
    assert image.shape == (1, 32, 64, 3)
    assert float(image[..., 0].sum()) == 1.0  # one valid point, one occupied pixel
    np.testing.assert_allclose(float(image[..., 1].max()), 10.0 / 50.0, rtol=1e-6)


def test_config_validation():
    with pytest.raises(ValueError, match="model name"):
        ModelConfig(name="resnet")
    with pytest.raises(ValueError, match="token_set"):
        ModelConfig(token_set="some")
    with pytest.raises(ValueError, match="pool"):
        ModelConfig(pool="mean")
    with pytest.raises(ValueError, match="occupancy=True"):
        ModelConfig(name="grid")


@pytest.mark.parametrize("name", ["hybrid", "gcn3d"])
def test_tiny_model_overfits_tiny_batch(name):
    model = create_model(small(name), rngs=nnx.Rngs(0))
    # Four shapes a network can tell apart: a blob, a plane, a sphere shell, a stick.
    rng = np.random.default_rng(11)
    raw = rng.normal(size=(8, 128, 3))
    labels = jnp.array([0, 1, 2, 3, 0, 1, 2, 3])
    scale = np.array([[1, 1, 1], [3, 3, 0.01], [1, 1, 1], [4, 0.2, 0.2]])
    raw = raw * scale[np.asarray(labels)][:, None, :]
    raw[[2, 6]] /= np.linalg.norm(raw[[2, 6]], axis=-1, keepdims=True)
    points, valid = jnp.asarray(raw * 3, jnp.float32), jnp.ones((8, 128), bool)
    graphdef, params, rest = split_model(model)
    tx = optax.adam(1e-2)
    opt_state = tx.init(params)

    @functools.partial(jax.jit, donate_argnums=(0, 1, 2))
    def step(params, rest, opt_state, key):
        def loss_fn(p):
            m = nnx.merge(graphdef, p, rest, copy=True)  # copy: mutation under jax.grad
            logits = m(points, valid, key=key)
            loss = optax.softmax_cross_entropy_with_integer_labels(logits, labels).mean()
            return loss, (logits, nnx.state(m, nnx.Not(nnx.Param)))

        (loss, (logits, new_rest)), grads = jax.value_and_grad(loss_fn, has_aux=True)(params)
        updates, opt_state = tx.update(grads, opt_state, params)
        accuracy = jnp.mean(jnp.argmax(logits, -1) == labels)
        return optax.apply_updates(params, updates), new_rest, opt_state, loss, accuracy

    losses = []
    for i in range(60):
        params, rest, opt_state, loss, accuracy = step(params, rest, opt_state, jax.random.key(i))
        losses.append(float(loss))
    assert losses[-1] < 0.5 * losses[0]
    assert float(accuracy) == 1.0  # the training-mode predictions of the last step
    if name == "hybrid":  # no batch statistics: evaluation mode agrees at once
        logits = make_predict(graphdef)(params, rest, points, valid)
        assert np.mean(np.asarray(jnp.argmax(logits, -1)) == np.asarray(labels)) == 1.0


def test_weighted_neighbour_max_gradient_matches_autodiff():
    from jaxfault.graph import gather_neighbours
    from jaxfault.nn.gcn import weighted_neighbour_max

    rng = np.random.default_rng(0)
    values = jnp.asarray(rng.normal(size=(2, 30, 5)), jnp.float32)
    neighbours = jnp.asarray(rng.integers(0, 30, (2, 30, 6)), jnp.int32)
    weights = jnp.asarray(rng.random((2, 30, 6, 5)), jnp.float32)

    def reference(v, w):
        return jnp.sum(jnp.max(w * gather_neighbours(v, neighbours), axis=2) ** 2)

    def custom(v, w):
        return jnp.sum(weighted_neighbour_max(v, neighbours, w) ** 2)

    np.testing.assert_allclose(custom(values, weights), reference(values, weights), rtol=1e-6)
    for a, b in zip(
        jax.grad(custom, (0, 1))(values, weights),
        jax.grad(reference, (0, 1))(values, weights),
        strict=True,
    ):
        np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-6)


def test_gcn_layers_over_point_chunks_equal_the_whole(monkeypatch):
    """Large layers run over chunks of points (cache-sized intermediates): jitted, as the
    models run, the same outputs and gradients up to float rounding, a ragged last chunk and
    padded points included."""
    import jaxfault.nn.gcn as gcn

    points, valid = cloud(8, b=2, n=70)
    valid = valid.at[1, -9:].set(False)
    nb = knn(points, 6, valid)
    surface = SurfaceConv(4, 2, rngs=nnx.Rngs(0))
    conv = GraphConv(4, 5, 2, rngs=nnx.Rngs(1))

    def jitted():
        # Fresh functions each time: jax.jit caches by function, and the chunk limit is read
        # at trace time, so reusing one function would reuse the whole path's trace.
        def run(points):
            f = surface(points, nb, valid)
            return f, conv(points, nb, valid, f)

        def loss(points):
            return jnp.sum(run(points)[1] ** 2)

        return run, jax.jit(run), jax.jit(jax.grad(loss))

    run, forward, grad = jitted()
    whole, whole_grad = forward(points), grad(points)
    assert "scan" not in str(jax.make_jaxpr(run)(points))
    # 70 x 6 x 10 elements per cloud in the conv, 70 x 6 x 8 in the surface conv: a limit of
    # 360 makes chunks of 3 points of both clouds (360 // (2 x 60), 360 // (2 x 48)), the
    # last one ragged.
    monkeypatch.setattr(gcn, "_CHUNK_ELEMENTS", 360)
    run, forward, grad = jitted()
    assert "scan" in str(jax.make_jaxpr(run)(points))  # the chunked path is the one traced
    chunked, chunked_grad = forward(points), grad(points)
    for a, b in zip(whole, chunked, strict=True):  # XLA may round a chunk's dot differently
        np.testing.assert_allclose(np.asarray(b), np.asarray(a), rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(chunked_grad, whole_grad, rtol=1e-5, atol=1e-5)
    assert np.any(np.asarray(chunked_grad) != 0)
