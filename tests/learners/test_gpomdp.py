import math

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from hrljax import features as F
from hrljax.learners import (Dataset, EpisodeTable, GPOMDPState, StepBuffer, adaptive_step,
                             episode_indices, gpomdp)
from hrljax.policies import GaussianParams, diag_gaussian

GAMMA = 0.9
CAP = 8
# 3 own episodes of lengths 2, 3, 1 (1-D obs); rows 6, 7 are invalid garbage.
EPISODES = [
    [([0.5], [0.3, -0.2], 1.0), ([1.5], [-0.4, 0.9], -0.5)],
    [([-1.0], [1.2, 0.1], 0.25), ([0.2], [0.0, -1.1], 2.0), ([2.0], [0.7, 0.4], -1.0)],
    [([0.8], [-0.9, 0.6], 0.5)],
]


def _dataset(da, real=np.float32, index=np.int32):
    s, a, r, last = [], [], [], []
    for ep in EPISODES:
        for k, (si, ai, ri) in enumerate(ep):
            s.append(si), a.append(ai[:da]), r.append(ri), last.append(k == len(ep) - 1)
    n = len(s)
    for _ in range(CAP - n):  # garbage rows must be ignored
        s.append([np.nan]), a.append([np.nan] * da), r.append(np.nan), last.append(True)
    steps = StepBuffer(
        s=jnp.asarray(s, real), a=jnp.asarray(a, real),
        r=jnp.asarray(r, real), s_next=jnp.zeros((CAP, 1), real),
        absorbing=jnp.zeros((CAP,), bool), last=jnp.asarray(last))
    eps = EpisodeTable(J=jnp.zeros((4,), real), info=())
    return Dataset(steps, jnp.asarray(n, index), eps, jnp.asarray(3, index))


def _np_gradient(phi_fn, W, std, da, aliasing):
    """Spec §10.1 in float64 with explicit loops and the analytic §9.3 scores."""
    W, std = W.astype(np.float64), std.astype(np.float64)
    psis, rhos = [], []
    for ep in EPISODES:
        acc = np.zeros(W.size + da)
        ps, rs = [], []
        for t, (s, a, r) in enumerate(ep):
            phi = phi_fn(np.asarray(s, np.float64))
            diff = np.asarray(a[:da], np.float64) - W @ phi
            dW = np.outer(diff / std ** 2, phi)
            dstd = -1.0 / std + diff ** 2 / std ** 3
            acc = acc + np.concatenate([dW.ravel(), dstd])
            ps.append(acc.copy())
            rs.append(GAMMA ** t * r)
        psis.append(ps), rhos.append(rs)
    T = max(len(p) for p in psis)
    b = []
    for t in range(T):
        num = sum(rhos[i][t] * psis[i][t] ** 2 for i in range(len(psis)) if len(psis[i]) > t)
        den = sum(psis[i][t] ** 2 for i in range(len(psis)) if len(psis[i]) > t)
        with np.errstate(divide="ignore", invalid="ignore"):
            bt = num / den
        b.append(np.where(np.isfinite(bt), bt, 0.0))
    g = np.zeros(W.size + da)
    for i in range(len(psis)):
        for t in range(len(psis[i])):
            score = psis[i][-1] if aliasing else psis[i][t]
            g += (rhos[i][t] - b[t]) * score
    g /= len(psis)
    return g[:W.size].reshape(W.shape), g[W.size:]


CASES = {
    "identity_2d": (F.identity(1), lambda s: s, np.array([[0.4], [-0.3]], np.float32),
                    np.array([0.8, 1.2], np.float32)),
    "constant_1d": (F.constant(), lambda s: np.ones(1), np.array([[0.2]], np.float32),
                    np.array([0.9], np.float32)),
}


@pytest.mark.parametrize("case", sorted(CASES))
@pytest.mark.parametrize("aliasing", [False, True])
@pytest.mark.parametrize("opt", ["sgd", "adaptive"])
def test_one_update_matches_numpy(case, aliasing, opt, precision):
    """float32: within float32 rounding of the float64 reference; float64: within 1e-10."""
    feats, phi_fn, W, std = CASES[case]
    da = W.shape[0]
    eps = 0.3
    tx = optax.sgd(1.0) if opt == "sgd" else adaptive_step(eps)
    learner = gpomdp(diag_gaussian(feats, W, std), tx, GAMMA, aliasing=aliasing)
    assert learner.needs_steps and learner.gamma == GAMMA
    state = learner.init(jax.random.PRNGKey(0))
    assert isinstance(state, GPOMDPState) and isinstance(state.params, GaussianParams)
    new = jax.jit(learner.fit)(state, _dataset(da, precision.real, precision.index))
    assert new.params.W.dtype == precision.compute
    gW, gs = _np_gradient(phi_fn, W, std, da, aliasing)
    if opt == "adaptive":
        norm = np.sqrt((gW ** 2).sum() + (gs ** 2).sum())
        gW, gs = np.sqrt(eps) * gW / norm, np.sqrt(eps) * gs / norm
    dW = np.asarray(new.params.W, np.float64) - W
    ds = np.asarray(new.params.std, np.float64) - std
    got, want = np.concatenate([dW.ravel(), ds]), np.concatenate([gW.ravel(), gs])
    assert np.all(np.isfinite(got))
    tol = 1e-5 if precision.name == "float32" else 1e-10
    assert np.linalg.norm(got - want) <= tol * np.linalg.norm(want)


def test_episode_indices_with_trailing_partial_episode():
    last = jnp.array([0, 1, 1, 0, 0, 1, 0, 0], bool)  # episodes [0,1] [2] [3,4] + invalid
    valid, ep, t, start, complete, n = episode_indices(last, jnp.int32(5))
    np.testing.assert_array_equal(valid, [1, 1, 1, 1, 1, 0, 0, 0])
    np.testing.assert_array_equal(ep[:5], [0, 0, 1, 2, 2])
    np.testing.assert_array_equal(t[:5], [0, 1, 0, 0, 1])
    np.testing.assert_array_equal(complete, [1, 1, 1, 0, 0, 0, 0, 0])
    assert int(n) == 2


def test_improves_on_one_step_bandit():
    """r = -(a - 2)^2, one-step episodes: the policy mean moves towards 2."""
    n_eps = 32
    learner = gpomdp(diag_gaussian(F.constant(), [[0.0]], [1.0]), adaptive_step(0.04), 1.0,
                     aliasing=True)

    @jax.jit
    def iteration(state, key):
        keys = jax.random.split(key, n_eps)
        obs = jnp.zeros((n_eps, 1), jnp.float32)
        a = jax.vmap(learner.act, in_axes=(None, 0, 0))(state, obs, keys)
        r = -jnp.square(a[:, 0] - 2.0)
        steps = StepBuffer(obs, a, r, obs, jnp.ones((n_eps,), bool), jnp.ones((n_eps,), bool))
        data = Dataset(steps, jnp.int32(n_eps), EpisodeTable(r, ()), jnp.int32(n_eps))
        return learner.fit(state, data)

    state = learner.init(jax.random.PRNGKey(0))
    for key in jax.random.split(jax.random.PRNGKey(42), 30):
        state = iteration(state, key)
    mu = float(state.params.W[0, 0])
    assert abs(mu - 2.0) < 0.75, mu


def test_all_failing_batch_gives_a_full_step_in_float32_and_almost_none_in_float64(x64):
    """r = -1 at every step of 10 equally long episodes: the exact GPOMDP direction is 0 (the
    per-step baseline equals the common discounted reward). In float32 the rounding noise of
    rho_t - b_t is scaled by the adaptive step to a full step sqrt(eps); in float64 the step is
    (nearly) zero."""
    from hrljax import precision

    n_eps, T, eps = 10, 8, 0.1
    rng = np.random.default_rng(0)
    s, a = rng.uniform(-1, 1, (n_eps * T, 2)), rng.normal(size=(n_eps * T, 1))
    last = np.tile(np.arange(T) == T - 1, n_eps)
    steps = {}
    for name in ("float32", "float64"):
        with precision.use(name) as p:
            learner = gpomdp(diag_gaussian(F.polynomial([[0, 0], [1, 0], [0, 1]]), [[0.1, -0.2, 0.3]], [0.5]),
                             adaptive_step(eps), 0.99, aliasing=True)
            state = learner.init(jax.random.PRNGKey(0))
            rows = StepBuffer(s.astype(p.real), a.astype(p.real), -np.ones(n_eps * T, p.real), s.astype(p.real),
                              np.zeros(n_eps * T, bool), last)
            data = Dataset(rows, np.asarray(n_eps * T, p.index), EpisodeTable(np.zeros(n_eps, p.compute), ()),
                           np.asarray(n_eps, p.index))
            new = jax.jit(learner.fit)(state, data)
        steps[name] = np.sqrt(sum(np.sum((np.asarray(x, np.float64) - np.asarray(y, np.float64)) ** 2)
                                  for x, y in zip(new.params, state.params)))
    assert abs(steps["float32"] - np.sqrt(eps)) < 1e-6, steps
    assert steps["float64"] < 1e-5, steps
