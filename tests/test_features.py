import math

import jax
import jax.numpy as jnp
import numpy as np

from hrljax import features as F


def _np_tile_index(x, lo, hi, n):
    idx, mult = 0, 1
    for i in range(len(lo)):
        if not (lo[i] <= x[i] < hi[i]):
            return None
        idx += int(math.floor(n[i] * (x[i] - lo[i]) / (hi[i] - lo[i]))) * mult
        mult *= n[i]
    return idx


def test_constant_identity_select():
    x = jnp.array([3.0, -1.0, 2.5])
    assert F.constant().n_features == 1
    np.testing.assert_array_equal(F.constant()(x), [1.0])
    assert F.identity(3).n_features == 3
    np.testing.assert_array_equal(F.identity(3)(x), x)
    sel = F.select([2, 0])
    assert sel.n_features == 2
    np.testing.assert_array_equal(sel(x), [2.5, 3.0])


def test_thesis_tiles_index_formula():
    lo, hi, n = [0.0, 0.0, -math.pi], [150.0, 150.0, math.pi], [5, 5, 6]
    tiles = F.tiles(lo, hi, n)
    assert tiles.n_features == 150
    # hand example: comps (1, 3, 3) -> 1 + 3*5 + 3*25 = 91; the 4th component is ignored
    phi = np.asarray(tiles(jnp.array([31.0, 95.0, 0.5, 123.0])))
    assert phi.shape == (150,) and phi.dtype == np.float32
    assert phi.sum() == 1.0 and phi[91] == 1.0
    rng = np.random.default_rng(0)
    xs = rng.uniform([1.0, 1.0, -3.1], [149.0, 149.0, 3.1], size=(200, 3)).astype(np.float32)
    phis = np.asarray(jax.jit(jax.vmap(tiles))(jnp.asarray(xs)))
    for x, p in zip(xs, phis):
        expected = np.zeros(150)
        expected[_np_tile_index(x.astype(np.float64), lo, hi, n)] = 1.0
        np.testing.assert_array_equal(p, expected)


def test_tiles_out_of_range_is_zero():
    tiles = F.tiles([0.0, 0.0], [10.0, 10.0], [2, 5])
    for x in ([10.0, 1.0], [-0.1, 1.0], [1.0, 10.0], [1.0, -5.0]):
        np.testing.assert_array_equal(tiles(jnp.array(x)), np.zeros(10))
    np.testing.assert_array_equal(np.nonzero(np.asarray(tiles(jnp.array([0.0, 0.0]))))[0], [0])
    np.testing.assert_array_equal(np.nonzero(np.asarray(tiles(jnp.array([9.99, 9.99]))))[0], [9])


def test_multiple_tilings_m2018_generation():
    lo, hi, n, nt = np.array([0.0]), np.array([1.0]), [4], 3
    lows, highs = F.tiling_ranges(lo, hi, n, nt)
    off = 1.0 / (4 * 3 - 3 + 1)
    np.testing.assert_allclose(lows[:, 0], [-2 * off, -off, 0.0])
    np.testing.assert_allclose(highs[:, 0], [1.0, 1.0 + off, 1.0 + 2 * off])
    tiles = F.tiles(lo, hi, n, nt)
    assert tiles.n_features == 12
    x = 0.42
    phi = np.asarray(tiles(jnp.array([x])))
    expected = np.zeros(12)
    for i in range(nt):
        expected[4 * i + _np_tile_index([x], lows[i], highs[i], n)] = 1.0
    np.testing.assert_array_equal(phi, expected)


def test_features_follow_the_input_dtype(x64):
    """A floating input gives features of its dtype, a non-floating one the policy's real dtype;
    float32 and float64 inputs give the same features (exact for these values)."""
    from hrljax import precision

    maps = {"constant": F.constant(), "identity": F.identity(3), "select": F.select([2, 0]),
            "tiles": F.tiles([-1.0, -1.0], [1.0, 1.0], [3, 4], n_tilings=2),
            "polynomial": F.polynomial(F.polynomial_degrees(2, 3)), "tabular": F.tabular(4)}
    x = np.array([0.25, -0.5, 0.75])
    for name, phi in maps.items():
        xin = np.abs(x) * 4 if name == "tabular" else x
        out32 = np.asarray(jax.jit(phi.apply)(jnp.asarray(xin, np.float32)))
        out64 = np.asarray(jax.jit(phi.apply)(jnp.asarray(xin, np.float64)))
        assert out32.dtype == np.float32 and out64.dtype == np.float64, name
        np.testing.assert_array_equal(out64, out32.astype(np.float64), err_msg=name)
        xi = jnp.asarray([1, 0, 2], np.int32)
        assert phi(xi).dtype == np.float32, name  # default policy: real = float32
        with precision.use("float64"):
            assert phi(xi).dtype == np.float64, name


def _thesis_tiles_and_points(n_tilings=1):
    phi = F.tiles([0.0, 0.0, -math.pi], [150.0, 150.0, math.pi], [5, 5, 6], n_tilings=n_tilings)
    rng = np.random.default_rng(3)
    xs = np.c_[rng.uniform(-10, 160, 400), rng.uniform(-10, 160, 400), rng.uniform(-4, 4, 400), rng.normal(size=400)]
    W = rng.normal(size=(2, phi.n_features))
    return phi, jnp.asarray(W, jnp.float32), jnp.asarray(xs, jnp.float32)


def test_linear_reads_the_active_tiles_and_gives_the_dense_product():
    phi, W, xs = _thesis_tiles_and_points()
    dense = jax.jit(jax.vmap(lambda x: W @ phi(x)))(xs)
    sparse = jax.jit(jax.vmap(lambda x: F.linear(W, phi, x)))(xs)
    inside = np.asarray(jnp.any(jax.vmap(phi)(xs) != 0, axis=1))
    assert 50 < inside.sum() < 400  # points inside and outside the box
    np.testing.assert_array_equal(np.asarray(sparse)[inside].view(np.uint32), np.asarray(dense)[inside].view(np.uint32))
    assert np.all(np.asarray(sparse)[~inside] == 0)  # outside: a zero (its sign may be the weight's)
    index, value = phi.active(xs[0])
    assert index.shape == value.shape == (1,)
    # several tilings: the sum over the active weights
    phi3, W3, _ = _thesis_tiles_and_points(n_tilings=3)
    np.testing.assert_allclose(jax.vmap(lambda x: F.linear(W3, phi3, x))(xs), jax.vmap(lambda x: W3 @ phi3(x))(xs),
                               rtol=1e-6, atol=1e-6)
    # a feature map without a sparse form is the dense product itself
    poly = F.polynomial([[0, 0], [1, 0], [1, 1]])
    np.testing.assert_array_equal(F.linear(W[:, :3], poly, xs[1]), W[:, :3] @ poly(xs[1]))


def test_linear_derivatives_are_the_dense_ones_without_a_scatter():
    phi, W, xs = _thesis_tiles_and_points()

    def loss(W, product):
        return jnp.sum(jnp.sin(jax.vmap(product, in_axes=(None, 0))(W, xs)))

    dense = jax.grad(loss)(W, lambda W, x: W @ phi(x))
    sparse = jax.grad(loss)(W, lambda W, x: F.linear(W, phi, x))
    np.testing.assert_array_equal(sparse, dense)
    hlo = jax.jit(jax.grad(lambda W: loss(W, lambda W, x: F.linear(W, phi, x)))).lower(W).as_text()
    assert "scatter" not in hlo  # a scatter keeps a run's loop off XLA:CPU's single-function path
    tangent = jax.jvp(lambda W: F.linear(W, phi, xs[5]), (W,), (jnp.ones_like(W),))[1]
    np.testing.assert_array_equal(tangent, jnp.ones_like(W) @ phi(xs[5]))
