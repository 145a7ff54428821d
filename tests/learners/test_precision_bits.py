"""Learners under the precision policy: the default float32 policy gives the same bits with JAX's
x64 mode on or off, and the float64 / mixed policies give every leaf its role's dtype (learner
state in compute, actions in real or index)."""
import jax
import numpy as np
import optax
import pytest

from hrljax import features as F
from hrljax import precision
from hrljax.distributions import cholesky_gaussian_distribution, diag_gaussian_distribution
from hrljax.learners import (Dataset, EpisodeTable, StepBuffer, adaptive_step, enac, gpomdp, pgpe, q_learning,
                             reinforce, reps, rwr, sarsa_lambda, watkins_q_lambda)
from hrljax.policies import boltzmann, deterministic_linear, diag_gaussian, epsilon_greedy

RNG = np.random.default_rng(0)
N_ACT = 8  # act draws per check


def _step_data(cap=40, n_eps=6, max_len=5):
    """Own episodes of 1..max_len steps (2-D obs, 2-D actions), a trailing partial episode and
    NaN garbage rows; J discounted with 0.9."""
    s, a, r, last, J = [], [], [], [], []
    for _ in range(n_eps):
        L, acc = int(RNG.integers(1, max_len + 1)), 0.0
        for k in range(L):
            s.append(RNG.uniform(-1, 1, 2)), a.append(RNG.normal(size=2)), r.append(RNG.normal())
            last.append(k == L - 1)
            acc += 0.9 ** k * r[-1]
        J.append(acc)
    for _ in range(2):  # partial episode
        s.append(RNG.uniform(-1, 1, 2)), a.append(RNG.normal(size=2)), r.append(RNG.normal()), last.append(False)
    n = len(s)
    while len(s) < cap:
        s.append([np.nan] * 2), a.append([np.nan] * 2), r.append(np.nan), last.append(True)
    f = lambda x: np.asarray(x, np.float32)
    Jt = np.full((n_eps + 2,), np.nan, np.float32)
    Jt[:n_eps] = J
    steps = StepBuffer(f(s), f(a), f(r), f(s) * 0.5, np.zeros(cap, bool), np.asarray(last))
    return Dataset(steps, np.int32(n), EpisodeTable(Jt, ()), np.int32(n_eps))


def _table_data(cap=12, n=10, dim=3):
    th = np.full((cap, dim), np.nan, np.float32)
    th[:n] = RNG.normal(size=(n, dim))
    j = np.full((cap,), np.nan, np.float32)
    j[:n] = RNG.normal(size=n) * 2 - 50
    z = np.zeros((0, 1), np.float32)
    steps = StepBuffer(z, z, np.zeros(0, np.float32), z, np.zeros(0, bool), np.zeros(0, bool))
    return Dataset(steps, np.int32(0), EpisodeTable(j, th), np.int32(n))


def _td_data(n=16, n_states=None):
    s = RNG.uniform(0, 1, n + 1)
    if n_states:
        s = np.floor(s * n_states)
    last, ab = np.zeros(n, bool), np.zeros(n, bool)
    last[[4, 9, 15]], ab[[9]] = True, True
    steps = StepBuffer(s[:n, None].astype(np.float32), RNG.integers(3, size=(n, 1)).astype(np.int32),
                       RNG.normal(size=n).astype(np.float32), s[1:, None].astype(np.float32), ab, last)
    return Dataset(steps, np.int32(n), EpisodeTable(np.zeros(3, np.float32), ()), np.int32(3))


PHI = F.polynomial([[0, 0], [1, 0], [0, 1]])
W0 = np.array([[0.2, -0.5, 0.1], [0.1, 0.3, -0.2]], np.float32)
STD0 = np.array([0.7, 1.3], np.float32)
MU, STD = np.array([0.5, -1.0, 0.2]), np.array([0.8, 1.3, 0.4])
STEPS, TABLE = _step_data(), _table_data()
TILES = F.tiles([0.0], [1.0], [4], n_tilings=2)

CASES = {  # name: (learner factory, dataset, observations for act)
    "gpomdp": (lambda: gpomdp(diag_gaussian(PHI, W0, STD0), adaptive_step(0.3), 0.9, aliasing=True), STEPS, 2),
    "reinforce": (lambda: reinforce(diag_gaussian(PHI, W0, STD0), optax.sgd(0.1), 0.9, chunk=7), STEPS, 2),
    "enac": (lambda: enac(diag_gaussian(PHI, W0, STD0), adaptive_step(0.3), 0.9, critic_features=PHI), STEPS, 2),
    "pgpe": (lambda: pgpe(deterministic_linear(F.identity(3), 1), diag_gaussian_distribution(MU, STD),
                          adaptive_step(0.5), 0.99), TABLE, 3),
    "reps": (lambda: reps(deterministic_linear(F.identity(3), 1), diag_gaussian_distribution(MU, STD), 0.7, 0.99),
             TABLE, 3),
    "rwr": (lambda: rwr(deterministic_linear(F.identity(3), 1), cholesky_gaussian_distribution(MU, STD), 0.7,
                        0.99), TABLE, 3),
    "q_learning": (lambda: q_learning(TILES, 3, epsilon_greedy(0.2), 0.3, 0.9, init_value=0.1), _td_data(), 1),
    "sarsa_lambda": (lambda: sarsa_lambda(5, 3, boltzmann(0.5), optax.linear_schedule(0.5, 0.1, 10), 0.9, 0.8),
                     _td_data(n_states=5), 1),
    "watkins_q_lambda": (lambda: watkins_q_lambda(TILES, 3, epsilon_greedy(0.3), 0.3, 0.9, 0.8, "accumulating"),
                         _td_data(), 1),
}
OBS = {d: RNG.uniform(0, 1, (N_ACT, d)).astype(np.float32) for d in (1, 2, 3)}
KEYS = np.asarray(jax.random.split(jax.random.PRNGKey(5), N_ACT))


def _run(name, obs_dtype=np.float32):
    """init, two fits, episode starts and act draws of the learner, as numpy trees."""
    make, data, obs_dim = CASES[name]
    learner = make()
    state = learner.init(jax.random.PRNGKey(1))
    fit = jax.jit(learner.fit)
    one = fit(state, data)
    two = fit(one, data)
    starts = jax.jit(jax.vmap(learner.episode_start, in_axes=(None, 0)))(two, KEYS)
    obs = OBS[obs_dim].astype(obs_dtype)
    if name == "sarsa_lambda":
        obs = np.floor(obs * 5)
    acts = jax.jit(jax.vmap(learner.act))(starts, obs, KEYS)
    return jax.tree_util.tree_map(np.asarray, (state, one, two, starts, acts))


@pytest.mark.parametrize("name", sorted(CASES))
def test_float32_gives_the_same_bits_with_x64_on(name, request):
    assert not jax.config.jax_enable_x64
    off = _run(name)
    request.getfixturevalue("x64")  # x64 on for the rest of the test, the default float32 policy
    on = _run(name, obs_dtype=np.float64)  # a float64 observation too: act casts it to real
    leaves_off, leaves_on = jax.tree_util.tree_leaves(off), jax.tree_util.tree_leaves(on)
    assert len(leaves_off) == len(leaves_on)
    for a, b in zip(leaves_off, leaves_on):
        assert a.dtype == b.dtype
        np.testing.assert_array_equal(a, b)


def _floating(tree):
    return [x for x in jax.tree_util.tree_leaves(tree) if np.issubdtype(x.dtype, np.floating)]


@pytest.mark.parametrize("policy", ["float64", "mixed"])
@pytest.mark.parametrize("name", sorted(CASES))
def test_leaf_dtypes_follow_the_policy(name, policy, x64):
    """The learner state (parameters, optimiser state, theta, traces, held transition) in the
    compute dtype, counters in the index dtype, actions in real (discrete: index), after fits of
    a dataset in the policy's dtypes (rows real, J compute)."""
    make, data, obs_dim = CASES[name]
    with precision.use(policy) as p:
        data = data._replace(steps=precision.cast_floats(data.steps, p.real),
                             episodes=precision.cast_floats(data.episodes, p.compute),
                             n_steps=np.asarray(data.n_steps, p.index), n_episodes=np.asarray(data.n_episodes, p.index))
        learner = make()
        state = jax.jit(learner.fit)(learner.init(jax.random.PRNGKey(1)), data)
        state = jax.jit(learner.episode_start)(state, KEYS[0])
        obs = OBS[obs_dim].astype(p.real)
        act = jax.jit(jax.vmap(learner.act, in_axes=(None, 0, 0)))(state, obs, KEYS)
    assert {x.dtype for x in _floating(state)} == {p.compute}
    for x in jax.tree_util.tree_leaves(state):
        if np.issubdtype(x.dtype, np.signedinteger):
            assert x.dtype == p.index
    assert act.dtype == (p.index if name in ("q_learning", "sarsa_lambda", "watkins_q_lambda") else p.real)
    assert np.all(np.isfinite(np.asarray(_floating(state)[0])))
