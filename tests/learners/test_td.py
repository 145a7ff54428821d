import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from hrljax import features as F
from hrljax.learners import (Dataset, EpisodeTable, StepBuffer, TDState, q_learning, sarsa_lambda, td_update,
                             watkins_q_lambda)
from hrljax.policies import boltzmann, epsilon_greedy

ALPHA, GAMMA, LAM = 0.5, 0.9, 0.8
Q0 = np.array([[0.2, 0.1], [0.0, 0.4], [0.3, 0.6]], np.float32)  # [state, action]
# a 3-state chain: 0 -right-> 1 -left-> 0 -right-> 1 -right-> 2 (absorbing)
CHAIN = [  # (s, a, r, s', absorbing, last)
    (0, 1, 0.0, 1, False, False),
    (1, 0, -0.5, 0, False, False),
    (0, 1, 0.0, 1, False, False),
    (1, 1, 1.0, 2, True, True),
]
# Final Q tables computed by hand (see the derivations in the comments of each case):
HAND_Q = {
    # T1 d=.36-.1=.26 Q01=.23; T2 d=-.5+.9*.23-0=-.293 Q10=-.1465; T3 d=.36-.23=.13 Q01=.295;
    # T4 d=1-.4=.6 Q11=.7
    "q": [[0.2, 0.295], [-0.1465, 0.7], [0.3, 0.6]],
    # a' = next executed action; e *= gamma*lam = .72 after each step (replacing traces)
    # T1 d=0+.9*Q10-.1=-.1 Q01=.05 e01=.72; T2 d=-.5+.9*.05-0=-.455 Q01=-.1138 Q10=-.2275;
    # T3 d=.9*.4+.1138=.4738 Q01=.1231 Q10=-.056932; T4 d=.6 Q01=.3391 Q10=.098588 Q11=.7
    "sarsa": [[0.2, 0.3391], [0.098588, 0.7], [0.3, 0.6]],
    # textbook Watkins: T1 a'=0 not greedy in s'=1 -> e=0; T2 a'=1 greedy -> e10=.72;
    # T3 d=.13 Q01=.295 Q10=-.1465+.0468; T4 d=.6 Q01=.295+.216 Q10=-.0997+.15552 Q11=.7
    "watkins": [[0.2, 0.511], [0.05582, 0.7], [0.3, 0.6]],
    # thesis QLambdaDiscrete: the cut tests a == argmax Q(s'): T1 kept, T2 cut, T3 kept
    "watkins_current": [[0.2, 0.45826], [-0.1465, 0.7], [0.3, 0.6]],
}
HAND_E = {  # traces after the last transition (absorbing: Watkins leaves them, SARSA decays)
    "sarsa": [[0.0, 0.5184], [0.373248, 0.72], [0.0, 0.0]],
    "watkins": [[0.0, 0.72], [0.5184, 1.0], [0.0, 0.0]],
    "watkins_current": [[0.0, 0.72], [0.0, 1.0], [0.0, 0.0]],
}


def _learner(kind, features=3, n_actions=2, policy=None, lr=ALPHA, trace="replacing"):
    policy = policy or epsilon_greedy(0.0)
    if kind == "q":
        return q_learning(features, n_actions, policy, lr, GAMMA)
    if kind == "sarsa":
        return sarsa_lambda(features, n_actions, policy, lr, GAMMA, LAM, trace)
    return watkins_q_lambda(features, n_actions, policy, lr, GAMMA, LAM, trace,
                            compare="next" if kind == "watkins" else "current")


def _rows(transitions, obs_dim=1, real=np.float32, index=np.int32):
    s, a, r, sn, ab, la = zip(*transitions)
    f = lambda x: jnp.asarray(np.asarray(x, real).reshape(len(transitions), obs_dim))
    return StepBuffer(f(s), jnp.asarray(np.asarray(a, index).reshape(-1, 1)), jnp.asarray(r, real),
                      f(sn), jnp.asarray(ab), jnp.asarray(la))


def _data(transitions, obs_dim=1, p=None):
    """The transitions as a dataset, in the dtypes of the precision policy ``p`` (default float32)."""
    real, index = (np.float32, np.int32) if p is None else (p.real, p.index)
    n = len(transitions)
    return Dataset(_rows(transitions, obs_dim, real, index), jnp.asarray(n, index),
                   EpisodeTable(jnp.zeros((n,), real), ()), jnp.asarray(sum(t[5] for t in transitions), index))


def _rel(got, want):
    got, want = np.ravel(np.asarray(got, np.float64)), np.ravel(want)
    return np.linalg.norm(got - want) / np.linalg.norm(want)


def _with_q(state, Q):
    return state._replace(W=jnp.asarray(Q, state.W.dtype).T)  # W [action, state], in the learner's dtype


@pytest.mark.parametrize("kind", ["q", "sarsa", "watkins", "watkins_current"])
def test_hand_computed_chain_one_transition_per_fit(kind, precision):
    learner = _learner(kind)
    assert learner.needs_steps
    one_row = [_data([tr], p=precision) for tr in CHAIN]

    @jax.jit
    def run(key, one_row, all_rows):
        start = learner.episode_start(_with_q(learner.init(key), Q0), key)
        state, after = start, []
        for d in one_row:  # the control block's n_steps_per_fit = 1: one fit per transition
            state = learner.fit(state, d)
            after.append(state)
        state4 = learner.fit(start, all_rows)  # one fit over the 4 rows
        return after, state4, learner.episode_start(state, key)

    after, state4, cleared = run(jax.random.PRNGKey(0), one_row, _data(CHAIN, p=precision))
    state = after[-1]
    assert state.W.dtype == precision.compute and state.count.dtype == precision.index
    if kind == "sarsa":  # waiting for a' after the first transition: nothing updated yet
        np.testing.assert_array_equal(after[0].W, Q0.T)
        assert bool(after[0].held.valid) and int(after[0].count) == 0
    np.testing.assert_allclose(np.asarray(state.W).T, HAND_Q[kind], rtol=1e-6, atol=1e-7)
    if kind in HAND_E:
        np.testing.assert_allclose(np.asarray(state.e).T, HAND_E[kind], rtol=1e-6, atol=1e-7)
    assert not bool(state.held.valid) and int(state.count) == 4
    np.testing.assert_allclose(state4.W, state.W, rtol=1e-6, atol=1e-7)
    # traces are cleared at the own episode start
    assert np.all(np.asarray(cleared.e) == 0.0) and not bool(cleared.held.valid)
    want = _np_td(kind, Q0.T, CHAIN, lambda s: np.eye(3)[s], "replacing")  # the float64 reference
    tol = 1e-6 if precision.name == "float32" else 1e-10
    assert _rel(state.W, want) <= tol and _rel(state4.W, want) <= tol


def test_sarsa_truncated_episode_end_draws_a_next_from_the_policy(precision):
    learner = _learner("sarsa")  # greedy policy: a' = argmax Q(1, .) = 1
    Q = jnp.asarray(Q0, precision.compute)
    state = jax.jit(lambda k, d: learner.fit(_with_q(learner.init(k), Q), d))(
        jax.random.PRNGKey(0), _data([(0, 1, 0.0, 1, False, True)], p=precision))
    np.testing.assert_allclose(np.asarray(state.W).T[0, 1], 0.1 + ALPHA * (GAMMA * 0.4 - 0.1), rtol=1e-6)
    q = Q0.astype(np.float64)
    want = q[0, 1] + ALPHA * (GAMMA * q[1, 1] - q[0, 1])
    assert abs(float(state.W[1, 0]) - want) <= (1e-6 if precision.name == "float32" else 1e-10) * want
    assert not bool(state.held.valid)


def _np_td(kind, W, transitions, phi, trace):
    """Reference in float64: M-2018 order, a' = the next transition's action."""
    W = W.astype(np.float64).copy()
    e = np.zeros_like(W)
    for k, (s, a, r, sn, ab, _) in enumerate(transitions):
        f, fn = phi(s), phi(sn)
        a_next = transitions[k + 1][1] if k + 1 < len(transitions) else 0
        qn = W @ fn
        target = 0.0 if ab else (qn[a_next] if kind == "sarsa" else qn.max())
        delta = r + GAMMA * target - W[a] @ f
        if kind == "q":
            W[a] += ALPHA * delta * f
            continue
        if trace == "replacing":
            e[a] = np.where(f != 0, f, e[a])
        else:
            e[a] += f
        W += ALPHA * delta * e
        if kind == "sarsa":
            e *= GAMMA * LAM
        elif not ab:
            greedy = qn[a_next] >= qn.max() if kind == "watkins" else a == np.argmax(qn)
            e = e * GAMMA * LAM if greedy else np.zeros_like(e)
    return W


@pytest.mark.parametrize("kind,trace", [("q", "replacing"), ("sarsa", "accumulating"), ("watkins", "replacing")])
def test_linear_features_match_numpy(kind, trace, precision):
    """Q(s, a) = W[a] . phi(s) with 2 tilings over a 1-D state, 3 actions, a random episode."""
    feats = F.tiles([0.0], [1.0], [4], n_tilings=2)
    rng = np.random.default_rng(0)
    n = 12
    s = rng.uniform(0, 1, n + 1)
    tr = [(s[k], int(rng.integers(3)), float(rng.normal()), s[k + 1], k == n - 1, k == n - 1) for k in range(n)]
    W0 = rng.normal(size=(3, feats.n_features)).astype(np.float32)
    learner = _learner(kind, features=feats, n_actions=3, trace=trace)
    out = jax.jit(lambda k, W, d: learner.fit(learner.init(k)._replace(W=W), d))(
        jax.random.PRNGKey(0), jnp.asarray(W0, precision.compute), _data(tr, p=precision))
    phis = np.asarray(jax.jit(jax.vmap(feats.apply))(jnp.asarray(s[:, None], precision.real)), np.float64)
    lookup = {float(x): p for x, p in zip(s, phis)}
    want = _np_td(kind, W0, tr, lambda x: lookup[float(x)], trace)
    np.testing.assert_allclose(out.W, want, rtol=1e-5, atol=1e-6)
    assert out.W.dtype == precision.compute
    assert _rel(out.W, want) <= (1e-6 if precision.name == "float32" else 1e-10)


def test_td_update_is_the_tabular_rule():
    W = jnp.asarray(Q0.T)
    phi, phin = jnp.eye(3)[0], jnp.eye(3)[1]
    W1, _ = jax.jit(lambda W: td_update("q", W, jnp.zeros_like(W), phi, 1, 0.0, phin, False, 0, ALPHA, GAMMA))(W)
    assert np.isclose(float(W1[1, 0]), 0.23)


def test_act_returns_int32_of_shape_1_and_uses_the_schedule():
    eps = optax.linear_schedule(1.0, 0.0, 10)
    learner = _learner("q", policy=epsilon_greedy(eps))
    obs = jnp.array([1.0])

    @jax.jit
    def draws(key):
        state = _with_q(learner.init(key), Q0)
        keys = jax.random.split(key, 4000)
        at = lambda st: jax.vmap(lambda k: learner.act(st, obs, k))(keys)
        return at(state), at(state._replace(count=jnp.int32(10)))

    a0, a10 = draws(jax.random.PRNGKey(4))
    assert a0.shape == (4000, 1) and a0.dtype == jnp.int32
    frac0 = float(jnp.mean(a0 == 1))  # count 0: eps = 1, uniform
    frac10 = float(jnp.mean(a10 == 1))  # count 10: eps = 0, greedy
    assert abs(frac0 - 0.5) < 0.05 and frac10 == 1.0


def test_epsilon_greedy_and_boltzmann_probabilities():
    q = jnp.array([1.0, 3.0, 3.0, -1.0])
    eg, bz = epsilon_greedy(0.2), boltzmann(0.5)

    @jax.jit
    def run(key):
        keys = jax.random.split(key, 20000)
        samples = [jax.vmap(lambda k: pol.sample(q, k, jnp.int32(0)))(keys) for pol in (eg, bz)]
        return eg.probs(q, jnp.int32(0)), bz.probs(q, jnp.int32(0)), samples

    p_eg, p_bz, (a_eg, a_bz) = run(jax.random.PRNGKey(0))
    np.testing.assert_allclose(p_eg, [0.05, 0.45, 0.45, 0.05], rtol=1e-6)
    want_bz = np.exp(np.asarray(q, np.float64) / 0.5)
    want_bz /= want_bz.sum()
    np.testing.assert_allclose(p_bz, want_bz, rtol=1e-5)
    for a, want in ((a_eg, np.asarray(p_eg)), (a_bz, want_bz)):
        a = np.asarray(a)
        assert a.dtype == np.int32
        np.testing.assert_allclose(np.bincount(a, minlength=4) / a.size, want, atol=0.015)


def test_learns_the_chain():
    """4-state chain, start 0, right/left, +1 on reaching 3 (absorbing), -0.01 per step, horizon
    20; the control block's order: record, fit, then draw the next action (3 seeds vmapped).
    Q-learning, SARSA(lambda) and Watkins Q(lambda) all end greedy-right in states 0, 1, 2."""
    learners = [_learner(kind, features=4, policy=epsilon_greedy(0.3)) for kind in ("q", "sarsa", "watkins")]

    def run(learner, key):
        def step(carry, k):
            st, s, t, a = carry
            k1, k2 = jax.random.split(k)
            sn = jnp.clip(s + 2 * a - 1, 0, 3)
            absorbing = sn == 3
            t1 = t + 1
            last = absorbing | (t1 >= 20)
            r = jnp.where(absorbing, 1.0, -0.01)
            f = lambda x: jnp.reshape(x, (1, 1)).astype(jnp.float32)
            rows = StepBuffer(f(s), jnp.reshape(a, (1, 1)), jnp.reshape(r, (1,)), f(sn),
                              jnp.reshape(absorbing, (1,)), jnp.reshape(last, (1,)))
            st = learner.fit(st, Dataset(rows, jnp.int32(1), EpisodeTable(jnp.zeros((1,)), ()), jnp.int32(1)))
            s_new = jnp.where(last, 0, sn)
            started = learner.episode_start(st, k1)
            st = jax.tree_util.tree_map(lambda x, y: jnp.where(last, x, y), started, st)
            a_new = learner.act(st, jnp.reshape(s_new, (1,)).astype(jnp.float32), k2)[0]
            return (st, s_new, jnp.where(last, 0, t1), a_new), None

        st0 = learner.init(key)
        a0 = learner.act(st0, jnp.zeros((1,)), key)[0]
        (st, _, _, _), _ = jax.lax.scan(step, (st0, jnp.int32(0), jnp.int32(0), a0), jax.random.split(key, 800))
        return jnp.argmax(st.W, axis=0)[:3]  # greedy action in states 0, 1, 2

    keys = jax.random.split(jax.random.PRNGKey(0), 3)
    greedy = jax.jit(lambda keys: [jax.vmap(lambda k: run(l, k))(keys) for l in learners])(keys)
    for g in greedy:
        assert np.all(np.asarray(g) == 1), greedy
