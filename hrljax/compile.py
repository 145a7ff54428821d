"""Diagram + environment -> pure per-experiment functions over one pytree (docs/semantics.md#the-cycle).

:func:`compile_diagram` resolves the static order, propagates shapes with ``jax.eval_shape``
(every block's ``init``, ``reset`` and ``step`` is traced abstractly once, so a wrong wire fails
here with the block's name, never inside XLA), and returns a :class:`CompiledDiagram` whose
functions are straight-line JAX code: the Python loop over blocks runs at trace time only.

Blocks inside a selector live in their selector's state (``states[selector].inner[name]``, see
:func:`lookup`): the compiler reads their outputs and alarms from there for any block connected
to them, and hands the selector, in ``ctx.inner``, the rewards and alarms its inner blocks
receive from outside it (:class:`~hrljax.blocks.base.InnerContext`).

One cycle (docs/semantics.md#the-cycle) is cut into *stages* at every control block's fit: a lane stage is
per-experiment code (the runner vmaps it), a fit stage runs a control block's fit over all
experiments at once, and only when at least one experiment is due (README, "How it runs fast": the vmap trap).
"""
from __future__ import annotations

from functools import partial
from typing import Any, Callable, NamedTuple, Optional

import jax
import jax.numpy as jnp

from hrljax.blocks.base import Context, FitPhase, InnerContext, SparsePhase, block_phases, mask_inactive
from hrljax.blocks.placeholders import LAST_ACTION, PLACEHOLDER_KINDS, REWARD, STATE, placeholder
from hrljax.blocks.selector import is_index_spec
from hrljax.diagram import Diagram
from hrljax.envs.base import Environment
from hrljax.envs.contract import check_action, check_env
from hrljax import keys
from hrljax.errors import ActionShapeError, DiagramError, SelectorError, ShapeError
from hrljax.precision import FLOAT32, Precision, PrecisionLike, cast_floats, get_precision, index_dtype, real_dtype, use, within


class LaneState(NamedTuple):
    """Everything one experiment carries from cycle to cycle."""

    blocks: dict  # block name -> block state (placeholders included)
    env: Any  # environment state
    t: jax.Array  # env steps in the current episode
    reward: jax.Array  # env reward of the last cycle
    absorbing: jax.Array
    last: jax.Array
    key: jax.Array  # the experiment's PRNG key
    keys: jax.Array  # [2]: this cycle's key, split off ``key``; slot ``j``'s key is ``fold_in(keys, j)``
    learning: jax.Array = False  # bool: this lane is in a learning run (read by ``stages(None)``)


class Stage(NamedTuple):
    kind: str  # "lane", "fit" or "sparse"
    fn: Optional[Callable] = None  # lane: fn(lane, active) -> lane (batched by the runner); sparse: one lane
    block: Optional[str] = None  # fit / sparse: the block whose phase this is
    phase: Optional[object] = None  # fit: FitPhase; sparse: SparsePhase


class CompiledDiagram(NamedTuple):
    diagram: Diagram
    env: Environment
    env_params: Any
    order: tuple
    sink: str
    init: Callable  # init(key) -> LaneState
    begin_run: Callable  # begin_run(lane) -> lane
    reset: Callable  # reset(lane) -> lane: env reset + every block's reset (docs/semantics.md#episode-reset)
    stages: Callable  # stages(learn: bool, prune=True) -> list[Stage]: one cycle
    precision: Precision = FLOAT32  # the dtypes every function above traces with (hrljax.precision)
    deterministic_evaluation: bool = False  # evaluation acts with the policies' means


def lookup(diagram: Diagram, states: dict, name: str):
    """The state of block ``name`` in ``states`` (:meth:`~hrljax.diagram.Diagram.state_of`)."""
    return diagram.state_of(states, name)


def reward_and_alarm(diagram: Diagram, name: str, states: dict, skip=frozenset()):
    """``(reward, alarm)`` block ``name`` reads from its sources in ``states`` (the first element
    of its reward source's output, 0 without one; the OR of its alarm sources' alarms), ignoring
    sources in ``skip``."""
    reward_src = diagram.reward_source(name)
    if reward_src and reward_src not in skip:
        reward = jnp.ravel(lookup(diagram, states, reward_src).output)[0].astype(real_dtype())
    else:
        reward = jnp.zeros((), real_dtype())
    alarm_srcs = diagram.alarms.get(name, [])
    alarm = jnp.zeros((), bool)
    for src in alarm_srcs:
        if src not in skip:
            alarm = alarm | lookup(diagram, states, src).alarm.astype(bool)
    return reward, alarm


def _ctx(diagram: Diagram, name: str, states: dict, lane: LaneState, active, key, learn: bool,
         deterministic=False) -> Context:
    reward, alarm = reward_and_alarm(diagram, name, states)
    if not diagram.alarms.get(name, []):
        alarm = jnp.ones((), bool)
    block = diagram.blocks[name]
    inner = None
    if block.inner:
        members = frozenset(b.name for b in block.inner)
        inner = {}
        for b in block.inner:
            r, a = reward_and_alarm(diagram, b.name, states, skip=members)
            src = diagram.reward_source(b.name)
            alarm_srcs = diagram.alarms.get(b.name, [])
            inner[b.name] = InnerContext(
                reward=r, alarm=a, reward_from=src if src in members else None,
                alarm_from=tuple(x for x in alarm_srcs if x in members), has_alarm=bool(alarm_srcs))
    return Context(reward=reward, alarm=alarm, absorbing=lane.absorbing, last=lane.last,
                   active=active, key=key, learn=learn, inner=inner, deterministic=deterministic)


def evaluation_blocks(diagram: Diagram) -> frozenset:
    """The top-level blocks an evaluation cycle computes: those the env action (the sink) or an
    alarm depends on.

    Walking back from the sink along input and alarm connections only. Reward connections go
    into learning blocks alone (:meth:`Diagram.check`), and outside learning a control block's
    reward only feeds the discounted return of its dataset, which nothing reads (the return is
    zeroed at the next run's start). A block reached only through rewards (the thesis's ``f2``
    and reward accumulator ``acc``) is skipped in evaluation cycles; its state stays as the
    episode reset left it, and the next run starts with a reset.
    """
    live, todo = set(), [diagram.sink()]
    while todo:
        owner = diagram.owner(todo.pop())
        if owner in live or owner not in diagram.blocks:
            continue
        live.add(owner)
        for name in [owner] + [b.name for b in diagram.blocks[owner].inner]:
            todo += diagram.inputs.get(name, []) + diagram.alarms.get(name, [])
    return frozenset(live)


def _wrap_error(block_name: str, what: str, err: Exception) -> DiagramError:
    msg = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
    return ShapeError(f"block {block_name!r}: its {what} failed with its connected inputs ({msg}); check the shapes "
                      f"and dtypes of the blocks feeding it")


def compile_diagram(diagram: Diagram, env: Environment, env_params: Any = None,
                    prune_evaluation: bool = True, precision: PrecisionLike = None,
                    deterministic_evaluation: bool = False) -> CompiledDiagram:
    """Check ``diagram`` against ``env`` and build its pure per-experiment functions.

    ``prune_evaluation``: evaluation cycles (``stages(False)``) skip the blocks outside
    :func:`evaluation_blocks` (same actions, alarms and metrics; less work).

    ``precision``: ``"float32"`` (default), ``"float64"``, ``"mixed"`` or a
    :class:`~hrljax.precision.Precision`: the dtypes of the env state, block outputs, learner
    states, datasets and metrics. Every function of the result traces with them, in any thread.
    A 64-bit policy needs ``jax.config.update("jax_enable_x64", True)`` first
    (:class:`~hrljax.errors.PrecisionError` otherwise).

    ``deterministic_evaluation``: in evaluation (runs, or lanes, that do not learn) every control
    block acts with its policy at its mean (``Learner.act_mean``: the mean action, the mean theta
    of a parameter distribution, the greedy action) instead of sampling; learning is unchanged.
    A learner without ``act_mean`` is then refused, naming its block.
    """
    p = get_precision(precision)
    with use(p):
        return _compile(diagram, env, env_params, prune_evaluation, p, bool(deterministic_evaluation))


def _wrap_stage(p: Precision, st: Stage) -> Stage:
    """``st`` whose functions trace inside ``use(p)``."""
    phase = st.phase
    if isinstance(phase, FitPhase):
        phase = phase._replace(due=within(p, phase.due), fit=within(p, phase.fit))
    elif isinstance(phase, SparsePhase):
        phase = SparsePhase(within(p, phase.which), within(p, phase.fn))
    return st._replace(fn=None if st.fn is None else within(p, st.fn), phase=phase)


class _Program(NamedTuple):
    """The static facts one compiled diagram's functions read (built once by :func:`_compile`)."""

    diagram: Diagram
    env: Environment
    env_params: Any
    blocks: dict  # block name -> Block, the placeholders included
    order: tuple
    sink: str
    out_specs: dict  # block name -> ShapeDtypeStruct of its output (inner blocks included)
    index: dict  # block name -> its position in ``order`` (its init key)
    evaluated: frozenset  # the blocks an evaluation cycle computes
    key_slot: dict  # block name -> first of its key slots (env and reset keys come first)
    n_slots: int
    no_key: jax.Array  # the keys of a block that draws none, [0, 2]
    deterministic_evaluation: bool = False  # evaluation acts with the policies' means


ENV_SLOT, RESET_SLOT = 0, 1  # the cycle's key slots of the env step and the env reset


def _compile(diagram: Diagram, env: Environment, env_params: Any, prune_evaluation: bool,
             p: Precision, deterministic_evaluation: bool = False) -> CompiledDiagram:
    if env_params is None:
        env_params = env.default_params
    env_params = cast_floats(env_params, p.real)
    check_env(env, env_params)  # the env keeps its declaration (hrljax.envs.contract), or EnvContractError
    order = tuple(diagram.order())
    sink = diagram.sink()
    blocks = _with_placeholders(diagram, env, env_params)
    index = {name: i for i, name in enumerate(order)}
    evaluated = evaluation_blocks(diagram) if prune_evaluation else frozenset(order)
    out_specs = _output_specs(diagram, blocks, order)
    _check_rewards_and_action(diagram, env, sink, out_specs)
    key_slot = {}  # block name -> first of its key slots (env and reset keys come first)
    n_slots = 2
    for name in order:
        key_slot[name] = n_slots
        n_slots += blocks[name].n_keys
    prog = _Program(diagram, env, env_params, blocks, order, sink, out_specs,
                    index, evaluated, key_slot, n_slots, no_key=jnp.zeros((0, 2), jnp.uint32),
                    deterministic_evaluation=deterministic_evaluation)
    stages_in_precision = partial(_stages_in_precision, p, prog)
    stages_in_precision.__doc__ = _stages.__doc__
    compiled = CompiledDiagram(diagram, env, env_params, order, sink, within(p, partial(_init, prog)),
                               within(p, partial(_begin_run, prog)), within(p, partial(_reset, prog)),
                               stages_in_precision, p, deterministic_evaluation)
    _check_abstractly(compiled)
    return compiled


def _with_placeholders(diagram: Diagram, env: Environment, env_params: Any) -> dict:
    """The diagram's blocks plus the placeholders of the env's observation, reward and last action."""
    blocks = dict(diagram.blocks)
    obs_spec = jax.eval_shape(lambda k: env.reset(k, env_params)[0], jax.random.PRNGKey(0))
    blocks[STATE] = placeholder(STATE, obs_spec.shape, obs_spec.dtype)
    blocks[REWARD] = placeholder(REWARD, (1,))
    blocks[LAST_ACTION] = placeholder(LAST_ACTION, tuple(env.action_shape), env.action_dtype)
    return blocks


def _output_specs(diagram: Diagram, blocks: dict, order: tuple) -> dict:
    """Shapes, block by block, in order: every block's ``init`` traced abstractly on its inputs' specs."""
    key0 = jax.random.PRNGKey(0)
    out_specs: dict = {}
    for name in order:
        srcs = diagram.inputs.get(name, [])
        in_specs = [out_specs[src] for src in srcs]
        if blocks[name].lists and in_specs and not is_index_spec(in_specs[0]):
            spec0 = in_specs[0]
            raise SelectorError(
                f"selector {name!r}: its first input {srcs[0]!r} (the list index) has shape {tuple(spec0.shape)} and "
                f"dtype {jnp.dtype(spec0.dtype).name}; it must be one integer or bool — connect an index first (a "
                f"discretization_block, a constant_block(k), or a function block returning an integer array)")
        try:
            spec = jax.eval_shape(blocks[name].init, key0, in_specs)
        except DiagramError:
            raise
        except Exception as err:  # noqa: BLE001 - reported in words, naming the block
            raise _wrap_error(name, "initialisation", err) from None
        out_specs[name] = jax.ShapeDtypeStruct(spec.output.shape, spec.output.dtype)
        for inner in blocks[name].inner:
            ispec = spec.inner[inner.name]
            out_specs[inner.name] = jax.ShapeDtypeStruct(ispec.output.shape, ispec.output.dtype)
    return out_specs


def _check_rewards_and_action(diagram: Diagram, env: Environment, sink: str, out_specs: dict) -> None:
    """Every reward source has an element to read; the sink's output has the env's action shape."""
    for dst in diagram.all_blocks():
        src = diagram.reward_source(dst)
        if src is not None and out_specs[src].size == 0:
            raise ShapeError(f"reward connection {src!r} -> {dst!r}: {src!r} outputs an empty array "
                             f"{tuple(out_specs[src].shape)}, but a reward is the first element of its source's "
                             f"output; connect a block with at least one output element")
    action_spec = out_specs[sink]
    if tuple(action_spec.shape) != tuple(env.action_shape):
        raise ActionShapeError(f"block {sink!r} produces the env action with shape {tuple(action_spec.shape)}, but "
                               f"{env.name} expects {tuple(env.action_shape)}; make {sink!r} output "
                               f"{tuple(env.action_shape)} (or connect the right block last)")
    check_action(env, sink, action_spec)  # and with env.action_dtype


def _slot_key(cycle_key, slot):
    return keys.fold_in(cycle_key, slot)


def _cycle_keys(prog: _Program, cycle_key, name, first_slot=0):
    """Block ``name``'s keys ``[n_keys, 2]`` derived from ``cycle_key`` where used: a block (or a
    cycle) that draws nothing costs no hashing, as XLA drops the unused ``fold_in``s. Reset
    keys use the slots after the cycle's (``first_slot = n_slots``): one ``fold_in`` from the
    cycle key each, never a chain, which XLA would recompute in every consumer."""
    n = prog.blocks[name].n_keys
    if not n:
        return prog.no_key
    return jnp.stack([_slot_key(cycle_key, first_slot + prog.key_slot[name] + j) for j in range(n)])


def _next_keys(lane):
    """Split this lane's key into the next cycle's key, once per cycle (``jax.random.split``'s
    bits, computed by :mod:`hrljax.keys`)."""
    new = keys.split(lane.key)
    return lane._replace(key=new[0], keys=new[1])


def _inputs_of(prog: _Program, name, states):
    return [lookup(prog.diagram, states, src).output for src in prog.diagram.inputs.get(name, [])]


def _init(prog: _Program, key):
    """A fresh lane: every block's ``init`` (key ``fold_in(key, position)``), the env's first state."""
    states = {}
    for name in prog.order:
        in_specs = [prog.out_specs[src] for src in prog.diagram.inputs.get(name, [])]
        states[name] = prog.blocks[name].init(jax.random.fold_in(key, prog.index[name]), in_specs)
    z = jnp.zeros((), bool)
    env_state = prog.env.reset(key, prog.env_params)[1]
    lane = LaneState(states, env_state, jnp.zeros((), index_dtype()), jnp.zeros((), real_dtype()), z, z,
                     jax.random.fold_in(key, len(prog.order)), jnp.zeros((2,), jnp.uint32), z)
    return _next_keys(lane)


def _begin_run(prog: _Program, lane):
    return lane._replace(blocks={n: prog.blocks[n].begin_run(s) for n, s in lane.blocks.items()})


def _reset(prog: _Program, lane):
    """Env reset, then every block's reset in order, with this cycle's reset keys."""
    diagram, blocks = prog.diagram, prog.blocks
    obs, env_state = prog.env.reset(_slot_key(lane.keys, RESET_SLOT), prog.env_params)
    states = dict(lane.blocks)
    states[STATE] = states[STATE]._replace(output=obs)
    states[REWARD] = states[REWARD]._replace(output=jnp.zeros_like(states[REWARD].output))
    states[LAST_ACTION] = states[LAST_ACTION]._replace(output=jnp.zeros_like(states[LAST_ACTION].output))
    z = jnp.zeros((), bool)
    lane = lane._replace(env=env_state, t=jnp.zeros_like(lane.t), reward=jnp.zeros_like(lane.reward),
                         absorbing=z, last=z)
    for name in prog.order[len(PLACEHOLDER_KINDS):]:
        ctx = _ctx(diagram, name, states, lane, jnp.ones((), bool), _cycle_keys(prog, lane.keys, name, prog.n_slots),
                   False, _deterministic(prog, lane.learning))
        try:
            states[name] = blocks[name].reset(states[name], _inputs_of(prog, name, states), ctx)
        except DiagramError:
            raise
        except Exception as err:  # noqa: BLE001
            raise _wrap_error(name, "reset", err) from None
    return lane._replace(blocks=states)


def _env_stage(prog: _Program, lane, active):
    """The env step on the sink's output; the placeholders take the new observation, reward, action."""
    env = prog.env
    states = dict(lane.blocks)
    action = states[prog.sink].output
    obs, env_state, r, absorbing = env.step(_slot_key(lane.keys, ENV_SLOT), lane.env, action, prog.env_params)
    t = lane.t + 1
    last = (t >= env.horizon) | absorbing
    states[STATE] = states[STATE]._replace(output=jnp.where(active, obs, states[STATE].output))
    states[REWARD] = states[REWARD]._replace(
        output=jnp.where(active, jnp.reshape(r, (1,)).astype(states[REWARD].output.dtype), states[REWARD].output))
    states[LAST_ACTION] = states[LAST_ACTION]._replace(
        output=jnp.where(active, action, states[LAST_ACTION].output))
    new = lane._replace(env=env_state, t=t, reward=jnp.asarray(r, lane.reward.dtype), absorbing=absorbing, last=last)
    masked = jax.tree_util.tree_map(lambda n, o: jnp.where(active, n, o),
                                    new._replace(blocks={}), lane._replace(blocks={}))
    return masked._replace(blocks=states)


def _end_of_cycle(lane, active):
    fresh = _next_keys(lane)
    return lane._replace(key=jnp.where(active, fresh.key, lane.key), keys=jnp.where(active, fresh.keys, lane.keys))


def _deterministic(prog: _Program, learning):
    """Whether blocks act with their policies' means: in evaluation (not ``learning``), when the
    diagram was compiled with ``deterministic_evaluation``; a static ``False`` otherwise."""
    if not prog.deterministic_evaluation:
        return False
    return (not learning) if isinstance(learning, bool) else ~jnp.asarray(learning, bool)


def _block_op(prog: _Program, name, fn, learn, lane, active):
    """One phase ``fn`` of block ``name`` on one lane, masked where not ``active``."""
    states = dict(lane.blocks)
    learning = lane.learning if learn is None else learn
    ctx = _ctx(prog.diagram, name, states, lane, active, _cycle_keys(prog, lane.keys, name), learning,
               _deterministic(prog, learning))
    try:
        new = fn(states[name], _inputs_of(prog, name, states), ctx)
    except DiagramError:
        raise
    except Exception as err:  # noqa: BLE001 - reported in words, naming the block
        raise _wrap_error(name, "cycle", err) from None
    states[name] = mask_inactive(active, new, states[name])
    return lane._replace(blocks=states)


def _lane_stage(prog: _Program, ops, first, final, lane, active):
    """A run of block phases on one lane; the first stage of a cycle starts with the env step, the
    last one ends with the next cycle's keys."""
    if first:
        lane = _env_stage(prog, lane, active)
    for op in ops:
        lane = op(lane, active)
    if final:
        lane = _end_of_cycle(lane, active)
    return lane


def _stages(prog: _Program, learn: Optional[bool], prune: bool = True) -> list:
    """One cycle as a list of stages.

    ``learn`` True / False: a learning / evaluation run for every lane (an evaluation cycle
    has no fit stage, and skips the blocks outside :func:`evaluation_blocks` unless ``prune`` is
    False or the diagram was compiled with ``prune_evaluation=False``); ``None``: each
    lane's ``LaneState.learning`` says (traced, for per-lane schedules; a lane that is not
    learning records nothing and is never due to fit). Lane
    stages are per-experiment code; fit and sparse stages run only in the experiments that
    need them (see :mod:`hrljax.run`).
    """
    segments: list = [[]]
    cuts: list = []
    for name in prog.order[len(PLACEHOLDER_KINDS):]:
        if learn is False and prune and name not in prog.evaluated:
            continue
        for phase in block_phases(prog.blocks[name]):
            if isinstance(phase, FitPhase):
                if learn is not False:
                    cuts.append(Stage("fit", block=name, phase=phase))
                    segments.append([])
            elif isinstance(phase, SparsePhase):
                cuts.append(Stage("sparse", fn=partial(_block_op, prog, name, phase.fn, learn), block=name,
                                  phase=phase))
                segments.append([])
            else:
                segments[-1].append(partial(_block_op, prog, name, phase, learn))
    n = len(segments)
    result = [Stage("lane", partial(_lane_stage, prog, segments[0], True, n == 1))]
    for j, (cut, seg) in enumerate(zip(cuts, segments[1:])):
        result.append(cut)
        result.append(Stage("lane", partial(_lane_stage, prog, seg, False, j == n - 2)))
    return result


def _stages_in_precision(p: Precision, prog: _Program, learn: Optional[bool], prune: bool = True) -> list:
    return [_wrap_stage(p, st) for st in _stages(prog, learn, prune)]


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
        return compiled.reset(compiled.begin_run(l))

    try:
        lane = jax.eval_shape(run_reset, lane)
    except DiagramError:
        raise
    except Exception as err:  # noqa: BLE001
        raise DiagramError(f"diagram reset failed: {err}") from None
    for learn in (False, True, None):
        def cycle(l, learn=learn):
            for st in compiled.stages(learn):
                if st.kind == "lane":
                    l = st.fn(l, jnp.ones((), bool))
                elif st.kind == "sparse":
                    l = st.fn(l, jnp.ones((), bool))
                else:
                    l = l._replace(blocks={**l.blocks, st.block: st.phase.fit(l.blocks[st.block])})
            return l
        try:
            jax.eval_shape(cycle, lane)
        except DiagramError:
            raise
        except Exception as err:  # noqa: BLE001
            raise DiagramError(f"diagram cycle (learn={learn}) failed: {err}") from None
