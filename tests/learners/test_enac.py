import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from hrljax import features as F
from hrljax.learners import Dataset, EpisodeTable, StepBuffer, adaptive_step, enac
from hrljax.policies import diag_gaussian

GAMMA = 0.9
CAP = 32
E_CAP = 14


def _episodes(seed=7, n=12):
    """12 own episodes of 1-3 steps (1-D obs and action), from a fixed generator: a hand-made
    dataset whose regression matrix is well conditioned (cond ~ 5) so that float32 is exact to
    ~1e-6."""
    rng = np.random.default_rng(seed)
    eps = []
    for _ in range(n):
        length = int(rng.integers(1, 4))
        eps.append([([float(rng.uniform(-1.5, 1.5))], [float(rng.normal())], float(rng.normal()))
                    for _ in range(length)])
    return eps


EPISODES = _episodes()
PHI = F.polynomial([[0], [1]])
W0 = np.array([[0.2, -0.5]], np.float32)
STD0 = np.array([0.8], np.float32)


def _returns():
    return np.array([sum(GAMMA ** t * r for t, (_, _, r) in enumerate(ep)) for ep in EPISODES])


def _dataset(p=None):
    """The dataset, in the dtypes of the precision policy ``p`` (default: float32)."""
    real, index, compute = (np.float32, np.int32, np.float32) if p is None else (p.real, p.index, p.compute)
    s, a, r, last = [], [], [], []
    for ep in EPISODES:
        for k, (si, ai, ri) in enumerate(ep):
            s.append(si), a.append(ai), r.append(ri), last.append(k == len(ep) - 1)
    n = len(s)
    for _ in range(CAP - n):
        s.append([np.nan]), a.append([np.nan]), r.append(np.nan), last.append(True)
    steps = StepBuffer(jnp.asarray(s, real), jnp.asarray(a, real), jnp.asarray(r, real),
                       jnp.zeros((CAP, 1), real), jnp.zeros((CAP,), bool), jnp.asarray(last))
    J = np.full((E_CAP,), np.nan, compute)
    J[:len(EPISODES)] = _returns()
    return Dataset(steps, jnp.asarray(n, index), EpisodeTable(jnp.asarray(J), ()), jnp.asarray(len(EPISODES), index))


def _np_natural_gradient(critic, discount):
    W, std = W0.astype(np.float64), STD0.astype(np.float64)
    rows = []
    for ep in EPISODES:
        psi = np.zeros(3)
        for t, (s, a, _) in enumerate(ep):
            phi = np.array([1.0, s[0]])
            diff = np.asarray(a, np.float64) - W @ phi
            sc = np.concatenate([np.outer(diff / std ** 2, phi).ravel(), -1.0 / std + diff ** 2 / std ** 3])
            psi += (GAMMA ** t if discount else 1.0) * sc
        c = np.array([1.0]) if critic is None else np.array([1.0, ep[0][0][0]])
        rows.append(np.concatenate([psi, c]))
    w = np.linalg.pinv(np.array(rows)) @ _returns()
    return w[:3]


@pytest.mark.parametrize("critic,discount,opt", [(None, False, "sgd"), (None, False, "adaptive"),
                                                 ("poly", False, "sgd"), (None, True, "sgd")])
def test_one_update_matches_numpy(critic, discount, opt, precision):
    eps = 0.3
    tx = optax.sgd(1.0) if opt == "sgd" else adaptive_step(eps)
    learner = enac(diag_gaussian(PHI, W0, STD0), tx, GAMMA,
                   critic_features=None if critic is None else PHI, discount_scores=discount, chunk=5)
    assert learner.needs_steps
    state = learner.init(jax.random.PRNGKey(0))
    new = jax.jit(learner.fit)(state, _dataset(precision))
    assert new.params.W.dtype == precision.compute
    g = _np_natural_gradient(critic, discount)
    if opt == "adaptive":
        g = np.sqrt(eps) * g / np.linalg.norm(g)
    got = np.concatenate([(np.asarray(new.params.W, np.float64) - W0).ravel(),
                          np.asarray(new.params.std, np.float64) - STD0])
    tol = 1e-5 if precision.name == "float32" else 1e-10
    assert np.linalg.norm(got - g) <= tol * np.linalg.norm(g), (got, g)


def test_improves_on_one_step_bandit():
    """a ~ N(w, sigma), J = -(a - 2)^2 per one-step episode: w moves to 2 (4 seeds vmapped)."""
    n_eps = 16
    learner = enac(diag_gaussian(F.constant(), [[0.0]], [1.0]), adaptive_step(0.01), 1.0)

    def run(key):
        def one_fit(state, key):
            keys = jax.random.split(key, n_eps)
            a = jax.vmap(lambda k: learner.act(state, jnp.zeros((1,)), k))(keys)
            r = -jnp.square(a[:, 0] - 2.0)
            steps = StepBuffer(jnp.zeros((n_eps, 1)), a, r, jnp.zeros((n_eps, 1)),
                               jnp.ones((n_eps,), bool), jnp.ones((n_eps,), bool))
            data = Dataset(steps, jnp.int32(n_eps), EpisodeTable(r, ()), jnp.int32(n_eps))
            return learner.fit(state, data), None

        state, _ = jax.lax.scan(one_fit, learner.init(key), jax.random.split(key, 60))
        return state.params.W[0, 0]

    w = np.asarray(jax.jit(jax.vmap(run))(jax.random.split(jax.random.PRNGKey(1), 4)))
    assert np.all(np.abs(w - 2.0) < 0.5), w
