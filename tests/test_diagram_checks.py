"""Build-time checks: every invalid diagram fails in Diagram.add/connect/check/order or in
compile_diagram with one of our exception types, a message naming the block(s) and saying what
to do — and without compiling anything with XLA."""
import jax.numpy as jnp
import pytest
from jax import monitoring

from hrljax import Diagram, compile_diagram
from hrljax.blocks import (add_block, constant_block, control_block, discretization_block, event_block,
                           function_block, selector_block)
from hrljax.distributions import diag_gaussian_distribution
from hrljax.envs.switched import switched_integrator
from hrljax.errors import (ActionShapeError, ConfigError, ConnectionError_, ControlBlockError, CycleError,
                           DiagramError, DuplicateNameError, RewardError, SelectorError, ShapeError, SinkError,
                           UnknownBlockError)
from hrljax.features import identity
from hrljax.learners import adaptive_step, pgpe
from hrljax.policies import deterministic_linear

ENV = switched_integrator()
_compiles = []
monitoring.register_event_duration_secs_listener(
    lambda name, *a, **kw: _compiles.append(name) if name == "/jax/core/compile/backend_compile_duration" else None)


def learner(n=1):
    return pgpe(deterministic_linear(identity(n), 1), diag_gaussian_distribution(jnp.zeros(n), 1.0),
                adaptive_step(0.1), 0.99)


def cb(name, n=1, **kw):
    kw.setdefault("horizon", 10)
    if "n_steps_per_fit" not in kw:
        kw.setdefault("n_episodes_per_fit", 2)
    return control_block(name, learner(n), **kw)


def f(name, fn=lambda v: v):
    return function_block(name, fn)


def valid():
    dg = Diagram("ok")
    dg.add(f("mode", lambda s: (s[0] >= 0).astype(jnp.int32)[None]), inputs=["state"])
    dg.add(selector_block("sel", [[cb("a")], [cb("b")]]), inputs=["mode", "state"])
    dg.connect_reward("reward", "a")
    dg.connect_reward("reward", "b")
    return dg


@pytest.fixture(scope="module", autouse=True)
def warm_up():
    """Eager constants (PRNGKey, ...) are compiled once per process; afterwards a build-time check
    must not compile anything."""
    compile_diagram(valid(), ENV)


def fails(exc, *words, build):
    """``build()`` raises ``exc`` whose message holds every word, without any XLA compilation."""
    _compiles.clear()
    with pytest.raises(exc) as info:
        build()
    msg = str(info.value)
    for w in words:
        assert w in msg, (w, msg)
    assert isinstance(info.value, DiagramError) and isinstance(info.value, ValueError)
    assert _compiles == [], "a build-time check reached XLA"
    return msg


def compiled(dg, env=ENV):
    return lambda: compile_diagram(dg, env)


def test_the_valid_reference_diagram_compiles():
    assert valid().order() == ["state", "reward", "last_action", "mode", "sel"]


def test_cycle_names_every_block_on_it():
    dg = Diagram()
    dg.add(f("f1"), inputs=["state"])
    dg.add(f("f2"), inputs=["f1"])
    dg.add(f("f3"), inputs=["f2"])
    dg.connect_input("f3", "f1")
    dg.add(cb("low"), inputs=["f3"], reward="reward")
    msg = fails(CycleError, "'f1'", "'f2'", "'f3'", "alarm connection", build=dg.order)
    assert "low" not in msg


def test_cycle_through_a_reward_connection():
    dg = Diagram()
    dg.add(cb("c"), inputs=["state"], reward="r")
    dg.add(f("r", lambda a: a), inputs=["c"])
    dg.add(f("out"), inputs=["r"])
    fails(CycleError, "'c'", "'r'", build=dg.order)


def test_block_feeding_itself():
    dg = Diagram()
    dg.add(f("loop"), inputs=["state"])
    dg.connect_input("loop", "loop")
    fails(CycleError, "'loop'", "itself", build=dg.check)


def test_reward_into_a_block_that_cannot_learn():
    dg = Diagram()
    dg.add(f("g"), inputs=["state"], reward="reward")
    fails(RewardError, "'g'", "cannot learn", "control block", build=dg.check)


def test_two_reward_connections():
    dg = Diagram()
    dg.add(f("r2"), inputs=["reward"])
    dg.add(cb("c"), inputs=["state"], reward="reward")
    dg.connect_reward("r2", "c")
    fails(RewardError, "'c'", "2 reward connections", "add block", build=dg.check)


def test_control_block_without_reward():
    dg = Diagram()
    dg.add(cb("c"), inputs=["state"])
    fails(RewardError, "'c'", "no reward connection", build=dg.check)


def test_input_from_a_block_not_in_the_diagram():
    dg = Diagram()
    dg.add(cb("c"), inputs=["ghost"], reward="reward")
    fails(UnknownBlockError, "'ghost'", "'c'", "Diagram.add", build=dg.order)


def test_connection_into_a_block_not_in_the_diagram():
    dg = Diagram()
    fails(UnknownBlockError, "'nowhere'", "add it first", build=lambda: dg.connect_input("state", "nowhere"))
    fails(UnknownBlockError, "'reward'", "placeholder", build=lambda: dg.connect_reward("state", "reward"))


def test_empty_diagram_has_no_sink():
    fails(SinkError, "no blocks", build=Diagram().order)


def test_two_sinks_are_named():
    dg = Diagram()
    dg.add(cb("c1"), inputs=["state"], reward="reward")
    dg.add(cb("c2"), inputs=["state"], reward="reward")
    fails(SinkError, "exactly one sink", "c1", "c2", build=dg.order)


def test_event_generators_never_produce_the_action():
    dg = Diagram()
    dg.add(event_block("ev", lambda s: s[0] > 0), inputs=["state"])
    fails(SinkError, "none", build=dg.order)


def test_selector_first_input_must_be_an_index():
    dg = Diagram()
    dg.add(selector_block("sel", [[cb("a")], [cb("b")]]), inputs=["state", "state"])
    dg.connect_reward("reward", "a")
    dg.connect_reward("reward", "b")
    fails(SelectorError, "'sel'", "'state'", "float32", "index", build=compiled(dg))


def test_selector_without_inputs():
    dg = Diagram()
    dg.add(selector_block("sel", [[f("a")]]))
    fails(SelectorError, "'sel'", "no inputs", "index first", build=dg.order)


def test_selector_with_empty_lists():
    fails(SelectorError, "'sel'", "non-empty", build=lambda: selector_block("sel", []))
    fails(SelectorError, "'sel'", "list 0 is empty", build=lambda: selector_block("sel", [[]]))


def test_selector_index_source_out_of_range():
    dg = Diagram()
    dg.add(discretization_block("bins", [-3.0], [3.0], [4], out_of_range=0), inputs=["state"])
    dg.add(selector_block("sel", [[f("a")], [f("b")]]), inputs=["bins", "state"])
    fails(SelectorError, "'sel'", "'bins'", "[0, 3]", "2 list", build=dg.order)
    dg2 = Diagram()
    dg2.add(constant_block("k", 2), inputs=[])
    dg2.add(selector_block("sel", [[f("a")], [f("b")]]), inputs=["k", "state"])
    fails(SelectorError, "'k'", "[2, 2]", build=dg2.order)


def test_selector_lists_must_end_with_the_same_output():
    dg = Diagram()
    dg.add(f("mode", lambda s: jnp.zeros((1,), jnp.int32)), inputs=["state"])
    dg.add(selector_block("sel", [[f("a")], [f("b", lambda v: jnp.concatenate([v, v]))]]), inputs=["mode", "state"])
    fails(ShapeError, "'sel'", "'a'", "'b'", "same output shape", build=compiled(dg))


def test_input_connection_into_an_inner_block():
    dg = valid()
    fails(ConnectionError_, "'a'", "'sel'", "connect the input to 'sel'", build=lambda: dg.connect_input("state", "a"))


def test_inner_reward_from_another_list_or_from_later_in_the_list():
    dg = Diagram()
    dg.add(f("mode", lambda s: jnp.zeros((1,), jnp.int32)), inputs=["state"])
    dg.add(selector_block("sel", [[cb("a")], [f("r"), cb("b")]]), inputs=["mode", "state"])
    dg.connect_reward("r", "a")
    dg.connect_reward("r", "b")
    fails(RewardError, "'r'", "'a'", "different lists", build=dg.check)
    dg2 = Diagram()
    dg2.add(f("mode", lambda s: jnp.zeros((1,), jnp.int32)), inputs=["state"])
    dg2.add(selector_block("sel", [[cb("a"), f("r")]]), inputs=["mode", "state"])
    dg2.connect_reward("r", "a")
    fails(CycleError, "'r'", "'a'", "after", build=dg2.check)


def test_input_shape_that_cannot_feed_the_block():
    dg = Diagram()
    dg.add(f("pair", lambda v: v @ jnp.ones((2, 1))), inputs=["state"])  # needs a [2] input, gets [1]
    dg.add(cb("c"), inputs=["pair"], reward="reward")
    fails(ShapeError, "'pair'", "shapes", build=compiled(dg))


def test_control_block_state_size_that_its_features_reject():
    dg = Diagram()
    dg.add(cb("c", n=2), inputs=["state"], reward="reward")  # identity(2) features, a [1] state
    fails(ShapeError, "'c'", build=compiled(dg))


def test_input_dtype_that_cannot_feed_the_block():
    dg = Diagram()
    dg.add(f("lookup", lambda i: jnp.zeros((3, 1))[i[0]]), inputs=["state"])  # indexing with a float
    dg.add(cb("c"), inputs=["lookup"], reward="reward")
    fails(ShapeError, "'lookup'", "dtypes", build=compiled(dg))


def test_control_block_fit_settings():
    fails(ControlBlockError, "'c'", "exactly one of", build=lambda: cb("c", n_episodes_per_fit=2, n_steps_per_fit=3))
    fails(ControlBlockError, "'c'", "exactly one of", build=lambda: cb("c", n_episodes_per_fit=None))
    fails(ControlBlockError, "'c'", "n_episodes_per_fit", "positive", build=lambda: cb("c", n_episodes_per_fit=0))
    fails(ControlBlockError, "'c'", "n_steps_per_fit", "positive", build=lambda: cb("c", n_steps_per_fit=-1))
    fails(ControlBlockError, "'c'", "horizon", "positive", build=lambda: cb("c", horizon=0))


def test_environment_horizon_must_be_positive():
    fails(ConfigError, "horizon", "positive", build=compiled(valid(), switched_integrator(horizon=0)))


def test_duplicate_block_names():
    dg = Diagram()
    dg.add(f("g"), inputs=["state"])
    fails(DuplicateNameError, "'g'", "unique name", build=lambda: dg.add(f("g"), inputs=["state"]))
    fails(DuplicateNameError, "'state'", "reserved", build=lambda: dg.add(f("state")))
    dg2 = valid()
    fails(DuplicateNameError, "'a'", "inside selector 'sel'", build=lambda: dg2.add(cb("a"), inputs=["state"]))


def test_action_shape_must_match_the_env():
    dg = Diagram()
    dg.add(cb("c"), inputs=["state"], reward="reward")
    dg.add(f("twice", lambda a: jnp.concatenate([a, a])), inputs=["c"])
    fails(ActionShapeError, "'twice'", "(2,)", "(1,)", build=compiled(dg))


def test_a_valid_diagram_with_inner_connections_is_accepted():
    dg = Diagram()
    dg.add(f("mode", lambda s: jnp.zeros((1,), jnp.int32)), inputs=["state"])
    dg.add(selector_block("sel", [[f("r", lambda v: -v * v), cb("a")], [cb("b")]]), inputs=["mode", "state"])
    dg.add(add_block("total"), inputs=["sel"])
    dg.connect_reward("r", "a")
    dg.connect_reward("reward", "b")
    dg.connect_alarm("b", "a")
    assert dg.order()[-2:] == ["sel", "total"]
    compile_diagram(dg, ENV)


def test_reward_source_with_an_empty_output():
    dg = Diagram()
    dg.add(f("nothing", lambda s: s[:0]), inputs=["state"])
    dg.add(cb("c"), inputs=["state"], reward="nothing")
    fails(ShapeError, "'nothing'", "'c'", "empty", build=compiled(dg))
