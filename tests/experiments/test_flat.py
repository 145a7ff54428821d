import math

import jax
import numpy as np
import pytest

from hrljax import Runner, compile_diagram
from hrljax.experiments.flat import FLAT, flat, flat_features
from hrljax.experiments.ship_steering import Experiment
from hrljax.learners import GPOMDPState, PGPEState
from tests.probes import assert_loops_as_configured


def test_thesis_settings():
    for alg in FLAT:
        e = flat(alg)
        assert isinstance(e, Experiment) and e.algorithm == alg and e.domain == "small"
        assert e.learn_episodes == 200 and e.epochs == 25
        assert e.eval_episodes == (40 if alg == "gpomdp" else 20)
        agent = e.diagram.blocks["agent"]
        assert agent.kind == "control"
        assert agent.params.endswith(f"H={e.env.horizon}, fit/{40 if alg == 'gpomdp' else 20} eps")
        assert e.diagram.reward_source("agent") == "reward"
    assert flat_features().n_features == 150
    assert flat("gpomdp").diagram.blocks["agent"].params.startswith("GPOMDP-M2018")
    assert flat("gpomdp", preset="corrected").diagram.blocks["agent"].params.startswith("GPOMDP,")
    with pytest.raises(ValueError):
        flat("h-pgpe")
    with pytest.raises(ValueError):
        flat("reps", domain="regular")


@pytest.mark.parametrize("alg", FLAT)
def test_builds_and_compiles(alg):
    e = flat(alg)
    c = compile_diagram(e.diagram, e.env)
    lane = jax.eval_shape(c.init, jax.random.PRNGKey(0))
    core = lane.blocks["agent"].core
    if alg == "gpomdp":
        assert isinstance(core.learner, GPOMDPState)
        assert core.learner.params.W.shape == (1, 150) and core.learner.params.std.shape == (1,)
        steps = jax.eval_shape(c.diagram.blocks["agent"].dataset, lane.blocks["agent"]).steps
        assert steps.s.shape == (40 * 5000, 4) and steps.a.shape == (40 * 5000, 1)
    else:
        assert isinstance(core.learner, PGPEState)
        assert core.learner.rho.mu.shape == (150,) and core.learner.theta.shape == (150,)
        ds = jax.eval_shape(c.diagram.blocks["agent"].dataset, lane.blocks["agent"])
        assert ds.steps.s.shape[0] == 0 and ds.episodes.info.shape == (20, 150)


@pytest.mark.parametrize("alg", ["gpomdp", "reps"])
def test_short_learn_and_evaluate(alg):
    e = flat(alg, n_episodes_per_fit=2, eval_episodes=1, learn_episodes=2)
    # seed 1: in both lanes the two episodes differ (L 15 and 4.5 on average); a lane whose two
    # episodes are identical (e.g. both leave the map on step 1) has a zero GPOMDP gradient,
    # and then the adaptive step is 0
    r = Runner(compile_diagram(e.diagram, e.env), 2, seed=1)
    s0 = r.init()
    s, m = r.learn(s0, e.learn_episodes)
    assert np.all(np.asarray(m.episodes) == 2) and np.all(np.asarray(m.lane_steps) > 0)
    # the fit reduces over 150 weights: with hoisting on, no YNNPACK fusion either
    assert_loops_as_configured(r._learn, s0, jax.numpy.int32(e.learn_episodes))
    core = s.blocks["agent"].core
    np.testing.assert_array_equal(core.n_fits, [1, 1])
    if alg == "gpomdp":
        moved = np.abs(np.asarray(core.learner.params.W) - np.asarray(s0.blocks["agent"].core.learner.params.W))
        # adaptive step of length sqrt(1e-5) over (w, sigma)
        dstd = np.asarray(core.learner.params.std)[:, 0] - np.float32(0.03)
        total = np.sqrt((moved ** 2).sum(axis=(1, 2)) + dstd ** 2)
        np.testing.assert_allclose(total, math.sqrt(1e-5), rtol=1e-3)
        return  # the evaluation program is the same machinery for every learner: run it once, below
    assert np.all(np.isfinite(np.asarray(core.learner.rho.mu)))
    assert not np.allclose(core.learner.rho.mu, 0.0)  # the weighted mean of the drawn thetas
    s, m = r.evaluate(s, e.eval_episodes)
    assert np.all(np.asarray(m.episodes) == 1) and np.all(np.isfinite(np.asarray(m.J)))
