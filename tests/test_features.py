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
