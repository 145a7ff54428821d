"""Differentiable rollouts (hrljax.rollout): the engine's numbers, the gradient, and where it is cut."""
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from hrljax import Runner, compile_diagram, learned_params
from hrljax.errors import ConfigError
from hrljax.parameters import with_learned
from hrljax.rollout import rollout
from tests.probes import line_env, line_pilot

GAMMA = 0.9


@pytest.fixture(scope="module")
def line():
    """A one-block diagram on the line: the pilot steps ``a = theta`` (a learner that never fits)."""
    before = jax.config.jax_enable_x64
    jax.config.update("jax_enable_x64", True)
    dg = line_pilot(0.3, GAMMA)
    compiled = compile_diagram(dg, line_env(GAMMA), precision="float64")
    state = compiled.init(jax.random.PRNGKey(0))

    @jax.jit
    def run(theta):
        r = rollout(compiled, state, jax.random.PRNGKey(1), episodes=2, cycles=40, params={"pilot": theta})
        return r.env_return[0], r

    yield dg, compiled, state, run, jax.jit(jax.grad(lambda th: run(th)[0]))
    jax.config.update("jax_enable_x64", before)


def test_line_return_and_its_gradient_stop_at_the_event(line):
    """R(theta) = sum_{t<N} gamma^t (t+1) theta with N = floor(1/theta) + 1 steps: the gradient
    is sum_{t<N} gamma^t (t+1), the episode's end (an event) held where it is."""
    _, _, _, run, grad = line
    theta = 0.3
    n = math.floor(1 / theta) + 1
    value, r = run(jnp.array([theta]))
    assert np.asarray(r.length).tolist() == [n, n] and bool(np.all(r.finished))
    expected = sum(GAMMA**t * (t + 1) * theta for t in range(n))
    np.testing.assert_allclose(value, expected, rtol=1e-12)
    np.testing.assert_allclose(r.block_return["pilot"], [expected] * 2, rtol=1e-12)  # its own return: the same
    assert np.asarray(r.block_episodes["pilot"]).tolist() == [1, 1]
    g = grad(jnp.array([theta]))[0]
    np.testing.assert_allclose(g, sum(GAMMA**t * (t + 1) for t in range(n)), rtol=1e-12)
    h = 1e-6  # no event moves: the difference quotient agrees
    fd = (run(jnp.array([theta + h]))[0] - run(jnp.array([theta - h]))[0]) / (2 * h)
    np.testing.assert_allclose(g, fd, rtol=1e-8)


def test_line_gradient_does_not_see_a_moving_event(line):
    """At theta = 0.3332 the episode ends after 4 steps, at theta + 1e-3 after 3: the difference
    quotient sees the jump, the gradient (event held) is the 4-step one."""
    _, _, _, run, grad = line
    theta, h = 0.3332, 1e-3
    lengths = [int(run(jnp.array([t]))[1].length[0]) for t in (theta - h, theta, theta + h)]
    assert lengths == [4, 4, 3]
    g = float(grad(jnp.array([theta]))[0])
    np.testing.assert_allclose(g, sum(GAMMA**t * (t + 1) for t in range(4)), rtol=1e-12)
    fd = float((run(jnp.array([theta + h]))[0] - run(jnp.array([theta - h]))[0]) / (2 * h))
    assert fd < -50 * g  # the jump -gamma^3 * 4 theta over 2h, of the other sign


def test_rollout_errors_name_the_argument(line):
    dg, compiled, state, _, _ = line
    with pytest.raises(ConfigError, match="episodes"):
        rollout(compiled, state, jax.random.PRNGKey(0), episodes=0)
    with pytest.raises(ConfigError, match="'pilot'.*shape"):
        with_learned(state, dg, "pilot", jnp.zeros((3,)))
    with pytest.raises(ConfigError, match="no block 'nope'"):
        with_learned(state, dg, "nope", jnp.zeros((1,)))
    with pytest.raises(ConfigError, match="pilot.eps: block 'pilot' has none named 'eps'"):
        rollout(compiled, state, jax.random.PRNGKey(0), episodes=1, hyper={"pilot.eps": 1.0})


@pytest.fixture(scope="module")
def h_pi():
    """The H-PI agent (integral over each low-level episode), float64, evaluated at its means."""
    from hrljax.experiments.ship_steering import hierarchical

    before = jax.config.jax_enable_x64
    jax.config.update("jax_enable_x64", True)
    ex = hierarchical("h-pi", "small", precision="float64", error_integral="low-episode")
    compiled = compile_diagram(ex.diagram, ex.env, precision="float64", deterministic_evaluation=True)
    yield ex, compiled
    jax.config.update("jax_enable_x64", before)


def _pinned(state, dg):
    """Gains (0.3, 0.002) and reference point (90, 110), every std 0: learning then draws the means."""
    low, high = learned_params(state, dg, "low"), learned_params(state, dg, "high")
    n = state.t.shape[0]
    low = low._replace(mu=jnp.broadcast_to(jnp.array([0.3, 0.002]), (n, 2)), std=jnp.zeros((n, 2)))
    high = high._replace(W=jnp.broadcast_to(jnp.array([[90.0], [110.0]]), (n, 2, 1)), std=jnp.zeros((n, 2)))
    return with_learned(with_learned(state, dg, "low", low), dg, "high", high)


def test_rollout_equals_the_engine_and_the_learners_own_returns(h_pi):
    """With every std 0 a learning episode acts as the means do: its env return and length are
    the rollout's, and each control block's own return is the mean of the returns its dataset
    records."""
    ex, compiled = h_pi
    dg = ex.diagram
    runner = Runner(compiled, n_experiments=2, seed=0)
    state = _pinned(runner.init(), dg)
    lane = jax.tree_util.tree_map(lambda x: x[0], state)
    r = jax.jit(lambda s: rollout(compiled, s, jax.random.PRNGKey(5), episodes=1, cycles=300))(lane)
    assert bool(r.finished[0])
    learnt, metrics = runner.learn(state, 1)  # no fit is due after one episode: the datasets hold its returns
    np.testing.assert_allclose(r.env_return[0], metrics.J[0], rtol=1e-12)
    assert int(r.length[0]) == int(metrics.L[0])
    for name in ("low", "high"):
        ds = dg.all_blocks()[name].dataset(jax.tree_util.tree_map(lambda x: x[0], learnt.blocks[name]))
        n = int(ds.n_episodes)
        assert n == int(r.block_episodes[name][0]) > 0
        np.testing.assert_allclose(r.block_return[name][0], np.mean(np.asarray(ds.episodes.J[:n])), rtol=1e-12)


def test_gradient_check_meets_its_goal(h_pi):
    """scripts/gradient_check.py's check (item: low.K_P, low.K_I, high.mean[0], high.mean[1])."""
    from hrljax.experiments.gradient_check import gradient_check

    result = gradient_check(cycles=200)
    assert result.same_events
    assert min(abs(g) for g in result.grad) > 1e-3  # every parameter matters at the pinned point
    assert result.max_rel_err <= 1e-4
