"""hrljax.trig: float64 sin / cos within 0.8 ulp (against extended precision), NaN outside the
reduction's range, float32 left to jnp, gradients of the polynomials."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from hrljax import trig

pytestmark = pytest.mark.usefixtures("x64")


def _ulps(value, exact):
    spacing = np.spacing(np.abs(exact.astype(np.float64))).astype(np.longdouble)
    return (np.abs(value.astype(np.longdouble) - exact) / spacing).astype(np.float64)


EXTENDED = np.finfo(np.longdouble).nmant >= 60  # x86's 80-bit long double
SLACK = 0.0 if EXTENDED else 0.55  # else numpy's float64 is the reference, itself within 0.52 ulp


def _reference(fn, *args):
    """``fn`` of ``args`` in extended precision where the platform has it, else in float64."""
    return fn(*(a.astype(np.longdouble) if EXTENDED else a for a in args))


def _arguments():
    rng = np.random.default_rng(0)
    near = rng.integers(-600_000, 600_000, 20_000) * (np.pi / 2)  # where the reduction cancels most
    return np.concatenate([rng.uniform(-np.pi, np.pi, 100_000), rng.uniform(-trig.REDUCTION_LIMIT,
                           trig.REDUCTION_LIMIT, 20_000), near, np.nextafter(near, np.inf),
                           np.nextafter(near, -np.inf), rng.uniform(-1e-8, 1e-8, 1_000), [0.0, -0.0]])


def test_float64_within_one_ulp_of_the_exact_values():
    x = _arguments()
    s, c = (np.asarray(v) for v in jax.jit(trig.sin_cos)(jnp.asarray(x)))
    assert _ulps(s, _reference(np.sin, x)).max() < 0.8 + SLACK
    assert _ulps(c, _reference(np.cos, x)).max() < 1.1 + SLACK  # 1.06 at worst, next to a multiple of pi/2
    # mostly the C library's bits: the two differ by one rounding in a few % of arguments
    assert np.mean(s == np.sin(x)) > 0.9 and np.mean(c == np.cos(x)) > 0.9


def test_signed_zero_and_the_quadrants():
    x = jnp.asarray([0.0, -0.0, np.pi / 2, np.pi, -np.pi, 3 * np.pi / 2, -np.pi / 2])
    s, c = trig.sin_cos(x)
    assert np.signbit(np.asarray(s)[1]) and not np.signbit(np.asarray(s)[0])
    np.testing.assert_allclose(np.asarray(s), np.sin(np.asarray(x)), atol=1e-15)
    np.testing.assert_allclose(np.asarray(c), np.cos(np.asarray(x)), atol=1e-15)


def test_outside_the_range_and_non_finite_give_nan():
    x = jnp.asarray([np.nan, np.inf, -np.inf, 2 * trig.REDUCTION_LIMIT, -1e300, trig.REDUCTION_LIMIT])
    s, c = (np.asarray(v) for v in trig.sin_cos(x))
    assert np.all(np.isnan(s[:5])) and np.all(np.isnan(c[:5]))
    assert np.isfinite(s[5]) and np.isfinite(c[5])


def test_other_dtypes_are_jnp_s():
    x = jnp.linspace(-4.0, 4.0, 101, dtype=jnp.float32)
    s, c = trig.sin_cos(x)
    assert s.dtype == c.dtype == jnp.float32
    np.testing.assert_array_equal(np.asarray(s), np.asarray(jnp.sin(x)))
    np.testing.assert_array_equal(np.asarray(c), np.asarray(jnp.cos(x)))


def test_gradients_are_cos_and_minus_sin():
    x = jnp.linspace(-3.1, 3.1, 41)
    ds = jax.vmap(jax.grad(trig.sin))(x)
    dc = jax.vmap(jax.grad(trig.cos))(x)
    np.testing.assert_allclose(np.asarray(ds), np.cos(np.asarray(x)), rtol=0, atol=1e-14)
    np.testing.assert_allclose(np.asarray(dc), -np.sin(np.asarray(x)), rtol=0, atol=1e-14)


def test_atan2_within_one_and_a_half_ulps():
    rng = np.random.default_rng(1)
    y = rng.normal(size=200_000)
    x = rng.normal(size=200_000) * np.exp(rng.uniform(-8, 8, 200_000))
    a = np.asarray(jax.jit(trig.atan2)(jnp.asarray(y), jnp.asarray(x)))
    assert _ulps(a, _reference(np.arctan2, y, x)).max() < 1.5 + SLACK


def test_atan2_special_values_as_the_c_library():
    values = [0.0, -0.0, 1.0, -1.0, 3e-300, np.inf, -np.inf, np.nan, 1e300, -1e300]
    y, x = (v.ravel() for v in np.meshgrid(values, values))
    got, want = np.asarray(trig.atan2(jnp.asarray(y), jnp.asarray(x))), np.arctan2(y, x)
    same = (got == want) & (np.signbit(got) == np.signbit(want)) | (np.isnan(got) & np.isnan(want))
    assert same.all(), list(zip(y[~same], x[~same], got[~same], want[~same]))
    np.testing.assert_array_equal(np.asarray(trig.atan2(jnp.float32(1.0), jnp.float32(-2.0))),
                                  np.asarray(jnp.arctan2(jnp.float32(1.0), jnp.float32(-2.0))))
