import math

import jax
import jax.numpy as jnp
import numpy as np

from hrljax.distributions import CholeskyGaussianRho, cholesky_gaussian_distribution

MU = np.array([0.5, -1.0, 2.0], np.float32)
L = np.array([[0.8, 0.0, 0.0], [0.3, 1.2, 0.0], [-0.4, 0.5, 0.6]], np.float32)


def _np_logpdf(theta, mu, L):
    S = L.astype(np.float64) @ L.T.astype(np.float64)
    d = theta.astype(np.float64) - mu
    return -0.5 * d @ np.linalg.solve(S, d) - 0.5 * np.linalg.slogdet(2 * math.pi * S)[1]


def test_log_prob_and_score():
    dist = cholesky_gaussian_distribution(MU, L)
    rho = dist.init()
    assert isinstance(rho, CholeskyGaussianRho)
    theta = jnp.array([0.1, 0.4, 1.0])
    np.testing.assert_allclose(jax.jit(dist.log_prob)(rho, theta), _np_logpdf(np.asarray(theta), MU, L),
                               rtol=1e-6)
    g = jax.grad(dist.log_prob)(rho, theta)
    S = L.astype(np.float64) @ L.T
    np.testing.assert_allclose(g.mu, np.linalg.solve(S, np.asarray(theta, np.float64) - MU), rtol=1e-5)
    assert np.all(np.asarray(g.chol)[np.triu_indices(3, 1)] == 0.0)  # upper triangle ignored
    # finite differences on a lower entry
    h = 1e-3
    up = rho._replace(chol=rho.chol.at[2, 1].add(h))
    dn = rho._replace(chol=rho.chol.at[2, 1].add(-h))
    fd = (_np_logpdf(np.asarray(theta), MU, np.asarray(up.chol)) -
          _np_logpdf(np.asarray(theta), MU, np.asarray(dn.chol))) / (2 * h)
    np.testing.assert_allclose(g.chol[2, 1], fd, rtol=1e-3)


def test_sample_covariance():
    dist = cholesky_gaussian_distribution(MU, L)
    keys = jax.random.split(jax.random.PRNGKey(0), 40000)
    th = np.asarray(jax.jit(jax.vmap(dist.sample, in_axes=(None, 0)))(dist.init(), keys))
    assert th.dtype == np.float32
    np.testing.assert_allclose(th.mean(0), MU, atol=0.03)
    np.testing.assert_allclose(np.cov(th, rowvar=False), L.astype(np.float64) @ L.T, atol=0.05)


def test_weighted_mle_matches_numpy():
    rng = np.random.default_rng(3)
    th = rng.normal(size=(9, 3)).astype(np.float32)
    w = rng.uniform(0.1, 2.0, size=9).astype(np.float32)
    garbage = np.full((2, 3), np.nan, np.float32)
    dist = cholesky_gaussian_distribution(np.zeros(3), 1.0)
    mask = np.r_[np.ones(9, bool), np.zeros(2, bool)]
    rho = jax.jit(dist.mle)(jnp.asarray(np.r_[th, garbage]), jnp.asarray(np.r_[w, [5.0, 5.0]]),
                            jnp.asarray(mask))
    t, d = th.astype(np.float64), w.astype(np.float64)
    mu = d @ t / d.sum()
    Z = d.sum() - (d ** 2).sum() / d.sum()
    S = (t - mu).T @ np.diag(d) @ (t - mu) / Z
    np.testing.assert_allclose(rho.mu, mu, rtol=1e-5)
    np.testing.assert_allclose(np.asarray(rho.chol, np.float64), np.linalg.cholesky(S), rtol=1e-4, atol=1e-6)
    # unweighted: mean and unbiased covariance
    rho_u = dist.mle(jnp.asarray(th))
    np.testing.assert_allclose(rho_u.mu, t.mean(0), rtol=1e-5, atol=1e-7)
    np.testing.assert_allclose(np.asarray(rho_u.chol, np.float64),
                               np.linalg.cholesky(np.cov(t, rowvar=False)), rtol=1e-4, atol=1e-6)


def test_jitter_regularises_a_singular_covariance():
    th = jnp.asarray(np.random.default_rng(0).normal(size=(2, 4)), jnp.float32)  # 2 samples in 4-D
    bad = cholesky_gaussian_distribution(np.zeros(4), 1.0).mle(th, jnp.ones(2))
    assert not np.all(np.isfinite(bad.chol))
    good = cholesky_gaussian_distribution(np.zeros(4), 1.0, jitter=1e-3).mle(th, jnp.ones(2))
    assert np.all(np.isfinite(good.chol))


def test_weighted_mle_dominated_weight_is_finite_and_matches_float64():
    """One weight ~1.3e9 times the 19 others (RWR beta = 0.7, J = -70 vs -100) plus masked
    garbage rows: float32 sum d - sum d^2/sum d cancels to 0; the normalised form does not."""
    th = np.random.default_rng(5).normal(size=(22, 3)).astype(np.float32)
    d = np.full(22, np.exp(np.float32(-21.0)), np.float32)
    d[7] = 1.0
    mask = np.arange(22) < 20
    th[~mask], d[~mask] = np.nan, 7.0
    rho = jax.jit(cholesky_gaussian_distribution(np.zeros(3), 1.0).mle)(
        jnp.asarray(th), jnp.asarray(d), jnp.asarray(mask))
    t, w = th[mask].astype(np.float64), d[mask].astype(np.float64)
    mu = w @ t / w.sum()
    Z = w.sum() - (w ** 2).sum() / w.sum()
    S = (t - mu).T @ np.diag(w) @ (t - mu) / Z
    assert np.all(np.isfinite(rho.chol)), rho.chol
    np.testing.assert_allclose(rho.mu, mu, rtol=1e-6)
    np.testing.assert_allclose(np.asarray(rho.chol, np.float64), np.linalg.cholesky(S), rtol=1e-4, atol=1e-6)


def test_cholesky_distribution_in_both_precisions(precision):
    """init() gives the compute dtype, sample draws in it; log_prob and the weighted MLE match
    the float64 formulas to 1e-12 in float64."""
    cd = precision.compute
    tol = 1e-5 if precision.name == "float32" else 1e-12
    dist = cholesky_gaussian_distribution(MU, L)
    rho = dist.init()
    assert rho.mu.dtype == cd and rho.chol.dtype == cd
    assert jax.jit(dist.sample)(rho, jax.random.PRNGKey(0)).dtype == cd
    theta = np.array([0.1, 0.4, 1.0])
    lp = jax.jit(dist.log_prob)(rho, jnp.asarray(theta, cd))
    assert lp.dtype == cd
    np.testing.assert_allclose(lp, _np_logpdf(theta, MU.astype(np.float64), L), rtol=tol)
    rng = np.random.default_rng(3)
    th, w = rng.normal(size=(9, 3)), rng.uniform(0.1, 2.0, size=9)
    new = jax.jit(dist.mle)(jnp.asarray(th, cd), jnp.asarray(w, cd))
    assert new.chol.dtype == cd
    t, d = np.asarray(jnp.asarray(th, cd), np.float64), np.asarray(jnp.asarray(w, cd), np.float64)
    mu = d @ t / d.sum()
    S = (t - mu).T @ np.diag(d) @ (t - mu) / (d.sum() - (d ** 2).sum() / d.sum())
    Lw = np.linalg.cholesky(S)
    np.testing.assert_allclose(new.mu, mu, rtol=tol)
    assert np.linalg.norm(np.asarray(new.chol, np.float64) - Lw) <= 10 * tol * np.linalg.norm(Lw)
