import jax
import jax.numpy as jnp
import numpy as np
import pytest

from hrljax import features as F
from hrljax.distributions import diag_gaussian_distribution
from hrljax.learners import (ETA_MIN, Dataset, EpisodeTable, PGPEState, StepBuffer, reps, reps_dual,
                             reps_dual_grad, reps_eta, reps_weights)
from hrljax.policies import deterministic_linear

MU = np.array([0.5, -1.0, 0.2], np.float32)
STD = np.array([0.8, 1.3, 0.4], np.float32)
THETAS = np.array([[0.9, -0.2, 0.1], [0.1, -2.5, 0.6], [1.7, -1.1, -0.3], [0.4, 0.6, 0.2],
                   [-0.6, -1.9, 0.5], [1.2, 0.3, 0.0]], np.float32)
J = np.array([-3.1, -0.4, -1.7, -2.2, -0.9, -5.0], np.float32)
CAP = 8


def _empty_steps():
    z = jnp.zeros((0, 1), jnp.float32)
    return StepBuffer(z, z, jnp.zeros((0,)), z, jnp.zeros((0,), bool), jnp.zeros((0,), bool))


def _table(J=J, thetas=THETAS, dtype=np.float32):
    th = np.full((CAP, thetas.shape[1]), np.nan, dtype)
    j = np.full((CAP,), np.nan, dtype)
    th[:len(J)], j[:len(J)] = thetas, J
    return jnp.asarray(j), jnp.asarray(th), np.arange(CAP) < len(J)


def _dataset(J=J, compute=np.float32, index=np.int32):
    j, th, _ = _table(J, dtype=compute)
    return Dataset(_empty_steps(), jnp.asarray(0, index), EpisodeTable(j, th), jnp.asarray(len(J), index))


def _tol(p):
    return 1e-5 if p.name == "float32" else 1e-10


def _np_eta(J, eps):
    """eta* in float64: g'(eta) = eps + log m0 - m1/(eta m0) is increasing; bisection on log eta,
    200 halvings of a bracket ~30 wide, i.e. down to adjacent doubles: the root of g' to machine
    precision."""
    J = np.asarray(J, np.float64)
    d = J - J.max()

    def gp(eta):
        e = np.exp(d / eta)
        return eps + np.log(e.mean()) - (e * d).mean() / (eta * e.mean())

    lo, hi = np.log(np.finfo(np.float32).eps), np.log(1e6)
    if gp(np.exp(lo)) >= 0:
        return np.exp(lo)
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        lo, hi = (lo, mid) if gp(np.exp(mid)) >= 0 else (mid, hi)
    return np.exp(0.5 * (lo + hi))


def _np_reps_update(eps):
    eta = _np_eta(J, eps)
    d = np.exp((J.astype(np.float64) - J.max()) / eta)
    t = THETAS.astype(np.float64)
    mu = d @ t / d.sum()
    Z = d.sum() - (d ** 2).sum() / d.sum()
    std = np.sqrt(d @ (t - mu) ** 2 / Z)
    return eta, d, mu, std


def test_one_update_matches_numpy(precision):
    eps = 0.7
    learner = reps(deterministic_linear(F.constant(), 3),
                   diag_gaussian_distribution(MU, STD), eps, 0.99)
    assert not learner.needs_steps
    state = learner.init(jax.random.PRNGKey(0))
    assert isinstance(state, PGPEState) and state.opt_state == ()
    new = jax.jit(learner.fit)(state, _dataset(compute=precision.compute, index=precision.index))
    assert new.rho.mu.dtype == precision.compute
    _, _, mu, std = _np_reps_update(eps)
    np.testing.assert_allclose(new.rho.mu, mu, rtol=1e-5)
    np.testing.assert_allclose(new.rho.std, std, rtol=1e-5)
    got, want = np.concatenate([new.rho.mu, new.rho.std]), np.concatenate([mu, std])
    assert np.linalg.norm(got - want) <= _tol(precision) * np.linalg.norm(want)
    np.testing.assert_array_equal(new.theta, state.theta)


@pytest.mark.parametrize("eps", [0.05, 1.0, 1.6])
def test_eta_solves_the_dual_and_weights_meet_the_kl_bound(eps, precision):
    cd = precision.compute
    j, _, mask = _table(dtype=cd)
    eta = float(jax.jit(reps_eta, static_argnums=2)(j, mask, eps))
    eta64, d64, _, _ = _np_reps_update(eps)
    np.testing.assert_allclose(eta, eta64, rtol=_tol(precision))
    kl_tol = 1e-4 if precision.name == "float32" else 1e-12
    # g'(eta*) = 0 (interior optimum): eps - KL = 0
    assert abs(float(reps_dual_grad(jnp.asarray(eta, cd), j, mask, eps))) < kl_tol
    # g is minimal at eta*
    g = lambda e: float(reps_dual(jnp.asarray(e, cd), j, mask, eps))
    assert g(eta) <= min(g(eta * 1.05), g(eta / 1.05)) + (1e-6 if precision.name == "float32" else 1e-14)
    d = np.asarray(reps_weights(j, mask, eps), np.float64)
    assert np.all(d[6:] == 0.0)
    p = d[:6] / d[:6].sum()
    kl = float(np.sum(p * np.log(6 * p)))
    assert kl <= eps + kl_tol and abs(kl - eps) < kl_tol
    np.testing.assert_allclose(d[:6], d64, rtol=_tol(precision))


def test_eta_at_the_bound_when_the_kl_cannot_be_reached(precision):
    j, _, mask = _table(dtype=precision.compute)
    eps = 2.0  # > log 6: even the greedy one-hot weights have KL = log 6 < eps

    @jax.jit
    def solve(j, mask):
        eta = reps_eta(j, mask, eps)
        return (eta, reps_dual_grad(eta, j, mask, eps), reps_weights(j, mask, eps),
                reps_weights(jnp.full((CAP,), -2.0), mask, 1.0))

    eta, gp, d, d_eq = solve(j, mask)
    assert float(eta) == np.float32(ETA_MIN) == 2.0 ** -23  # the same bound in every precision
    assert eta.dtype == precision.compute
    assert float(gp) >= 0.0
    np.testing.assert_array_equal(d, np.eye(CAP)[1])  # all the weight on the best episode
    # equal returns: uniform weights
    d_eq = np.asarray(d_eq)
    np.testing.assert_array_equal(d_eq, np.r_[np.ones(6), np.zeros(2)])


def test_episode_start_draws_theta_and_info_is_theta():
    learner = reps(deterministic_linear(F.identity(3), 1), diag_gaussian_distribution(MU, STD), 1.0, 0.99)
    state = learner.init(jax.random.PRNGKey(0))
    s1 = jax.jit(learner.episode_start)(state, jax.random.PRNGKey(3))
    assert not np.allclose(s1.theta, state.theta)
    np.testing.assert_array_equal(learner.episode_info(s1), s1.theta)
    obs = jnp.array([1.0, 2.0, -1.0])
    np.testing.assert_allclose(learner.act(s1, obs, jax.random.PRNGKey(9)), [np.dot(s1.theta, obs)], rtol=1e-6)


def test_improves_on_one_step_bandit():
    """theta ~ N(mu, sigma), J = -(theta - 2)^2: mu moves to 2 (4 seeds vmapped)."""
    n_eps = 20
    learner = reps(deterministic_linear(F.constant(), 1), diag_gaussian_distribution([0.0], [1.0]), 1.0, 1.0)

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
    assert np.all(np.abs(mu - 2.0) < 0.2), mu
