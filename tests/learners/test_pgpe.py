import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from hrljax import features as F
from hrljax.distributions import DiagGaussianRho, diag_gaussian_distribution
from hrljax.learners import Dataset, EpisodeTable, PGPEState, StepBuffer, adaptive_step, pgpe
from hrljax.policies import abs_linear, deterministic_linear

MU = np.array([0.5, -1.0], np.float32)
STD = np.array([0.8, 1.3], np.float32)
THETAS = np.array([[0.9, -0.2], [0.1, -2.5], [1.7, -1.1], [0.4, 0.6]], np.float32)
J = np.array([1.5, -0.7, 3.2, 0.4], np.float32)
CAP = 6


def _empty_steps():
    z = jnp.zeros((0, 1), jnp.float32)
    return StepBuffer(z, z, jnp.zeros((0,)), z, jnp.zeros((0,), bool), jnp.zeros((0,), bool))


def _dataset(compute=np.float32, index=np.int32):
    th = np.full((CAP, 2), np.nan, compute)  # invalid rows hold garbage
    j = np.full((CAP,), np.nan, compute)
    th[:4], j[:4] = THETAS, J
    return Dataset(_empty_steps(), jnp.asarray(0, index),
                   EpisodeTable(jnp.asarray(j), jnp.asarray(th)), jnp.asarray(4, index))


def _np_gradient():
    t, mu, sd, Jd = (x.astype(np.float64) for x in (THETAS, MU, STD, J))
    grad = np.concatenate([(t - mu) / sd ** 2, (t - mu) ** 2 / sd ** 3 - 1 / sd], axis=1)
    b = np.mean(Jd[:, None] * grad ** 2, 0) / np.mean(grad ** 2, 0)
    b = np.where(np.isfinite(b), b, 0.0)
    g = np.mean(grad * (Jd[:, None] - b), 0)
    return g[:2], g[2:]


@pytest.mark.parametrize("opt", ["sgd", "adaptive"])
def test_one_update_matches_numpy(opt, precision):
    eps = 2.0
    tx = optax.sgd(1.0) if opt == "sgd" else adaptive_step(eps)
    learner = pgpe(abs_linear(F.identity(2)), diag_gaussian_distribution(MU, STD), tx, 0.99)
    assert not learner.needs_steps and learner.gamma == 0.99
    state = learner.init(jax.random.PRNGKey(0))
    assert isinstance(state, PGPEState) and isinstance(state.rho, DiagGaussianRho)
    new = jax.jit(learner.fit)(state, _dataset(precision.compute, precision.index))
    assert new.rho.mu.dtype == precision.compute and state.theta.dtype == precision.compute
    gm, gs = _np_gradient()
    if opt == "adaptive":
        norm = np.sqrt((gm ** 2).sum() + (gs ** 2).sum())
        gm, gs = np.sqrt(eps) * gm / norm, np.sqrt(eps) * gs / norm
    got = np.concatenate([np.asarray(new.rho.mu, np.float64) - MU,
                          np.asarray(new.rho.std, np.float64) - STD])
    want = np.concatenate([gm, gs])
    tol = 1e-5 if precision.name == "float32" else 1e-10
    assert np.linalg.norm(got - want) <= tol * np.linalg.norm(want)
    np.testing.assert_array_equal(new.theta, state.theta)


def test_episode_start_act_and_info():
    learner = pgpe(abs_linear(F.identity(2), sign=-1.0), diag_gaussian_distribution(MU, STD),
                   adaptive_step(1.0), 0.99)
    state = learner.init(jax.random.PRNGKey(0))
    s1 = jax.jit(learner.episode_start)(state, jax.random.PRNGKey(1))
    assert s1.theta.shape == (2,)
    assert not np.allclose(s1.theta, state.theta)
    np.testing.assert_array_equal(learner.episode_info(s1), s1.theta)
    obs = jnp.array([1.0, 2.0])
    a = learner.act(s1, obs, jax.random.PRNGKey(5))
    np.testing.assert_allclose(a, [-np.dot(np.abs(s1.theta), [1.0, 2.0])], rtol=1e-6)


def test_improves_on_one_step_bandit():
    """theta ~ N(mu, sigma), a = theta, J = -(a - 2)^2: mu moves towards 2."""
    n_eps = 32
    learner = pgpe(deterministic_linear(F.constant(), 1), diag_gaussian_distribution([0.0], [1.0]),
                   adaptive_step(0.04), 1.0)

    @jax.jit
    def iteration(state, key):
        keys = jax.random.split(key, n_eps)
        states = jax.vmap(learner.episode_start, in_axes=(None, 0))(state, keys)
        a = jax.vmap(learner.act, in_axes=(0, None, None))(states, jnp.zeros((1,)), key)
        J = -jnp.square(a[:, 0] - 2.0)
        info = jax.vmap(learner.episode_info)(states)
        data = Dataset(_empty_steps(), jnp.int32(0), EpisodeTable(J, info), jnp.int32(n_eps))
        return learner.fit(state, data)

    state = learner.init(jax.random.PRNGKey(0))
    for key in jax.random.split(jax.random.PRNGKey(7), 30):
        state = iteration(state, key)
    mu = float(state.rho.mu[0])
    assert abs(mu - 2.0) < 0.75, mu


def test_all_failing_batch_gives_a_full_step_in_float32_and_almost_none_in_float64(x64):
    """Every episode at J = -100 exactly: the exact PGPE direction is 0 (b = J). In float32 the
    baseline-corrected returns J - b are rounding noise, which the adaptive step (eq. 5.2) scales
    to a full step of length sqrt(eps); in float64 the noise is ~1e-14, lambda hits its 1e-8 floor
    and the step is (nearly) zero -- the mechanism that kept the flat thesis baselines from
    learning in float32."""
    from hrljax import precision

    n, dim, eps = 25, 6, 0.1
    th = np.random.default_rng(0).normal(size=(n, dim))
    steps = {}
    for name in ("float32", "float64", "mixed"):
        with precision.use(name) as p:
            learner = pgpe(deterministic_linear(F.identity(dim), 1),
                           diag_gaussian_distribution(np.zeros(dim), np.ones(dim)), adaptive_step(eps), 0.99)
            state = learner.init(jax.random.PRNGKey(0))
            data = Dataset(_empty_steps(), np.asarray(0, p.index),
                           EpisodeTable(np.full(n, -100.0, p.compute), th.astype(p.compute)), np.asarray(n, p.index))
            new = jax.jit(learner.fit)(state, data)
        steps[name] = np.sqrt(sum(np.sum((np.asarray(a, np.float64) - np.asarray(b, np.float64)) ** 2)
                                  for a, b in zip(new.rho, state.rho)))
    assert abs(steps["float32"] - np.sqrt(eps)) < 1e-6, steps
    assert steps["float64"] < 1e-5 and steps["mixed"] < 1e-5, steps
