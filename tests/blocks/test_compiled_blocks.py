"""The new blocks inside a compiled diagram: event -> hold timing, constant, basic ops,
discretisation driving a selector whose lists switch back and forth."""
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from hrljax import Diagram, compile_diagram
from hrljax.blocks import (add_block, constant_block, discretization_block, event_block, function_block,
                           hold_state_block, selector_block, sign_block, squared_norm_block)
from hrljax.envs.base import Environment


class T(NamedTuple):
    t: jax.Array


def counter_env(horizon=100):
    """obs = [t] after t steps."""

    def reset(key, params):
        del key, params
        return jnp.zeros((1,), jnp.float32), T(jnp.zeros((), jnp.int32))

    def step(key, state, action, params):
        del key, action, params
        t = state.t + 1
        return t.astype(jnp.float32)[None], T(t), jnp.float32(0.0), jnp.zeros((), bool)

    return Environment("counter", reset, step, (), (1,), (1,), horizon, 1.0)


def test_event_hold_constant_ops_and_discretised_selector_in_a_compiled_diagram():
    dg = Diagram("blocks")
    dg.add(event_block("ev", lambda s: jnp.mod(s[0], 3.0) == 0.0), inputs=["state"])
    dg.add(hold_state_block("hold", n=1), inputs=["state"], alarms=["ev"])
    dg.add(sign_block("neg"), inputs=["hold"])
    dg.add(squared_norm_block("sq"), inputs=["hold"])
    dg.add(discretization_block("bins", [0.0], [100.0], [10]), inputs=["state"])
    dg.add(function_block("mode", lambda b: jnp.mod(b, 2)), inputs=["bins"])
    dg.add(constant_block("k", 1))
    dg.add(selector_block("sel", [[sign_block("minus_k")], [add_block("total")]]), inputs=["mode", "neg", "sq", "k"])
    assert dg.order()[3:] == ["ev", "hold", "neg", "sq", "bins", "mode", "k", "sel"]
    compiled = compile_diagram(dg, counter_env())
    stages = compiled.stages(False)
    assert all(s.kind == "lane" for s in stages)

    @jax.jit
    def run(key):
        lane = compiled.reset(compiled.begin_run(compiled.init(key)))

        def body(lane, _):
            for s in stages:
                lane = s.fn(lane, jnp.ones((), bool))
            b = lane.blocks
            return lane, jnp.stack([b["hold"].output[0], b["sel"].output[0], b["sel"].index.astype(jnp.float32),
                                    b["ev"].alarm.astype(jnp.float32)])

        return jax.lax.scan(body, lane, None, length=35)[1]

    out = np.asarray(run(jax.random.PRNGKey(0)))
    t = np.arange(1, 36)
    hold = 3 * (t // 3)  # the event fires on multiples of 3 and the hold (later in the order) sees it at once
    np.testing.assert_array_equal(out[:, 3], (t % 3 == 0))
    np.testing.assert_array_equal(out[:, 0], hold)
    mode = (t // 10) % 2
    np.testing.assert_array_equal(out[:, 2], mode)
    want = np.where(mode == 0, -1.0, -hold + hold ** 2 + 1.0)  # list 0: -k; list 1: neg + sq + k
    np.testing.assert_allclose(out[:, 1], want)
