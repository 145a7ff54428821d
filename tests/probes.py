"""Test doubles: a counter environment, a line environment and a probe learner whose actions expose its state."""
from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from hrljax.envs.base import Environment
from hrljax.learners.base import Dataset, Learner


class CounterState(NamedTuple):
    t: jax.Array


def counter_env(horizon: int = 50, absorb_at: int = -1) -> Environment:
    """obs = [t] after t steps; reward r_t = t (the step's index, 1-based); absorbing at ``absorb_at``."""

    def reset(key, params):
        del key, params
        return jnp.zeros((1,), jnp.float32), CounterState(jnp.zeros((), jnp.int32))

    def step(key, state, action, params):
        del key, action, params
        t = state.t + 1
        return t.astype(jnp.float32)[None], CounterState(t), t.astype(jnp.float32), t == absorb_at

    return Environment("counter", reset, step, (), (1,), (1,), horizon, 0.5)


class ProbeState(NamedTuple):
    n_fits: jax.Array
    n_starts: jax.Array
    last_fit: Dataset  # the dataset of the latest fit


def line_env(gamma: float = 0.9) -> Environment:
    """x' = x + a from x = 0 (the real dtype), reward x', absorbing once x > 1: with a constant
    action theta an episode lasts N = floor(1/theta) + 1 steps and returns
    sum_{t<N} gamma^t (t+1) theta."""
    from hrljax.precision import real_dtype

    def reset(key, params):
        x = jnp.zeros((1,), real_dtype())
        return x, x

    def step(key, state, action, params):
        x = state + action.astype(state.dtype)
        return x, x, x[0], x[0] > 1.0

    return Environment("line", reset, step, (), (1,), (1,), horizon=50, gamma=gamma)


def line_pilot(theta: float = 0.3, gamma: float = 0.9):
    """A one-block diagram for :func:`line_env`: the control block ``pilot`` acts ``a = theta``
    (a learner that never fits), rewarded by the env's reward."""
    from hrljax import Diagram
    from hrljax.blocks import control_block
    from hrljax.learners import fixed_policy
    from hrljax.policies import DeterministicPolicy

    constant = DeterministicPolicy(1, lambda th, obs: th[:1])
    dg = Diagram("line")
    dg.add(control_block("pilot", fixed_policy(constant, [theta], gamma), horizon=50, n_episodes_per_fit=1),
           inputs=[Diagram.STATE], reward=Diagram.REWARD)
    return dg


def probe_learner(dataset_like: Dataset | None = None, gamma: float = 1.0, needs_steps: bool = True) -> Learner:
    """act = [1000 * n_fits + n_starts]; fit stores the dataset it was given."""

    def init(key):
        del key
        z = jnp.zeros((), jnp.int32)
        return ProbeState(z, z, dataset_like)

    def episode_start(state, key):
        del key
        return state._replace(n_starts=state.n_starts + 1)

    def act(state, obs, key):
        del obs, key
        return (1000.0 * state.n_fits + state.n_starts).astype(jnp.float32)[None]

    def fit(state, dataset):
        # the fields, not the packed rows they were read from (the state keeps one structure)
        return state._replace(n_fits=state.n_fits + 1, last_fit=dataset._replace(steps=dataset.steps._replace(packed=None)))

    return Learner(init, episode_start, act, fit, lambda s: s.n_starts, gamma, needs_steps, "probe")


def empty_dataset(step_capacity: int, episode_capacity: int, ds: int = 1, da: int = 1) -> Dataset:
    from hrljax.learners.base import EpisodeTable, StepBuffer

    f = jnp.zeros
    steps = StepBuffer(f((step_capacity, ds)), f((step_capacity, da)), f((step_capacity,)), f((step_capacity, ds)),
                       f((step_capacity,), bool), f((step_capacity,), bool))
    return Dataset(steps, jnp.zeros((), jnp.int32), EpisodeTable(f((episode_capacity,)), f((episode_capacity,), jnp.int32)),
                   jnp.zeros((), jnp.int32))


def one_lane_cycle(compiled, learn: bool):
    """A jitted single-experiment cycle, fits applied where due (mirrors the runner, no vmap)."""
    stages = compiled.stages(learn)

    def cycle(lane):
        for st in stages:
            if st.kind in ("lane", "sparse"):  # a sparse phase's fn checks nothing: apply where needed
                lane = jax.lax.cond(st.phase.which(lane.blocks[st.block]), lambda l: st.fn(l, jnp.ones((), bool)),
                                    lambda l: l, lane) if st.kind == "sparse" else st.fn(lane, jnp.ones((), bool))
            else:
                bs = jax.lax.cond(st.phase.due(lane.blocks[st.block]), st.phase.fit, lambda b: b, lane.blocks[st.block])
                lane = lane._replace(blocks={**lane.blocks, st.block: bs})
        return lane

    return jax.jit(cycle)


def assert_loops_as_configured(jitted, *args) -> None:
    """``jitted``'s run loop is compiled as hrljax._xla_flags says: with hoisting on, into one
    function (no scatter or YNNPACK fusion in the program, no while left at its top level); with
    it off, the loop stays a top-level while on XLA's thunk runtime."""
    from hrljax import _xla_flags

    text = jitted.lower(*args).compile().as_text()  # cached once the program has run
    top = text[text.index("\nENTRY"):]
    if _xla_flags.HOISTED_LOOPS:
        assert "scatter(" not in text and "__ynn_fusion" not in text
        assert " while(" not in top and "xla_cpu_small_call" in text
    else:
        assert " while(" in top
