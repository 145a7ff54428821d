import math

import jax
import jax.numpy as jnp
import numpy as np

from hrljax.distributions import DiagGaussianRho, diag_gaussian_distribution

MU = np.array([0.5, -1.0, 2.0], np.float32)
STD = np.array([0.3, 1.5, -0.8], np.float32)


def test_log_prob_and_score():
    dist = diag_gaussian_distribution(MU, STD)
    rho = dist.init()
    assert isinstance(rho, DiagGaussianRho)
    theta = jnp.array([0.1, 0.4, 1.0])
    t = np.asarray(theta, np.float64)
    expected = np.sum(-0.5 * (t - MU) ** 2 / STD ** 2 - 0.5 * np.log(2 * math.pi * STD ** 2))
    np.testing.assert_allclose(jax.jit(dist.log_prob)(rho, theta), expected, rtol=1e-6)
    g = jax.grad(dist.log_prob)(rho, theta)
    np.testing.assert_allclose(g.mu, (t - MU) / STD ** 2, rtol=1e-5)
    np.testing.assert_allclose(g.std, (t - MU) ** 2 / STD ** 3 - 1 / STD, rtol=1e-5)


def test_sample_statistics():
    dist = diag_gaussian_distribution(MU, STD)
    keys = jax.random.split(jax.random.PRNGKey(1), 20000)
    th = np.asarray(jax.jit(jax.vmap(dist.sample, in_axes=(None, 0)))(dist.init(), keys))
    assert th.shape == (20000, 3) and th.dtype == np.float32
    np.testing.assert_allclose(th.mean(0), MU, atol=0.05)
    np.testing.assert_allclose(th.std(0), np.abs(STD), rtol=0.03)


def test_weighted_mle_vs_numpy_with_masked_garbage_rows():
    dist = diag_gaussian_distribution(MU, STD)
    rng = np.random.default_rng(0)
    thetas = rng.normal(size=(7, 3)).astype(np.float32)
    d = rng.uniform(0.1, 2.0, size=7).astype(np.float32)
    mask = np.array([1, 1, 1, 1, 1, 0, 0], bool)
    thetas_g, d_g = thetas.copy(), d.copy()
    thetas_g[~mask] = np.nan
    d_g[~mask] = np.nan
    rho = jax.jit(dist.mle)(jnp.asarray(thetas_g), jnp.asarray(d_g), jnp.asarray(mask))
    th, w = thetas[mask].astype(np.float64), d[mask].astype(np.float64)
    mu = (w[:, None] * th).sum(0) / w.sum()
    z = w.sum() - (w ** 2).sum() / w.sum()
    var = (w[:, None] * (th - mu) ** 2).sum(0) / z
    np.testing.assert_allclose(rho.mu, mu, rtol=1e-5)
    np.testing.assert_allclose(rho.std, np.sqrt(var), rtol=1e-5)
    # zero weights are equivalent to masking
    d0 = np.where(mask, d, 0.0).astype(np.float32)
    rho0 = dist.mle(jnp.asarray(thetas), jnp.asarray(d0))
    np.testing.assert_allclose(rho0.mu, mu, rtol=1e-5)
    np.testing.assert_allclose(rho0.std, np.sqrt(var), rtol=1e-5)


def test_unweighted_mle_is_mean_and_biased_std():
    dist = diag_gaussian_distribution(MU, STD)
    thetas = np.random.default_rng(2).normal(size=(6, 3)).astype(np.float32)
    mask = np.array([1, 1, 1, 1, 0, 0], bool)
    rho = dist.mle(jnp.asarray(thetas), None, jnp.asarray(mask))
    np.testing.assert_allclose(rho.mu, thetas[:4].mean(0), rtol=1e-5)
    np.testing.assert_allclose(rho.std, thetas[:4].std(0), rtol=1e-5)


def _np_weighted_mle(th, d):
    """spec §9.4 in float64: mu' = sum d theta / sum d, std'^2 = sum d (theta - mu')^2 / Z."""
    th, d = np.asarray(th, np.float64), np.asarray(d, np.float64)
    mu = d @ th / d.sum()
    z = d.sum() - (d ** 2).sum() / d.sum()
    return mu, np.sqrt(d @ (th - mu) ** 2 / z), (th - mu).T @ np.diag(d) @ (th - mu) / z


def _dominated_batch(top):
    """RWR beta = 0.7, one episode at J = -70 among 19 at J = -100 (others' d = e^-21 ~ 7.6e-10),
    plus two masked padding rows of garbage: float32 sum d - sum d^2/sum d cancels to 0."""
    th = np.random.default_rng(5).normal(size=(22, 3)).astype(np.float32)
    d = np.full(22, np.exp(np.float32(-21.0)), np.float32)
    d[top] = 1.0
    mask = np.arange(22) < 20
    th[~mask], d[~mask] = np.nan, 7.0
    return th, d, mask


def test_weighted_mle_dominated_weight_is_finite_and_matches_float64():
    mle = jax.jit(diag_gaussian_distribution(MU, STD).mle)
    for top in (0, 7, 19):
        th, d, mask = _dominated_batch(top)
        rho = mle(jnp.asarray(th), jnp.asarray(d), jnp.asarray(mask))
        mu, std, _ = _np_weighted_mle(th[mask], d[mask])
        assert np.all(np.isfinite(rho.std)), rho.std
        np.testing.assert_allclose(rho.mu, mu, rtol=1e-6)
        np.testing.assert_allclose(rho.std, std, rtol=1e-4)


def test_weighted_mle_wide_weight_range_matches_float64():
    """Ordinary weights over many orders of magnitude: float32 precision against float64."""
    rng = np.random.default_rng(6)
    th = rng.normal(size=(50, 3)).astype(np.float32) * 3 + 1
    d = np.exp(rng.uniform(-30.0, 0.0, size=50)).astype(np.float32)
    rho = jax.jit(diag_gaussian_distribution(MU, STD).mle)(jnp.asarray(th), jnp.asarray(d))
    mu, std, _ = _np_weighted_mle(th, d)
    np.testing.assert_allclose(rho.mu, mu, rtol=1e-5)
    np.testing.assert_allclose(rho.std, std, rtol=1e-5)


def test_weighted_mle_single_nonzero_weight_gives_nan_std_as_in_spec():
    """Exactly one non-zero weight: Z = 0 even in float64, std' = 0/0 = NaN (spec §9.4, M-2018);
    mu' is that row's theta."""
    th = np.random.default_rng(7).normal(size=(5, 3)).astype(np.float32)
    d = np.array([0.0, 0.0, 0.3, 0.0, 0.0], np.float32)
    rho = diag_gaussian_distribution(MU, STD).mle(jnp.asarray(th), jnp.asarray(d))
    np.testing.assert_array_equal(rho.mu, th[2])
    assert np.all(np.isnan(rho.std))


def test_diag_distribution_in_both_precisions(precision):
    """init() gives the compute dtype, sample draws in it; log_prob, its score and the weighted
    MLE match the float64 formulas to 1e-12 in float64."""
    cd = precision.compute
    tol = 1e-5 if precision.name == "float32" else 1e-12
    dist = diag_gaussian_distribution(MU, STD)
    rho = dist.init()
    assert rho.mu.dtype == cd and rho.std.dtype == cd
    assert jax.jit(dist.sample)(rho, jax.random.PRNGKey(0)).dtype == cd
    t = np.array([0.1, 0.4, 1.0])
    mu, sd = MU.astype(np.float64), STD.astype(np.float64)
    lp = jax.jit(dist.log_prob)(rho, jnp.asarray(t, cd))
    np.testing.assert_allclose(lp, np.sum(-0.5 * (t - mu) ** 2 / sd ** 2 - 0.5 * np.log(2 * math.pi * sd ** 2)),
                               rtol=tol)
    g = jax.jit(jax.grad(dist.log_prob))(rho, jnp.asarray(t, cd))
    np.testing.assert_allclose(g.mu, (t - mu) / sd ** 2, rtol=tol)
    np.testing.assert_allclose(g.std, (t - mu) ** 2 / sd ** 3 - 1 / sd, rtol=tol)
    rng = np.random.default_rng(8)
    th, d = rng.normal(size=(7, 3)), rng.uniform(0.1, 2.0, size=7)
    new = jax.jit(dist.mle)(jnp.asarray(th, cd), jnp.asarray(d, cd))
    assert new.mu.dtype == cd
    th, d = np.asarray(jnp.asarray(th, cd), np.float64), np.asarray(jnp.asarray(d, cd), np.float64)
    mu_w, std_w, _ = _np_weighted_mle(th, d)
    np.testing.assert_allclose(new.mu, mu_w, rtol=tol)
    np.testing.assert_allclose(new.std, std_w, rtol=tol)
