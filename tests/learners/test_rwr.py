import jax
import jax.numpy as jnp
import numpy as np

from hrljax import features as F
from hrljax.distributions import cholesky_gaussian_distribution, diag_gaussian_distribution
from hrljax.learners import Dataset, EpisodeTable, PGPEState, StepBuffer, rwr, rwr_weights
from hrljax.policies import deterministic_linear

MU = np.array([0.5, -1.0, 0.2], np.float32)
STD = np.array([0.8, 1.3, 0.4], np.float32)
THETAS = np.array([[0.9, -0.2, 0.1], [0.1, -2.5, 0.6], [1.7, -1.1, -0.3], [0.4, 0.6, 0.2],
                   [-0.6, -1.9, 0.5], [1.2, 0.3, 0.0]], np.float32)
J = np.array([-3.1, -0.4, -1.7, -2.2, -0.9, -5.0], np.float32)
CAP = 8
BETA = 0.7


def _empty_steps():
    z = jnp.zeros((0, 1), jnp.float32)
    return StepBuffer(z, z, jnp.zeros((0,)), z, jnp.zeros((0,), bool), jnp.zeros((0,), bool))


def _dataset(compute=np.float32, index=np.int32):
    th = np.full((CAP, 3), np.nan, compute)
    j = np.full((CAP,), np.nan, compute)
    th[:6], j[:6] = THETAS, J
    return Dataset(_empty_steps(), jnp.asarray(0, index), EpisodeTable(jnp.asarray(j), jnp.asarray(th)),
                   jnp.asarray(6, index))


def _np_Z(d):
    """Z = sum d - sum d^2 / sum d = sum_i d_i sum_{j != i} d_j / sum d in float64, in the second
    form (no cancellation: the reference for float64 fits)."""
    others = np.array([np.sum(np.delete(d, i)) for i in range(d.size)])
    return np.sum(d * others) / np.sum(d)


def _rel(got, want):
    got, want = np.ravel(np.asarray(got, np.float64)), np.ravel(want)
    return np.linalg.norm(got - want) / np.linalg.norm(want)


def _tol(p):
    return 1e-5 if p.name == "float32" else 1e-10


def test_weights_are_exp_beta_advantage(precision):
    ds = _dataset(precision.compute, precision.index)
    d = np.asarray(jax.jit(rwr_weights, static_argnums=2)(ds.episodes.J, np.arange(CAP) < 6, BETA))
    want = np.exp(BETA * (J.astype(np.float64) - J.max()))
    np.testing.assert_allclose(d[:6], want, rtol=1e-6 if precision.name == "float32" else 1e-12)
    assert np.all(d[6:] == 0.0) and d.max() == 1.0 and d.dtype == precision.compute


def test_one_update_matches_numpy(precision):
    learner = rwr(deterministic_linear(F.constant(), 3), diag_gaussian_distribution(MU, STD), BETA, 0.99)
    state = learner.init(jax.random.PRNGKey(0))
    assert isinstance(state, PGPEState) and state.opt_state == () and not learner.needs_steps
    new = jax.jit(learner.fit)(state, _dataset(precision.compute, precision.index))
    assert new.rho.mu.dtype == precision.compute
    d = np.exp(BETA * (J.astype(np.float64) - J.max()))
    t = THETAS.astype(np.float64)
    mu = d @ t / d.sum()
    Z = d.sum() - (d ** 2).sum() / d.sum()
    np.testing.assert_allclose(new.rho.mu, mu, rtol=1e-5)
    np.testing.assert_allclose(new.rho.std, np.sqrt(d @ (t - mu) ** 2 / Z), rtol=1e-5)
    np.testing.assert_array_equal(new.theta, state.theta)
    std = np.sqrt(d @ (t - mu) ** 2 / _np_Z(d))
    assert _rel(np.r_[new.rho.mu, new.rho.std], np.r_[mu, std]) <= _tol(precision)


def test_one_update_with_the_cholesky_distribution(precision):
    learner = rwr(deterministic_linear(F.constant(), 3), cholesky_gaussian_distribution(MU, STD), BETA, 0.99)
    state = learner.init(jax.random.PRNGKey(0))
    new = jax.jit(learner.fit)(state, _dataset(precision.compute, precision.index))
    assert new.rho.chol.dtype == precision.compute
    d = np.exp(BETA * (J.astype(np.float64) - J.max()))
    t = THETAS.astype(np.float64)
    mu = d @ t / d.sum()
    Z = d.sum() - (d ** 2).sum() / d.sum()
    S = (t - mu).T @ np.diag(d) @ (t - mu) / Z
    np.testing.assert_allclose(new.rho.mu, mu, rtol=1e-5)
    np.testing.assert_allclose(np.asarray(new.rho.chol, np.float64), np.linalg.cholesky(S), rtol=1e-4, atol=1e-6)
    L = np.linalg.cholesky((t - mu).T @ np.diag(d) @ (t - mu) / _np_Z(d))
    assert _rel(new.rho.mu, mu) <= _tol(precision) and _rel(new.rho.chol, L) <= _tol(precision)


def test_update_with_one_dominating_episode_stays_finite(precision):
    """beta = 0.7, one episode at J = -70 among 19 at J = -100 (padded table): the others get
    d = e^-21 ~ 7.6e-10; float32 Z = sum d - sum d^2/sum d used to cancel to 0 (std = inf, then
    NaN parameters). std must match the float64 formula (Z ~ 2.9e-8)."""
    n, cap = 20, 24
    th = np.full((cap, 3), np.nan, np.float32)
    th[:n] = np.random.default_rng(4).normal(size=(n, 3))
    j = np.full((cap,), np.nan, np.float32)
    j[:n] = -100.0
    j[7] = -70.0
    cd, ix = precision.compute, precision.index
    data = Dataset(_empty_steps(), jnp.asarray(0, ix), EpisodeTable(jnp.asarray(j, cd), jnp.asarray(th, cd)),
                   jnp.asarray(n, ix))
    learner = rwr(deterministic_linear(F.constant(), 3), diag_gaussian_distribution(MU, STD), BETA, 0.99)
    new = jax.jit(learner.fit)(learner.init(jax.random.PRNGKey(0)), data)
    d = np.exp(BETA * (j[:n].astype(np.float64) - j[:n].max()))
    t = th[:n].astype(np.float64)
    mu = d @ t / d.sum()
    Z = d.sum() - (d ** 2).sum() / d.sum()
    assert np.all(np.isfinite(new.rho.std)), new.rho.std
    np.testing.assert_allclose(new.rho.mu, mu, rtol=1e-6)
    np.testing.assert_allclose(new.rho.std, np.sqrt(d @ (t - mu) ** 2 / Z), rtol=1e-3)
    if precision.name == "float64":  # against Z without cancellation
        std = np.sqrt(d @ (t - mu) ** 2 / _np_Z(d))
        assert _rel(np.r_[new.rho.mu, new.rho.std], np.r_[mu, std]) <= 1e-10


def test_improves_on_one_step_bandit():
    """theta ~ N(mu, sigma), J = -(theta - 2)^2: mu moves to 2 (4 seeds vmapped)."""
    n_eps = 20
    learner = rwr(deterministic_linear(F.constant(), 1), diag_gaussian_distribution([0.0], [1.0]), 2.0, 1.0)

    def run(key):
        def one_fit(state, key):
            keys = jax.random.split(key, n_eps)
            th = jax.vmap(lambda k: learner.episode_info(learner.episode_start(state, k)))(keys)
            Jb = -jnp.square(th[:, 0] - 2.0)
            data = Dataset(_empty_steps(), jnp.int32(0), EpisodeTable(Jb, th), jnp.int32(n_eps))
            return learner.fit(state, data), None

        state, _ = jax.lax.scan(one_fit, learner.init(key), jax.random.split(key, 15))
        return state.rho.mu[0]

    mu = np.asarray(jax.jit(jax.vmap(run))(jax.random.split(jax.random.PRNGKey(0), 4)))
    assert np.all(np.abs(mu - 2.0) < 0.3), mu
