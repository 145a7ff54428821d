"""Diagram + environment -> pure per-experiment functions over one pytree (spec §4).

:func:`compile_diagram` resolves the static order, propagates shapes with ``jax.eval_shape``
(every block's ``init``, ``reset`` and ``step`` is traced abstractly once, so a wrong wire fails
here with the block's name, never inside XLA), and returns a :class:`CompiledDiagram` whose
functions are straight-line JAX code: the Python loop over blocks runs at trace time only.

One cycle (spec §4.3) is cut into *stages* at every control block's fit: a lane stage is
per-experiment code (the runner vmaps it), a fit stage runs a control block's fit over all
experiments at once, and only when at least one experiment is due (design.md, "The vmap trap").
"""
from __future__ import annotations

from typing import Any, Callable, NamedTuple, Optional

import jax
import jax.numpy as jnp

from hrljax.blocks.base import Context, mask_inactive
from hrljax.blocks.placeholders import LAST_ACTION, PLACEHOLDER_KINDS, REWARD, STATE, placeholder
from hrljax.diagram import Diagram
from hrljax.envs.base import Environment
from hrljax.errors import DiagramError, ShapeError


class LaneState(NamedTuple):
    """Everything one experiment carries from cycle to cycle."""

    blocks: dict  # block name -> block state (placeholders included)
    env: Any  # environment state
    t: jax.Array  # env steps in the current episode
    reward: jax.Array  # env reward of the last cycle
    absorbing: jax.Array
    last: jax.Array
    key: jax.Array


class Stage(NamedTuple):
    kind: str  # "lane" or "fit"
    fn: Optional[Callable] = None  # lane: fn(lane, active) -> lane
    block: Optional[str] = None  # fit: the control block


class CompiledDiagram(NamedTuple):
    diagram: Diagram
    env: Environment
    env_params: Any
    order: tuple
    sink: str
    init: Callable  # init(key) -> LaneState
    begin_run: Callable  # begin_run(lane) -> lane
    reset: Callable  # reset(lane, key) -> lane: env reset + every block's reset (spec §4.2)
    stages: Callable  # stages(learn: bool) -> list[Stage]: one cycle
    fit_blocks: tuple  # names of blocks with a fit phase


def _ctx(diagram: Diagram, name: str, states: dict, lane: LaneState, active, key, learn: bool) -> Context:
    reward_src = diagram.reward_source(name)
    reward = jnp.ravel(states[reward_src].output)[0].astype(jnp.float32) if reward_src else jnp.zeros((), jnp.float32)
    alarm_srcs = diagram.alarms.get(name, [])
    alarm = jnp.ones((), bool)
    if alarm_srcs:
        alarm = jnp.zeros((), bool)
        for src in alarm_srcs:
            alarm = alarm | states[src].alarm.astype(bool)
    return Context(reward=reward, alarm=alarm, absorbing=lane.absorbing, last=lane.last,
                   active=active, key=key, learn=learn)


def _wrap_error(block_name: str, what: str, err: Exception) -> DiagramError:
    msg = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
    return ShapeError(f"block {block_name!r}: its {what} failed with its connected inputs ({msg}); check the shapes "
                      f"and dtypes of the blocks feeding it")


def compile_diagram(diagram: Diagram, env: Environment, env_params: Any = None) -> CompiledDiagram:
    """Check ``diagram`` against ``env`` and build its pure per-experiment functions."""
    if env_params is None:
        env_params = env.default_params
    order = tuple(diagram.order())
    sink = diagram.sink()
    blocks = dict(diagram.blocks)
    obs_spec = jax.eval_shape(lambda k: env.reset(k, env_params)[0], jax.random.PRNGKey(0))
    blocks[STATE] = placeholder(STATE, obs_spec.shape, obs_spec.dtype)
    blocks[REWARD] = placeholder(REWARD, (1,))
    blocks[LAST_ACTION] = placeholder(LAST_ACTION, tuple(env.action_shape))
    index = {name: i for i, name in enumerate(order)}
    fit_blocks = tuple(n for n in order if blocks[n].fit is not None)

    # -- shapes, block by block, in order ---------------------------------------------------
    key0 = jax.random.PRNGKey(0)
    out_specs: dict = {}
    state_specs: dict = {}
    for name in order:
        in_specs = [out_specs[src] for src in diagram.inputs.get(name, [])]
        try:
            spec = jax.eval_shape(blocks[name].init, key0, in_specs)
        except DiagramError:
            raise
        except Exception as err:  # noqa: BLE001 - reported in words, naming the block
            raise _wrap_error(name, "initialisation", err) from None
        state_specs[name] = spec
        out_specs[name] = jax.ShapeDtypeStruct(spec.output.shape, spec.output.dtype)
    action_spec = out_specs[sink]
    if tuple(action_spec.shape) != tuple(env.action_shape):
        raise ShapeError(f"block {sink!r} produces the env action with shape {tuple(action_spec.shape)}, but "
                         f"{env.name} expects {tuple(env.action_shape)}")

    def inputs_of(name, states):
        return [states[src].output for src in diagram.inputs.get(name, [])]

    def init(key):
        states = {}
        for name in order:
            in_specs = [out_specs[src] for src in diagram.inputs.get(name, [])]
            states[name] = blocks[name].init(jax.random.fold_in(key, index[name]), in_specs)
        z = jnp.zeros((), bool)
        env_state = env.reset(key, env_params)[1]
        return LaneState(states, env_state, jnp.zeros((), jnp.int32), jnp.zeros((), jnp.float32), z, z,
                         jax.random.fold_in(key, len(order)))

    def begin_run(lane):
        return lane._replace(blocks={n: blocks[n].begin_run(s) for n, s in lane.blocks.items()})

    def reset(lane, key):
        k_env, k_blocks = jax.random.split(key)
        obs, env_state = env.reset(k_env, env_params)
        states = dict(lane.blocks)
        states[STATE] = states[STATE]._replace(output=obs)
        states[REWARD] = states[REWARD]._replace(output=jnp.zeros_like(states[REWARD].output))
        states[LAST_ACTION] = states[LAST_ACTION]._replace(output=jnp.zeros_like(states[LAST_ACTION].output))
        z = jnp.zeros((), bool)
        lane = lane._replace(env=env_state, t=jnp.zeros((), jnp.int32), reward=jnp.zeros((), jnp.float32),
                             absorbing=z, last=z)
        for name in order[len(PLACEHOLDER_KINDS):]:
            ctx = _ctx(diagram, name, states, lane, jnp.ones((), bool), jax.random.fold_in(k_blocks, index[name]),
                       False)
            try:
                states[name] = blocks[name].reset(states[name], inputs_of(name, states), ctx)
            except DiagramError:
                raise
            except Exception as err:  # noqa: BLE001
                raise _wrap_error(name, "reset", err) from None
        return lane._replace(blocks=states)

    def env_stage(lane, active):
        k_env, k_cycle, k_next = jax.random.split(lane.key, 3)
        states = dict(lane.blocks)
        action = states[sink].output
        obs, env_state, r, absorbing = env.step(k_env, lane.env, action, env_params)
        t = lane.t + 1
        last = (t >= env.horizon) | absorbing
        states[STATE] = states[STATE]._replace(output=jnp.where(active, obs, states[STATE].output))
        states[REWARD] = states[REWARD]._replace(
            output=jnp.where(active, jnp.reshape(r, (1,)).astype(jnp.float32), states[REWARD].output))
        states[LAST_ACTION] = states[LAST_ACTION]._replace(
            output=jnp.where(active, action, states[LAST_ACTION].output))
        new = LaneState(states, env_state, t, jnp.asarray(r, jnp.float32), absorbing, last, k_next)
        kept = lane._replace(blocks=states)
        masked = jax.tree_util.tree_map(lambda n, o: jnp.where(active, n, o),
                                        new._replace(blocks={}), kept._replace(blocks={}))
        # the cycle key is folded per block below; keep it alongside the new lane key
        return masked._replace(blocks=states), k_cycle

    def block_ops(name, phase, learn):
        block = blocks[name]
        fn = block.act if phase == "act" else block.step

        def op(lane, active, k_cycle):
            states = dict(lane.blocks)
            ctx = _ctx(diagram, name, states, lane, active, jax.random.fold_in(k_cycle, index[name]), learn)
            try:
                new = fn(states[name], inputs_of(name, states), ctx)
            except DiagramError:
                raise
            except Exception as err:  # noqa: BLE001 - reported in words, naming the block
                raise _wrap_error(name, phase, err) from None
            states[name] = mask_inactive(active, new, states[name])
            return lane._replace(blocks=states)

        return op

    def stages(learn: bool) -> list:
        """One cycle as a list of stages; ``learn`` is static (evaluation runs have no fit)."""
        segments: list = [[]]
        out: list = []
        for name in order[len(PLACEHOLDER_KINDS):]:
            block = blocks[name]
            segments[-1].append(block_ops(name, "step", learn))
            if block.fit is not None:
                if learn:
                    segments.append([])
                    out.append(name)
                segments[-1].append(block_ops(name, "act", learn))

        def make_lane_stage(ops, first):
            def stage(lane_and_key, active):
                lane, k_cycle = lane_and_key
                if first:
                    lane, k_cycle = env_stage(lane, active)
                for op in ops:
                    lane = op(lane, active, k_cycle)
                return lane, k_cycle
            return stage

        result = [Stage("lane", make_lane_stage(segments[0], True))]
        for fit_name, seg in zip(out, segments[1:]):
            result.append(Stage("fit", block=fit_name))
            result.append(Stage("lane", make_lane_stage(seg, False)))
        return result

    compiled = CompiledDiagram(diagram, env, env_params, order, sink, init, begin_run, reset, stages, fit_blocks)
    _check_abstractly(compiled)
    return compiled


def _check_abstractly(compiled: CompiledDiagram) -> None:
    """Trace reset and one cycle of each kind abstractly so that every error surfaces here."""
    key = jax.random.PRNGKey(0)
    try:
        lane = jax.eval_shape(compiled.init, key)
    except DiagramError:
        raise
    except Exception as err:  # noqa: BLE001
        raise DiagramError(f"diagram initialisation failed: {err}") from None

    def run_reset(l):
        return compiled.reset(compiled.begin_run(l), key)

    try:
        lane = jax.eval_shape(run_reset, lane)
    except DiagramError:
        raise
    except Exception as err:  # noqa: BLE001
        raise DiagramError(f"diagram reset failed: {err}") from None
    for learn in (False, True):
        def cycle(l, learn=learn):
            carry = (l, key)
            for st in compiled.stages(learn):
                if st.kind == "lane":
                    carry = st.fn(carry, jnp.ones((), bool))
                else:
                    block = compiled.diagram.all_blocks()[st.block]
                    bs = carry[0].blocks[st.block]
                    fitted = block.fit(bs)
                    carry = (carry[0]._replace(blocks={**carry[0].blocks, st.block: fitted}), carry[1])
            return carry[0]
        try:
            jax.eval_shape(cycle, lane)
        except DiagramError:
            raise
        except Exception as err:  # noqa: BLE001
            raise DiagramError(f"diagram cycle (learn={learn}) failed: {err}") from None
