"""hrljax.keys: jax.random's split and fold_in bits, as unrolled integer arithmetic."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from hrljax import keys


def _keys(n=257):
    return jax.random.split(jax.random.PRNGKey(20261224), n)  # raw uint32[n, 2] keys


def test_split_is_jax_randoms_under_vmap_and_jit():
    ks = _keys()
    want = np.asarray(jax.vmap(jax.random.split)(ks))
    np.testing.assert_array_equal(np.asarray(keys.split(ks)), want)  # batched [n, 2] -> [n, 2, 2]
    np.testing.assert_array_equal(np.asarray(jax.jit(jax.vmap(keys.split))(ks)), want)
    np.testing.assert_array_equal(np.asarray(keys.split(ks[7])), np.asarray(jax.random.split(ks[7])))


@pytest.mark.parametrize("data", [0, 1, 2, 5, 31, 1000, 2**31 + 3, 2**32 - 1])
def test_fold_in_is_jax_randoms(data):
    ks = _keys()
    want = np.asarray(jax.vmap(lambda k: jax.random.fold_in(k, data))(ks))
    np.testing.assert_array_equal(np.asarray(keys.fold_in(ks, data)), want)
    traced = jax.jit(lambda k, d: keys.fold_in(k, d))(ks, jnp.asarray(data, jnp.uint32))
    np.testing.assert_array_equal(np.asarray(traced), want)


def test_the_chain_of_a_cycle_is_jax_randoms():
    """Next key, cycle key, then a slot's key, 50 cycles on: the engine's chain, unchanged."""
    mine = theirs = jax.random.PRNGKey(3)
    for _ in range(50):
        a, b = keys.split(mine), jax.random.split(theirs)
        np.testing.assert_array_equal(np.asarray(keys.fold_in(a[1], 4)), np.asarray(jax.random.fold_in(b[1], 4)))
        mine, theirs = a[0], b[0]
    np.testing.assert_array_equal(np.asarray(mine), np.asarray(theirs))


def test_threefry_known_answer():
    """Threefry-2x32, 20 rounds, the Random123 known-answer vector (key and counter all ones)."""
    ones = jnp.full((), 0xFFFFFFFF, jnp.uint32)
    y = keys.threefry2x32(ones, ones, ones, ones)
    assert (int(y[0]), int(y[1])) == (0x1CB996FC, 0xBB002BE7)
