import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from hrljax import features as F


def _np_tile_index(x, lo, hi, n):
    idx, mult = 0, 1
    for i in range(len(lo)):
        if not (lo[i] <= x[i] < hi[i]):
            return None
        idx += int(math.floor(n[i] * (x[i] - lo[i]) / (hi[i] - lo[i]))) * mult
        mult *= n[i]
    return idx


def test_sept2018_ranges_follow_the_spec_formula():
    low, high, n, nt = np.array([0.0, -1.0]), np.array([1.0, 3.0]), np.array([4, 5]), 3
    lows, highs = F.tiling_ranges_sept2018(low, high, n, nt, uniform=False)
    shift = np.array([1.0, 3.0])
    width = (high - low) / (n * nt - shift * nt + shift)
    for i in range(nt):
        np.testing.assert_allclose(lows[i], low - (nt - 1 - i) * width * shift)
        np.testing.assert_allclose(highs[i], high + i * width)
    # the upper end is not multiplied by shift: unequal spans in dim 1
    spans = highs[:, 1] - lows[:, 1]
    assert not np.allclose(spans, spans[0])
    # uniform=True is the M-2018 generation
    lu, hu = F.tiling_ranges_sept2018(low, high, n, nt, uniform=True)
    lm, hm = F.tiling_ranges(low, high, n, nt)
    np.testing.assert_allclose(lu, lm)
    np.testing.assert_allclose(hu, hm)


@pytest.mark.parametrize("generation,uniform", [("m2018", False), ("sept2018", False), ("sept2018", True)])
def test_tiles_with_several_tilings_match_numpy(generation, uniform):
    low, high, n, nt = [0.0, -1.0], [1.0, 3.0], [4, 5], 3
    tiles = F.tiles(low, high, n, nt, generation=generation, uniform=uniform)
    assert tiles.n_features == nt * 20
    if generation == "m2018":
        lows, highs = F.tiling_ranges(low, high, n, nt)
    else:
        lows, highs = F.tiling_ranges_sept2018(low, high, n, nt, uniform)
    rng = np.random.default_rng(0)
    xs = rng.uniform([-0.3, -1.5], [1.3, 3.5], size=(100, 2)).astype(np.float32)
    phis = np.asarray(jax.jit(jax.vmap(tiles))(jnp.asarray(xs)))
    for x, p in zip(xs, phis):
        expected = np.zeros(nt * 20)
        for i in range(nt):
            k = _np_tile_index(x.astype(np.float64), lows[i], highs[i], n)
            if k is not None:
                expected[20 * i + k] = 1.0
        np.testing.assert_array_equal(p, expected)


def test_explicit_tilings_per_tiling_tiles_and_components():
    lows = np.array([[0.0, 0.0], [-0.5, 10.0]])
    highs = np.array([[2.0, 1.0], [1.5, 12.0]])
    n = np.array([[2, 3], [4, 1]])
    feats = F.tilings(lows, highs, n, components=[2, 0])  # dims read x[2] and x[0]
    assert feats.n_features == 6 + 4
    x = jnp.array([10.5, 99.0, 1.2, 7.0])  # (x[2], x[0]) = (1.2, 10.5)
    phi = np.asarray(feats(x))
    expected = np.zeros(10)
    # tiling 0: 1.2 in [0,2) -> comp 1; 10.5 not in [0,1) -> nothing
    # tiling 1: 1.2 in [-0.5,1.5) -> floor(4*1.7/2)=3; 10.5 in [10,12) -> 0 -> index 3
    expected[6 + 3] = 1.0
    np.testing.assert_array_equal(phi, expected)
    x2 = jnp.array([0.5, 0.0, 1.2, 0.0])  # (1.2, 0.5): tiling 0 comp (1, 1) -> 1 + 1*2 = 3
    phi2 = np.asarray(feats(x2))
    assert phi2[3] == 1.0 and phi2.sum() == 1.0  # 0.5 outside tiling 1's [10, 12)


def test_thesis_flat_tiling_unchanged():
    t = F.tiles([0.0, 0.0, -math.pi], [150.0, 150.0, math.pi], [5, 5, 6])
    phi = np.asarray(t(jnp.array([31.0, 95.0, 0.5, 123.0])))
    assert phi.shape == (150,) and phi[91] == 1.0 and phi.sum() == 1.0


def test_polynomial_basis_matches_numpy():
    deg = [[0, 0, 0], [1, 0, 0], [0, 2, 0], [1, 1, 3], [0, 0, 1]]
    poly = F.polynomial(deg)
    assert poly.n_features == 5
    x = np.array([-1.5, 0.7, -2.0, 9.0], np.float32)  # 4th component ignored
    want = np.prod(x[:3].astype(np.float64)[None, :] ** np.asarray(deg), axis=1)
    np.testing.assert_allclose(jax.jit(poly.apply)(jnp.asarray(x)), want, rtol=1e-6)
    np.testing.assert_array_equal(F.polynomial(np.zeros((1, 0), int))(jnp.array([3.0])), [1.0])


def test_polynomial_degrees_enumerates_all_monomials():
    d = F.polynomial_degrees(2, 2)
    rows = {tuple(r) for r in d}
    assert rows == {(0, 0), (1, 0), (0, 1), (2, 0), (1, 1), (0, 2)} and len(d) == 6
    assert tuple(d[0]) == (0, 0)
    assert F.polynomial_degrees(3, 3).shape == (20, 3)  # C(3 + 3, 3)


def test_tabular_one_hot():
    tab = F.tabular(4)
    assert tab.n_features == 4
    np.testing.assert_array_equal(tab(jnp.array([2.0])), [0, 0, 1, 0])
    np.testing.assert_array_equal(tab(jnp.array([7.0])), [0, 0, 0, 0])
