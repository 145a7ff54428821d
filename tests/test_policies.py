import math

import jax
import jax.numpy as jnp
import numpy as np

from hrljax import features as F
from hrljax.policies import GaussianParams, abs_linear, deterministic_linear, diag_gaussian

FEATS = F.select([0, 1])  # phi(s) = (s0, s1)
W = np.array([[0.5, -1.0], [2.0, 0.25]], np.float32)
STD = np.array([0.7, -1.3], np.float32)  # negative std is allowed: only std^2 matters


def _np_log_prob(W, std, phi, a):
    mu = W @ phi
    var = std ** 2
    return float(np.sum(-0.5 * (a - mu) ** 2 / var - 0.5 * np.log(2 * math.pi * var)))


def test_diag_gaussian_log_prob_mean_and_params():
    pol = diag_gaussian(FEATS, W, STD)
    params = pol.init()
    assert isinstance(params, GaussianParams)
    assert params.W.shape == (2, 2) and params.std.shape == (2,)
    s = jnp.array([0.3, -2.0, 9.0])
    a = jnp.array([1.0, -0.4])
    phi = np.array([0.3, -2.0])
    np.testing.assert_allclose(pol.mean(params, s), W @ phi, rtol=1e-6)
    np.testing.assert_allclose(
        jax.jit(pol.log_prob)(params, s, a), _np_log_prob(W, STD, phi, np.asarray(a)), rtol=1e-6)


def test_diag_gaussian_score_matches_analytic():
    pol = diag_gaussian(FEATS, W, STD)
    params = pol.init()
    s, a = jnp.array([0.3, -2.0]), jnp.array([1.0, -0.4])
    g = jax.grad(pol.log_prob)(params, s, a)
    phi = np.array([0.3, -2.0])
    diff = np.asarray(a) - W @ phi
    np.testing.assert_allclose(g.W, np.outer(diff / STD ** 2, phi), rtol=1e-5)
    np.testing.assert_allclose(g.std, -1 / STD + diff ** 2 / STD ** 3, rtol=1e-5)


def test_diag_gaussian_sample_statistics():
    pol = diag_gaussian(FEATS, W, STD)
    params = pol.init()
    s = jnp.array([1.0, 1.0])
    keys = jax.random.split(jax.random.PRNGKey(0), 20000)
    acts = np.asarray(jax.jit(jax.vmap(pol.sample, in_axes=(None, None, 0)))(params, s, keys))
    assert acts.shape == (20000, 2) and acts.dtype == np.float32
    np.testing.assert_allclose(acts.mean(0), W @ np.ones(2), atol=0.05)
    np.testing.assert_allclose(acts.std(0), np.abs(STD), rtol=0.03)


def test_deterministic_policies():
    s = jnp.array([2.0, -3.0])
    lin = deterministic_linear(FEATS, 3)
    assert lin.n_params == 6
    theta = jnp.arange(6, dtype=jnp.float32)
    np.testing.assert_allclose(lin.apply(theta, s), np.arange(6).reshape(3, 2) @ [2.0, -3.0])
    for sign in (1.0, -1.0):
        pol = abs_linear(FEATS, sign=sign)
        assert pol.n_params == 2
        out = jax.jit(pol.apply)(jnp.array([-0.5, 2.0]), s)
        assert out.shape == (1,)
        np.testing.assert_allclose(out, [sign * (0.5 * 2.0 + 2.0 * -3.0)])


def test_policies_in_both_precisions(precision):
    """init() gives the compute dtype; log_prob, its score and sample follow the parameters;
    float64 matches the numpy formulas to 1e-12."""
    from hrljax.policies import gaussian

    cd = precision.compute
    tol = 1e-6 if precision.name == "float32" else 1e-12
    s, a = jnp.asarray([0.3, -2.0], cd), jnp.asarray([1.0, -0.4], cd)
    phi, av = np.array([0.3, -2.0]), np.array([1.0, -0.4])
    W64, std64 = W.astype(np.float64), STD.astype(np.float64)
    pol = diag_gaussian(FEATS, W, STD)
    params = pol.init()
    assert params.W.dtype == cd and params.std.dtype == cd
    lp = jax.jit(pol.log_prob)(params, s, a)
    assert lp.dtype == cd
    np.testing.assert_allclose(lp, _np_log_prob(W64, std64, phi, av), rtol=tol)
    g = jax.jit(jax.grad(pol.log_prob))(params, s, a)
    diff = av - W64 @ phi
    np.testing.assert_allclose(g.W, np.outer(diff / std64 ** 2, phi), rtol=10 * tol)
    np.testing.assert_allclose(g.std, -1 / std64 + diff ** 2 / std64 ** 3, rtol=10 * tol)
    assert jax.jit(pol.sample)(params, s, jax.random.PRNGKey(0)).dtype == cd
    sigma = np.array([[0.5, 0.2], [0.2, 0.8]])
    full = gaussian(FEATS, W, sigma)
    Wf = full.init()
    assert Wf.dtype == cd and jax.jit(full.sample)(Wf, s, jax.random.PRNGKey(0)).dtype == cd
    d = av - W64 @ phi
    want = -0.5 * d @ np.linalg.solve(sigma, d) - 0.5 * np.linalg.slogdet(2 * math.pi * sigma)[1]
    np.testing.assert_allclose(jax.jit(full.log_prob)(Wf, s, a), want, rtol=tol)
