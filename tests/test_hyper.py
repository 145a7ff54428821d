"""Hyper-parameters as data (hrljax.hyper): found by role, set per lane, read by the learners."""
import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from hrljax import Diagram, Runner, compile_diagram
from hrljax.blocks import control_block
from hrljax.distributions import diag_gaussian_distribution
from hrljax.envs.switched import switched_integrator
from hrljax.errors import ConfigError
from hrljax.features import identity
from hrljax.grid import grid_lanes, parse_assignment, parse_grid, value_lanes
from hrljax.hyper import Hyper, block_hyper, check_hyper_values, get_hyper, hyper, hyper_names, set_hyper
from hrljax.learners import adaptive_step, pgpe, reps, rwr
from hrljax.policies import deterministic_linear


def _diagram(learner):
    dg = Diagram("one")
    dg.add(control_block("agent", learner, horizon=40, n_episodes_per_fit=4), inputs=["state"], reward="reward")
    return compile_diagram(dg, switched_integrator())


def _pe(kind, value):
    policy, dist = deterministic_linear(identity(1), 1), diag_gaussian_distribution(jnp.zeros(1), 1.0)
    if kind == "pgpe":
        return pgpe(policy, dist, adaptive_step(value), gamma=0.99)
    return (reps if kind == "reps" else rwr)(policy, dist, value, gamma=0.99)


@pytest.fixture(scope="module")
def compiled():
    return {k: _diagram(_pe(k, v)) for k, v in (("pgpe", 0.5), ("reps", 1.0), ("rwr", 0.7))}


def test_hyper_is_a_pytree_with_named_leaves():
    h = hyper(eps=2.0, beta=0.5, positive=("eps",))
    leaves, tree = jax.tree_util.tree_flatten(h)
    assert [float(x) for x in leaves] == [0.5, 2.0]  # sorted names: beta, eps
    again = jax.tree_util.tree_unflatten(tree, leaves)
    assert isinstance(again, Hyper) and again.positive == ("eps",)
    keys = [jax.tree_util.keystr(p) for p, _ in jax.tree_util.tree_flatten_with_path(h)[0]]
    assert keys == ["['beta']", "['eps']"]
    assert float(h.replace(eps=3.0)["eps"]) == 3.0 and float(h["eps"]) == 2.0
    with pytest.raises(KeyError, match="gamma"):
        h.replace(gamma=1.0)


def test_adaptive_step_reads_eps_from_its_state():
    """The step length is sqrt(eps) of the state's eps, lane by lane under vmap."""
    tx = adaptive_step(1.0)
    params = jnp.zeros(3)
    g = jnp.array([3.0, -4.0, 12.0])
    state = jax.vmap(lambda e: tx.init(params)._replace(hyper=tx.init(params).hyper.replace(eps=e)))(
        jnp.array([1.0, 4.0, 9.0]))
    updates, _ = jax.vmap(tx.update, in_axes=(None, 0))(-g, state)
    np.testing.assert_allclose(np.linalg.norm(np.asarray(updates), axis=1), [1.0, 2.0, 3.0], rtol=1e-6)


def test_names_are_found_by_role(compiled):
    assert list(hyper_names(compiled["pgpe"])) == ["agent.eps"]
    assert list(hyper_names(compiled["reps"])) == ["agent.eps"]
    assert list(hyper_names(compiled["rwr"])) == ["agent.beta"]


def test_wrong_names_and_values_are_refused_in_words(compiled):
    c = compiled["rwr"]
    with pytest.raises(ConfigError, match="no block 'high'.*agent.beta"):
        check_hyper_values(c, {"high.eps": 1.0})
    with pytest.raises(ConfigError, match="block 'agent' has no such hyper-parameter.*agent.beta"):
        check_hyper_values(c, {"agent.eps": 1.0})
    with pytest.raises(ConfigError, match="must be > 0"):
        check_hyper_values(c, {"agent.beta": np.array([0.5, -1.0])})
    with pytest.raises(ConfigError, match="BLOCK.PARAM"):
        check_hyper_values(c, {"beta": 1.0})


@pytest.mark.parametrize("kind,name", [("pgpe", "agent.eps"), ("reps", "agent.eps"), ("rwr", "agent.beta")])
def test_a_lane_with_another_value_learns_as_a_run_with_that_value(compiled, kind, name):
    """Per-lane values: lane 1 with value v equals a diagram built with v (same key)."""
    base = {"pgpe": 0.5, "reps": 1.0, "rwr": 0.7}[kind]
    other = {"pgpe": 2.0, "reps": 0.2, "rwr": 3.0}[kind]
    runner = Runner(compiled[kind], n_experiments=2, seed=1)
    state = set_hyper(runner.init(), compiled[kind].diagram, {name: np.array([base, other])})
    got = np.asarray(get_hyper(state, compiled[kind].diagram, name))
    np.testing.assert_array_equal(got, np.asarray([base, other], got.dtype))
    state, _ = runner.learn(state, 8)
    ref = Runner(_diagram(_pe(kind, other)), n_experiments=2, seed=1)
    ref_state, _ = ref.learn(ref.init(), 8)
    mine = jax.tree_util.tree_map(lambda x: np.asarray(x[1]), state.blocks["agent"].core.learner.rho)
    want = jax.tree_util.tree_map(lambda x: np.asarray(x[1]), ref_state.blocks["agent"].core.learner.rho)
    jax.tree_util.tree_map(np.testing.assert_array_equal, mine, want)
    first = jax.tree_util.tree_map(lambda x: np.asarray(x[0]), state.blocks["agent"].core.learner.rho)
    assert not all(np.array_equal(a, b) for a, b in zip(jax.tree_util.tree_leaves(first),
                                                         jax.tree_util.tree_leaves(mine)))


def test_optax_inject_hyperparams_is_recognised():
    tx = optax.inject_hyperparams(optax.sgd)(learning_rate=0.1)
    state = {"opt": tx.init(jnp.zeros(2)), "other": Hyper({"k": jnp.ones(())})}
    assert sorted(block_hyper(state)) == ["k", "learning_rate"]


def test_grid_lanes_repeat_the_experiments_for_every_value():
    ids, values = grid_lanes([5.0, 10.0, 20.0], 3, first_experiment=2)
    assert ids.tolist() == [2, 3, 4] * 3
    assert values.tolist() == [5.0] * 3 + [10.0] * 3 + [20.0] * 3
    assert value_lanes(1, 3) == slice(3, 6)


def test_parsing_assignments_and_grids():
    assert parse_assignment("high.eps=10") == ("high.eps", "10", 10.0)
    assert parse_grid("high.eps=5,10,2e1") == ("high.eps", ["5", "10", "2e1"], [5.0, 10.0, 20.0])
    for bad, match in (("high.eps", "BLOCK.PARAM=VALUE"), ("eps=3", "BLOCK.PARAM=VALUE"),
                       ("high.eps=abc", "not a number"), ("high.eps=nan", "finite")):
        with pytest.raises(ConfigError, match=match):
            parse_assignment(bad)
    with pytest.raises(ConfigError, match="twice"):
        parse_grid("high.eps=5,5.0")
    with pytest.raises(ConfigError, match="empty"):
        parse_grid("high.eps=5,,6")


def test_blocks_inside_a_selector_have_their_own_hyper_parameters():
    """A selector's state holds its inner blocks' states; each inner block is addressed by its own
    name, and the selector has none of theirs (it used to collect both controllers' ``eps`` and
    refuse them as a clash)."""
    from hrljax import Runner, compile_diagram
    from hrljax.experiments.mode_switching import mode_switching_experiment
    from hrljax.hyper import get_hyper, hyper_names, set_hyper

    ex = mode_switching_experiment(high="q")
    compiled = compile_diagram(ex.diagram, ex.env)
    names = hyper_names(compiled)
    assert {"left.eps", "right.eps"} <= set(names)
    assert not [n for n in names if n.startswith("sel.")]
    state = Runner(compiled, n_experiments=2).init()
    before = np.asarray(get_hyper(state, ex.diagram, "right.eps"))
    new = set_hyper(state, ex.diagram, {"left.eps": [2.0, 3.0]})
    np.testing.assert_allclose(get_hyper(new, ex.diagram, "left.eps"), [2.0, 3.0])
    np.testing.assert_array_equal(get_hyper(new, ex.diagram, "right.eps"), before)
