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
