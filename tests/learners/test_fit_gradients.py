"""One fit of PGPE, REPS, RWR and GPOMDP is differentiable: ``jax.grad`` and ``jax.jacfwd`` of the
fitted state w.r.t. the hyper-parameters held in the state and the dataset's floating fields
agree with central finite differences (float64)."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.flatten_util import ravel_pytree

from hrljax import features as F
from hrljax import precision as hp
from hrljax.distributions import diag_gaussian_distribution
from hrljax.learners import (ETA_MIN, Dataset, EpisodeTable, GPOMDPState, StepBuffer, adaptive_step, gpomdp, pgpe, reps,
                             reps_dual_grad, reps_eta, rwr)
from hrljax.learners.adaptive import AdaptiveStepState
from hrljax.learners.reps import _reps_eta_bisection
from hrljax.policies import deterministic_linear, diag_gaussian

MU = np.array([0.5, -1.0, 0.2])
STD = np.array([0.8, 1.3, 0.4])
THETAS = np.array([[0.9, -0.2, 0.1], [0.1, -2.5, 0.6], [1.7, -1.1, -0.3], [0.4, 0.6, 0.2],
                   [-0.6, -1.9, 0.5], [1.2, 0.3, 0.0]])
J = np.array([-3.1, -0.4, -1.7, -2.2, -0.9, -5.0])
CAP = 8  # rows 6, 7 of the episode table are invalid and hold NaN
TOL = 1e-5


@pytest.fixture
def f64(x64):
    with hp.use("float64") as p:
        yield p


def _episodes(J=J, thetas=THETAS):
    j = np.full((CAP,), np.nan)
    th = np.full((CAP, thetas.shape[1]), np.nan)
    j[:len(J)], th[:len(J)] = J, thetas
    return jnp.asarray(j), jnp.asarray(th)


def _episode_dataset(j, th, n_episodes):
    z = jnp.zeros((0, 1))
    steps = StepBuffer(z, z, jnp.zeros((0,)), z, jnp.zeros((0,), bool), jnp.zeros((0,), bool))
    return Dataset(steps, jnp.asarray(0), EpisodeTable(j, th), n_episodes)


def _check(f, x, n, h=1e-5, tol=TOL):
    """Reverse and forward mode gradients of the scalar ``f(x, n)`` (``x`` a dict of arrays, ``n``
    the dataset's row count, a traced argument as in a compiled run) against central finite
    differences, group by group; each group's gradient must be non-zero."""
    flat, unravel = ravel_pytree(x)
    n = jnp.asarray(n)
    F_ = lambda v, n: f(unravel(v), n)
    f_jit = jax.jit(F_)
    rev = np.asarray(jax.jit(jax.grad(F_))(flat, n))
    fwd = np.asarray(jax.jit(jax.jacfwd(F_))(flat, n))
    v0 = np.asarray(flat)
    fd = np.empty_like(v0)
    for i in range(v0.size):
        e = np.zeros_like(v0)
        e[i] = h
        fd[i] = (float(f_jit(jnp.asarray(v0 + e), n)) - float(f_jit(jnp.asarray(v0 - e), n))) / (2 * h)
    rev, fwd, fd = unravel(jnp.asarray(rev)), unravel(jnp.asarray(fwd)), unravel(jnp.asarray(fd))
    for name in x:
        want = np.asarray(fd[name])
        assert np.linalg.norm(want) > 1e-3, name  # the derivative is there, so the test can fail
        for mode, got in (("grad", rev[name]), ("jacfwd", fwd[name])):
            got = np.asarray(got)
            assert np.all(np.isfinite(got)), (name, mode, got)
            err = np.linalg.norm(got - want) / np.linalg.norm(want)
            assert err < tol, (name, mode, err, got, want)
    return rev


def _objective(leaves, seed=0):
    """A fixed random linear functional of a pytree: sum_k v_k . leaf_k."""
    flat = ravel_pytree(leaves)[0]
    v = np.random.default_rng(seed).normal(size=flat.shape)
    return jnp.dot(flat, v)


def _parameter_exploring_case(learner, set_hyper, name, value, with_mu=False):
    """f(x) = v . rho' of one fit and its point x: the hyper-parameter ``name``, J, the thetas
    (and, ``with_mu``, the mean of rho before the fit)."""
    state = learner.init(jax.random.PRNGKey(0))
    j, th = _episodes()

    def f(x, n_episodes):
        s = set_hyper(state, x[name])
        if with_mu:
            s = s._replace(rho=s.rho._replace(mu=x["mu"]))
        return _objective(learner.fit(s, _episode_dataset(x["J"], x["theta"], n_episodes)).rho)

    x = {name: jnp.asarray(value), "J": j, "theta": th}
    return f, dict(x, mu=state.rho.mu) if with_mu else x


def _policy():
    return deterministic_linear(F.constant(), 3)


def test_pgpe_fit_gradient_wrt_step_eps_returns_thetas_and_mean(f64):
    learner = pgpe(_policy(), diag_gaussian_distribution(MU, STD), adaptive_step(0.3), 0.99)
    f, x = _parameter_exploring_case(
        learner, lambda s, eps: s._replace(opt_state=AdaptiveStepState(s.opt_state.hyper.replace(eps=eps))), "eps", 0.3,
        with_mu=True)
    g = _check(f, x, len(J))
    np.testing.assert_array_equal(np.asarray(g["J"])[6:], 0.0)  # invalid rows: no derivative, no NaN
    np.testing.assert_array_equal(np.asarray(g["theta"])[6:], 0.0)


def test_reps_fit_gradient_wrt_kl_bound_returns_and_thetas(f64):
    learner = reps(_policy(), diag_gaussian_distribution(MU, STD), 0.7, 0.99)
    f, x = _parameter_exploring_case(learner, lambda s, eps: s._replace(hyper=s.hyper.replace(eps=eps)), "eps", 0.7)
    g = _check(f, x, len(J))
    np.testing.assert_array_equal(np.asarray(g["J"])[6:], 0.0)


def test_rwr_fit_gradient_wrt_beta_returns_and_thetas(f64):
    learner = rwr(_policy(), diag_gaussian_distribution(MU, STD), 0.7, 0.99)
    f, x = _parameter_exploring_case(learner, lambda s, b: s._replace(hyper=s.hyper.replace(beta=b)), "beta", 0.7)
    g = _check(f, x, len(J))
    np.testing.assert_array_equal(np.asarray(g["J"])[6:], 0.0)


_eta = jax.jit(reps_eta)
_eta_grad = jax.jit(jax.grad(reps_eta, argnums=(0, 2)))  # (d/dJ, d/deps)
_eta_jacfwd = jax.jit(jax.jacfwd(reps_eta, argnums=(0, 2)))


def test_reps_eta_implicit_derivative_matches_finite_differences(f64):
    j, _ = _episodes()
    mask = np.arange(CAP) < len(J)
    for eps in (0.05, 0.7, 1.6):
        h = 1e-6
        fd = (float(_eta(j, mask, eps + h)) - float(_eta(j, mask, eps - h))) / (2 * h)
        d_J, d_eps = (np.asarray(g) for g in _eta_grad(j, mask, eps))
        assert fd < 0.0  # a looser KL bound lowers the temperature
        assert abs(float(d_eps) - fd) < TOL * abs(fd), (eps, d_eps, fd)
        # eta* is invariant to a shift of all returns: its gradient in J sums to zero
        assert np.all(d_J[6:] == 0.0) and abs(d_J.sum()) < 1e-9 * np.abs(d_J).sum()


def test_reps_eta_at_the_bound_has_zero_derivative_not_nan(f64):
    j, _ = _episodes()
    mask = np.arange(CAP) < len(J)
    eps = 2.0  # > log 6: the KL bound cannot be reached, eta* = ETA_MIN
    assert float(_eta(j, mask, eps)) == ETA_MIN
    assert float(reps_dual_grad(jnp.asarray(ETA_MIN), j, mask, eps)) >= 0.0
    for g in (*_eta_jacfwd(j, mask, eps), *_eta_grad(j, mask, eps)):
        np.testing.assert_array_equal(np.asarray(g), 0.0)
    # no valid row at all: eta* is not defined by data, its derivative is 0 too
    for g in _eta_grad(j, np.zeros(CAP, bool), 0.7):
        np.testing.assert_array_equal(np.asarray(g), 0.0)


def test_reps_eta_value_is_the_bisection_bit_for_bit():
    """The derivative rule leaves the value alone (float32, the engine's default)."""
    rng = np.random.default_rng(3)
    j = jnp.asarray(rng.normal(size=16) * 4.0, jnp.float32)
    mask = np.arange(16) < 13
    for eps in (0.1, 1.0, 3.0):
        got = jax.jit(reps_eta)(j, mask, eps)
        want = jax.jit(_reps_eta_bisection, static_argnums=(3, 4))(j, mask, eps, 32, 64)
        assert got.dtype == want.dtype and got.tobytes() == want.tobytes()


# GPOMDP: 4 own episodes of lengths 3, 5, 1, 4 (13 valid rows) in a 20-row buffer fitted in
# chunks of 4 rows: 4 chunks hold valid rows, the 5th is past them; rows 13.. hold NaN garbage.
# Every episode starts at s = 0, so the baseline b_0 of the W components is 0/0 (taken as 0).
G_CAP, G_CHUNK, LENGTHS = 20, 4, (3, 5, 1, 4)


def _step_dataset(r, a, n_steps):
    rng = np.random.default_rng(7)
    n = sum(LENGTHS)
    s = np.full((G_CAP, 1), np.nan)
    s[:n, 0] = rng.normal(size=n)
    s[np.cumsum(LENGTHS) - LENGTHS, 0] = 0.0  # phi(s) = 0 at t = 0: the W-scores there are 0, the baseline 0/0
    last = np.ones(G_CAP, bool)
    last[:n] = False
    last[np.cumsum(LENGTHS) - 1] = True
    steps = StepBuffer(jnp.asarray(s), a, r, jnp.zeros((G_CAP, 1)), jnp.zeros((G_CAP,), bool), jnp.asarray(last))
    return Dataset(steps, n_steps, EpisodeTable(jnp.zeros((6,)), ()), jnp.asarray(len(LENGTHS)))


def _step_data():
    rng = np.random.default_rng(8)
    n = sum(LENGTHS)
    r, a = np.full((G_CAP,), np.nan), np.full((G_CAP, 2), np.nan)
    r[:n], a[:n] = rng.normal(size=n), rng.normal(size=(n, 2))
    return jnp.asarray(r), jnp.asarray(a)


def _gpomdp(aliasing, static_chunks):
    policy = diag_gaussian(F.identity(1), np.array([[0.4], [-0.3]]), np.array([0.8, 1.2]))
    return gpomdp(policy, adaptive_step(0.01), 0.9, aliasing=aliasing, chunk=G_CHUNK, static_chunks=static_chunks)


def _gpomdp_objective(learner):
    """f(x) = v . params' of one GPOMDP fit; x: adaptive eps, rewards r, actions a, weights W."""
    state = learner.init(jax.random.PRNGKey(0))

    def f(x, n_steps):
        s = GPOMDPState(state.params._replace(W=x["W"]),
                        AdaptiveStepState(state.opt_state.hyper.replace(eps=x["eps"])))
        return _objective(learner.fit(s, _step_dataset(x["r"], x["a"], n_steps)).params)

    r, a = _step_data()
    return f, {"eps": jnp.asarray(0.01), "r": r, "a": a, "W": state.params.W}


def test_gpomdp_chunked_fit_gradient_wrt_step_eps_rewards_actions_and_weights(f64):
    f, x = _gpomdp_objective(_gpomdp(True, static_chunks=True))
    n = sum(LENGTHS)
    g = _check(f, x, n)
    np.testing.assert_array_equal(np.asarray(g["r"])[n:], 0.0)  # garbage rows: zero, not NaN
    np.testing.assert_array_equal(np.asarray(g["a"])[n:], 0.0)
    # the default path (trip count ceil(n_steps / chunk), traced): forward mode works and agrees,
    # reverse mode is what JAX refuses, hence static_chunks
    f_traced, _ = _gpomdp_objective(_gpomdp(True, static_chunks=False))
    fwd = jax.jit(jax.jacfwd(f_traced))(x, jnp.asarray(n))
    for name in x:
        np.testing.assert_allclose(np.asarray(fwd[name]), np.asarray(g[name]), rtol=1e-10, atol=1e-13)
    with pytest.raises(ValueError, match="Reverse-mode differentiation"):
        jax.jit(jax.grad(f_traced)).trace(x, jnp.asarray(n))


def test_gpomdp_static_chunks_give_the_traced_path_bit_for_bit(f64):
    """The same fitted parameters with and without ``static_chunks`` (textbook estimator here,
    M-2018's above), n_steps traced."""
    r, a = _step_data()
    fitted = []
    for static in (False, True):
        learner = _gpomdp(False, static)
        state = learner.init(jax.random.PRNGKey(0))
        fit = jax.jit(lambda n: learner.fit(state, _step_dataset(r, a, n)).params)
        fitted.append(np.asarray(ravel_pytree(fit(jnp.asarray(sum(LENGTHS))))[0]))
    assert fitted[0].tobytes() == fitted[1].tobytes()
