import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from hrljax import features as F
from hrljax.learners import (Dataset, EpisodeTable, GPOMDPState, StepBuffer, adaptive_step, episode_sums,
                             gpomdp_gradient, reinforce)
from hrljax.learners.gpomdp import gpomdp_gradient_chunked
from hrljax.policies import diag_gaussian, gaussian

GAMMA = 0.9
CAP = 10
E_CAP = 5
# 4 own episodes of lengths 2, 3, 1, 2 (1-D obs, 2-D actions); rows 8, 9 are garbage.
EPISODES = [
    [([0.5], [0.3, -0.2], 1.0), ([1.5], [-0.4, 0.9], -0.5)],
    [([-1.0], [1.2, 0.1], 0.25), ([0.2], [0.0, -1.1], 2.0), ([2.0], [0.7, 0.4], -1.0)],
    [([0.8], [-0.9, 0.6], 0.5)],
    [([-0.3], [0.2, 0.2], -2.0), ([1.1], [0.5, -0.7], 0.75)],
]
PHI = F.polynomial([[0], [1]])  # phi(s) = (1, s)
W0 = np.array([[0.2, -0.5], [0.1, 0.3]], np.float32)
STD0 = np.array([0.7, 1.3], np.float32)


def _returns():
    return np.array([sum(GAMMA ** t * r for t, (_, _, r) in enumerate(ep)) for ep in EPISODES])


def _dataset(episodes=EPISODES, da=2, real=np.float32, index=np.int32, compute=np.float32):
    s, a, r, last = [], [], [], []
    for ep in episodes:
        for k, (si, ai, ri) in enumerate(ep):
            s.append(si), a.append(ai[:da]), r.append(ri), last.append(k == len(ep) - 1)
    n = len(s)
    for _ in range(CAP - n):
        s.append([np.nan]), a.append([np.nan] * da), r.append(np.nan), last.append(True)
    steps = StepBuffer(jnp.asarray(s, real), jnp.asarray(a, real), jnp.asarray(r, real),
                       jnp.zeros((CAP, 1), real), jnp.zeros((CAP,), bool), jnp.asarray(last))
    J = np.full((E_CAP,), np.nan, compute)
    J[:len(episodes)] = _returns()[:len(episodes)]
    return Dataset(steps, jnp.asarray(n, index), EpisodeTable(jnp.asarray(J), ()), jnp.asarray(len(episodes), index))


def _data(p):
    """The dataset in the dtypes of the precision policy ``p``."""
    return _dataset(real=p.real, index=p.index, compute=p.compute)


def _tol(p):
    return 1e-5 if p.name == "float32" else 1e-10


def _np_scores(W, std, s, a):
    phi = np.array([1.0, s[0]])
    diff = np.asarray(a, np.float64) - W @ phi
    return np.concatenate([np.outer(diff / std ** 2, phi).ravel(), -1.0 / std + diff ** 2 / std ** 3])


def _np_reinforce(W, std):
    W, std = W.astype(np.float64), std.astype(np.float64)
    psi = np.array([sum(_np_scores(W, std, s, a) for s, a, _ in ep) for ep in EPISODES])
    J = _returns()
    b = np.mean(psi ** 2 * J[:, None], 0) / np.mean(psi ** 2, 0)
    b = np.where(np.isfinite(b), b, 0.0)
    return np.mean(psi * (J[:, None] - b), 0)


@pytest.mark.parametrize("opt,chunk", [("sgd", 3), ("adaptive", 4096)])
def test_one_update_matches_numpy(opt, chunk, precision):
    eps = 0.5
    tx = optax.sgd(1.0) if opt == "sgd" else adaptive_step(eps)
    learner = reinforce(diag_gaussian(PHI, W0, STD0), tx, GAMMA, chunk=chunk)
    assert learner.needs_steps and learner.gamma == GAMMA
    state = learner.init(jax.random.PRNGKey(0))
    assert isinstance(state, GPOMDPState)
    new = jax.jit(learner.fit)(state, _data(precision))
    assert new.params.W.dtype == precision.compute
    g = _np_reinforce(W0, STD0)
    if opt == "adaptive":
        g = np.sqrt(eps) * g / np.linalg.norm(g)
    got = np.concatenate([(np.asarray(new.params.W, np.float64) - W0).ravel(),
                          np.asarray(new.params.std, np.float64) - STD0])
    assert np.linalg.norm(got - g) <= _tol(precision) * np.linalg.norm(g)


def test_any_differentiable_policy_full_covariance(precision):
    """REINFORCE on the fixed-covariance Gaussian: scores Sigma^-1 (a - mu) phi^T by jax.grad."""
    sigma = np.array([[0.5, 0.2], [0.2, 0.8]])
    learner = reinforce(gaussian(PHI, W0, sigma), optax.sgd(1.0), GAMMA)
    state = learner.init(jax.random.PRNGKey(0))
    new = jax.jit(learner.fit)(state, _data(precision))
    Si = np.linalg.inv(sigma)
    psi = np.array([sum(np.outer(Si @ (np.asarray(a) - W0.astype(np.float64) @ [1.0, s[0]]), [1.0, s[0]]).ravel()
                        for s, a, _ in ep) for ep in EPISODES])
    J = _returns()
    b = np.mean(psi ** 2 * J[:, None], 0) / np.mean(psi ** 2, 0)
    g = np.mean(psi * (J[:, None] - b), 0)
    got = (np.asarray(new.params, np.float64) - W0).ravel()
    assert np.linalg.norm(got - g) <= _tol(precision) * np.linalg.norm(g)


def test_episode_sums_chunks_with_overlap():
    data = _dataset()
    fn = lambda s, a: jnp.concatenate([s, a, s * a])
    from hrljax.learners import episode_indices
    _, ep, t, _, complete, _ = episode_indices(data.steps.last, data.n_steps)
    w = jnp.power(0.5, t.astype(jnp.float32))
    sums = jax.jit(lambda w, c: [episode_sums(fn, data.steps, data.n_steps, E_CAP, w, c, chunk)
                                 for chunk in (4096, 1, 3, 4)])(w, complete)
    full = sums[0]
    for other in sums[1:]:
        np.testing.assert_allclose(other, full, rtol=1e-6, atol=1e-6)
    assert np.all(np.asarray(full[4]) == 0.0)  # no 5th episode


def test_gpomdp_chunked_equals_full():
    """The chunked GPOMDP fit (any chunk size, overlapping last chunk, baseline table bounded
    by max_episode_steps) equals :func:`gpomdp_gradient` over the full score matrix."""
    data = _dataset()
    policy = diag_gaussian(PHI, W0, STD0)
    from jax.flatten_util import ravel_pytree
    flat, unravel = ravel_pytree(policy.init())
    score = lambda s, a: jax.grad(lambda p: policy.log_prob(unravel(p), s, a))(flat)
    # (chunk rows, baseline bound T): chunks of 3 over 10 rows (the last overlaps), single rows
    # (every episode crosses chunk boundaries), and one chunk larger than the buffer
    configs = [(3, 3), (1, None), (4, 3), (16, None)]

    @jax.jit
    def both(data):
        scores = jax.vmap(score)(data.steps.s, data.steps.a)
        out = []
        for aliasing in (False, True):
            want = gpomdp_gradient(scores, data.steps.r, data.steps.last, data.n_steps, GAMMA, aliasing)
            got = [gpomdp_gradient_chunked(score, data.steps, data.n_steps, E_CAP, GAMMA, aliasing, m, c)
                   for c, m in configs]
            out.append((want, got))
        return out

    for want, got in both(data):
        for g in got:
            np.testing.assert_allclose(g, want, rtol=2e-5, atol=1e-6)


def test_improves_on_one_step_bandit():
    """a ~ N(w, sigma), J = -(a - 2)^2 per one-step episode: w moves to 2 (4 seeds vmapped)."""
    n_eps = 16
    learner = reinforce(diag_gaussian(F.constant(), [[0.0]], [1.0]), adaptive_step(0.01), 1.0)

    def run(key):
        def one_fit(state, key):
            keys = jax.random.split(key, n_eps)
            obs = jnp.zeros((1,))
            a = jax.vmap(lambda k: learner.act(state, obs, k))(keys)  # [n, 1]
            r = -jnp.square(a[:, 0] - 2.0)
            steps = StepBuffer(jnp.zeros((n_eps, 1)), a, r, jnp.zeros((n_eps, 1)),
                               jnp.ones((n_eps,), bool), jnp.ones((n_eps,), bool))
            data = Dataset(steps, jnp.int32(n_eps), EpisodeTable(r, ()), jnp.int32(n_eps))
            return learner.fit(state, data), None

        state, _ = jax.lax.scan(one_fit, learner.init(key), jax.random.split(key, 60))
        return state.params.W[0, 0]

    w = np.asarray(jax.jit(jax.vmap(run))(jax.random.split(jax.random.PRNGKey(0), 4)))
    assert np.all(np.abs(w - 2.0) < 0.5), w
