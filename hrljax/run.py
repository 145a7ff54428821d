"""Learn / evaluate runs of a compiled diagram, all experiments vmapped in lock-step (spec §5).

Each experiment (lane) keeps its own episode bookkeeping: it resets itself when its episode ends
and, once it has done its episodes, waits (masked) until every lane is done. The whole run is one
``lax.while_loop`` inside one jitted function; ``learn`` and ``evaluate`` are compiled once each
and reused for every epoch.

Randomness: experiment ``i`` draws only from ``fold_in(PRNGKey(seed), i)``, so experiment ``k``
of a batch equals a batch of one started at ``first_experiment = k``.
"""
from __future__ import annotations

import time
from typing import NamedTuple

import jax
import jax.numpy as jnp

from hrljax.blocks.base import restore_data, strip_data
from hrljax.compile import CompiledDiagram, LaneState


class RunMetrics(NamedTuple):
    """Per-experiment results of one run (arrays of shape ``[experiments]``).

    ``J`` is the mean over the run's episodes of the env discounted return
    ``sum_t gamma^t r_t`` (env gamma, t from 0); ``L`` the mean episode length in env steps;
    ``lane_steps`` the env steps executed; ``episodes`` the episodes completed.
    """

    J: jax.Array
    L: jax.Array
    lane_steps: jax.Array
    episodes: jax.Array


class _Loop(NamedTuple):
    lanes: LaneState
    done: jax.Array
    J_sum: jax.Array
    L_sum: jax.Array
    ret: jax.Array
    disc: jax.Array
    length: jax.Array
    steps: jax.Array


def experiment_keys(seed: int, first_experiment: int, n_experiments: int) -> jax.Array:
    """``fold_in(PRNGKey(seed), i)`` for ``i`` in ``[first_experiment, first_experiment + n)``."""
    base = jax.random.PRNGKey(seed)
    idx = jnp.arange(first_experiment, first_experiment + n_experiments, dtype=jnp.uint32)
    return jax.vmap(lambda i: jax.random.fold_in(base, i))(idx)


def make_run(compiled: CompiledDiagram, learn: bool):
    """``run(lanes, n_episodes) -> (lanes, RunMetrics)`` over a batch of lanes (not jitted)."""
    stages = compiled.stages(learn)
    gamma = compiled.env.gamma

    def fit_stage(lanes: LaneState, name: str, phase) -> LaneState:
        """Fit ``name`` in the lanes that are due, one lane at a time.

        Under vmap, a per-lane ``cond`` computes the fit in every lane at every step, and even a
        batched fit hoisted behind ``jnp.any(due)`` pays for all lanes whenever one is due. Here
        the due lanes are visited in a ``while_loop``: each iteration slices one lane out,
        fits it and writes back its (small) non-data state, so the cost is the cost of the fits
        actually due.
        """
        bs = lanes.blocks[name]
        due = jax.vmap(phase.due)(bs)

        def fit_one(carry):
            bs, due = carry
            i = jnp.argmax(due)
            one = jax.tree_util.tree_map(lambda x: x[i], bs)
            fitted = phase.fit(one)
            small = jax.tree_util.tree_map(lambda x, y: x.at[i].set(y), strip_data(bs), strip_data(fitted))
            return restore_data(small, bs), due.at[i].set(False)

        def fit_due(bs):
            return jax.lax.while_loop(lambda c: jnp.any(c[1]), fit_one, (bs, due))[0]

        bs = jax.lax.cond(jnp.any(due), fit_due, lambda b: b, bs)
        return lanes._replace(blocks={**lanes.blocks, name: bs})

    def cycle(lanes: LaneState, active) -> LaneState:
        for st in stages:
            if st.kind == "lane":
                lanes = jax.vmap(st.fn)(lanes, active)
            else:
                lanes = fit_stage(lanes, st.block, st.phase)
        return lanes

    def reset_all(lanes: LaneState) -> LaneState:
        return jax.vmap(compiled.reset)(lanes)

    def reset_where(lanes: LaneState, which) -> LaneState:
        """Start a new episode in the lanes ``which``, one lane at a time.

        Episodes end in a few lanes per cycle; computing every lane's reset at every cycle (as a
        vmapped reset + select would) costs as much as the cycle itself.
        """
        def reset_one(carry):
            small, which = carry
            i = jnp.argmax(which)
            lane = jax.tree_util.tree_map(lambda x: x[i], small)
            fresh = strip_data(compiled.reset(lane))
            small = jax.tree_util.tree_map(lambda x, y: x.at[i].set(y), small, fresh)
            return small, which.at[i].set(False)

        def reset_due(lanes):
            small = jax.lax.while_loop(lambda c: jnp.any(c[1]), reset_one, (strip_data(lanes), which))[0]
            return restore_data(small, lanes)

        return jax.lax.cond(jnp.any(which), reset_due, lambda l: l, lanes)

    def run(lanes: LaneState, n_episodes):
        n_episodes = jnp.asarray(n_episodes, jnp.int32)
        n = lanes.t.shape[0]
        lanes = jax.vmap(compiled.begin_run)(lanes)
        lanes = reset_all(lanes)
        zf, zi = jnp.zeros((n,), jnp.float32), jnp.zeros((n,), jnp.int32)
        loop = _Loop(lanes, zi, zf, zf, zf, zf + 1.0, zi, zi)

        def cond(c):
            return jnp.any(c.done < n_episodes)

        def body(c):
            active = c.done < n_episodes
            lanes = cycle(c.lanes, active)
            ret = c.ret + jnp.where(active, c.disc * lanes.reward, 0.0)
            disc = jnp.where(active, c.disc * gamma, c.disc)
            length = c.length + active.astype(jnp.int32)
            ended = active & lanes.last
            done = c.done + ended.astype(jnp.int32)
            lanes = reset_where(lanes, ended & (done < n_episodes))
            return _Loop(
                lanes, done,
                c.J_sum + jnp.where(ended, ret, 0.0),
                c.L_sum + jnp.where(ended, length, 0).astype(jnp.float32),
                jnp.where(ended, 0.0, ret), jnp.where(ended, 1.0, disc), jnp.where(ended, 0, length),
                c.steps + active.astype(jnp.int32),
            )

        c = jax.lax.while_loop(cond, body, loop)
        denom = jnp.maximum(c.done, 1).astype(jnp.float32)
        return c.lanes, RunMetrics(c.J_sum / denom, c.L_sum / denom, c.steps, c.done)

    return run


class Runner:
    """Runs ``n_experiments`` independent experiments of a compiled diagram in lock-step.

    ``init()`` creates every experiment's state; ``learn(state, n)`` and ``evaluate(state, n)``
    run ``n`` env episodes per experiment with learning on / off (evaluation still samples the
    stochastic policies, as in the thesis). Both are jitted once and reused.
    """

    def __init__(self, compiled: CompiledDiagram, n_experiments: int, seed: int = 0, first_experiment: int = 0):
        if n_experiments < 1:
            raise ValueError(f"n_experiments must be >= 1, got {n_experiments}")
        if first_experiment < 0:
            raise ValueError(f"first_experiment must be >= 0, got {first_experiment}")
        self.compiled = compiled
        self.n_experiments = n_experiments
        self.seed = seed
        self.first_experiment = first_experiment
        self._init = jax.jit(jax.vmap(compiled.init))
        self._learn = jax.jit(make_run(compiled, learn=True))
        self._evaluate = jax.jit(make_run(compiled, learn=False))
        self.compile_s = 0.0

    def init(self) -> LaneState:
        return self._init(experiment_keys(self.seed, self.first_experiment, self.n_experiments))

    def compile(self, state: LaneState) -> float:
        """Compile ``learn`` and ``evaluate`` ahead of time; returns (and adds up) the seconds spent."""
        t0 = time.perf_counter()
        n = jnp.int32(1)
        self._learn = self._learn.lower(state, n).compile()
        self._evaluate = self._evaluate.lower(state, n).compile()
        dt = time.perf_counter() - t0
        self.compile_s += dt
        return dt

    def learn(self, state: LaneState, n_episodes: int):
        return self._learn(state, jnp.int32(n_episodes))

    def evaluate(self, state: LaneState, n_episodes: int):
        return self._evaluate(state, jnp.int32(n_episodes))
