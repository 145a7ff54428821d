"""The control block: a learner inside the diagram (docs/semantics.md#control-blocks).

Per own episode the block records transitions ``(s, a, r, s', absorbing, last)`` of its own
state ``s`` (its concatenated inputs), fits its learner every ``n_episodes_per_fit`` own episodes
or every ``n_steps_per_fit`` transitions (equality tests), and raises its alarm on the cycle its
own episode ends. One call, when accepted (any alarm, or env last):

1. ``s = concat(inputs)``; ``ep_step += 1``.
2. If the previous own episode ended (``need_reset``): if not env-last, start a new own episode
   (``episode_start``, draw ``a``, no sample recorded); at env-last do nothing.
3. Otherwise: ``local_last = termination(s) or ep_step >= horizon``; append
   ``(s_pending, a_pending, r, s, absorbing or term, last or local_last)``; count an episode if
   ``local_last or last``; **fit if due**; unless env-last draw the next action — even when
   ``local_last`` (the *orphan* action, executed next cycle but never recorded); ``alarm =
   local_last``.

The fit is a separate phase (``due`` / ``fit`` / ``act``) so that the compiler can pay it only
when an experiment is due, batched over experiments, still before the next action is drawn.
"""
from __future__ import annotations

import math
from functools import partial
from typing import Callable, NamedTuple, Optional

import jax
import jax.numpy as jnp
from jax.flatten_util import ravel_pytree

from hrljax.blocks.base import Block, Buffers, FitPhase, SparsePhase, flat_inputs, input_size
from hrljax.errors import ControlBlockError
from hrljax.learners.base import Dataset, EpisodeTable, Learner, learned_params, pack_step, unpack_steps
from hrljax.precision import compute_dtype, index_dtype, real_dtype
from hrljax.rows import set_row, whole


class ControlCore(NamedTuple):
    learner: object
    s_pending: jax.Array
    a_pending: jax.Array
    ep_step: jax.Array
    ep_count: jax.Array
    n_rows: jax.Array
    need_reset: jax.Array
    ep_return: jax.Array
    ep_discount: jax.Array
    recorded: jax.Array  # this cycle recorded a transition (phase flag for act)
    restart: jax.Array  # this cycle starts a new own episode (phase flag for act)
    due: jax.Array
    n_fits: jax.Array


BATCHED_FIT_MAX_STEPS = 8  # fits on at most this many steps are cheap and frequent: fit all lanes at once


class ControlState(NamedTuple):
    output: jax.Array
    alarm: jax.Array
    core: ControlCore
    data: Buffers  # (step rows [C, W] real, episode rows [E, 1 + info] compute), packed: see learners.base.pack_step


# ControlBlockError lives in hrljax.errors (a DiagramError, hence a ValueError); re-exported here.


def _check_settings(name, horizon, n_episodes_per_fit, n_steps_per_fit, learner):
    if (n_episodes_per_fit is None) == (n_steps_per_fit is None):
        raise ControlBlockError(
            f"control block {name!r}: give exactly one of n_episodes_per_fit / n_steps_per_fit "
            f"(got n_episodes_per_fit={n_episodes_per_fit}, n_steps_per_fit={n_steps_per_fit})")
    for label, value in (("n_episodes_per_fit", n_episodes_per_fit), ("n_steps_per_fit", n_steps_per_fit),
                         ("horizon", horizon)):
        if value is not None and (not isinstance(value, int) or isinstance(value, bool) or value <= 0):
            raise ControlBlockError(f"control block {name!r}: {label} must be a positive integer, got {value!r}")
    if not isinstance(learner, Learner):
        raise ControlBlockError(f"control block {name!r}: learner must be an hrljax Learner, got {type(learner).__name__}")


class ControlSettings(NamedTuple):
    """The static settings of one control block, fixed when the block is built; its functions
    receive them as their first argument (bound with :func:`functools.partial`)."""

    learner: Learner
    horizon: int
    n_episodes_per_fit: Optional[int]
    n_steps_per_fit: Optional[int]
    termination: Optional[Callable[[jax.Array], jax.Array]]
    step_capacity: int  # step rows of the dataset (0 if the learner does not read steps)
    episode_capacity: int  # episode rows of the dataset

    @property
    def by_steps(self) -> bool:
        """Whether the block fits every ``n_steps_per_fit`` transitions (else every ``n_episodes_per_fit``)."""
        return self.n_steps_per_fit is not None


def control_block(
    name: str,
    learner: Learner,
    horizon: int,
    n_episodes_per_fit: Optional[int] = None,
    n_steps_per_fit: Optional[int] = None,
    termination: Optional[Callable[[jax.Array], jax.Array]] = None,
) -> Block:
    """A control block running ``learner`` with its own ``horizon`` and termination condition.

    Its dataset is a fixed-capacity buffer: ``n_steps_per_fit`` rows, or
    ``n_episodes_per_fit * horizon`` rows (none at all if the learner does not read steps), plus
    one row per own episode (discounted return with the learner's gamma and
    ``learner.episode_info``). Step rows are stored in the precision policy's real dtype, the
    episode rows (returns and episode infos) and the running return in its compute dtype.

    Timing: the fit (when due, in learning runs only) comes after the transition is recorded and
    before the next action is drawn. The action drawn with an own episode's last transition (the
    *orphan* action) is executed in the next cycle but never recorded; that next cycle is the
    *restart* cycle, which records nothing and starts the next own episode. So a control block
    woken every cycle (no alarm connections) with no termination has an **outer period of
    ``horizon + 1`` cycles** per own episode: ``horizon`` recording cycles plus the restart
    cycle, and its alarm is high in every ``(horizon + 1)``-th cycle. See
    docs/semantics.md#control-blocks and docs/semantics.md#outer-period.
    """
    _check_settings(name, horizon, n_episodes_per_fit, n_steps_per_fit, learner)
    by_steps = n_steps_per_fit is not None
    step_capacity = (n_steps_per_fit if by_steps else n_episodes_per_fit * horizon) if learner.needs_steps else 0
    episode_capacity = n_steps_per_fit if by_steps else n_episodes_per_fit
    cfg = ControlSettings(learner, horizon, n_episodes_per_fit, n_steps_per_fit, termination, step_capacity,
                          episode_capacity)
    step, fit, act = partial(_step, cfg), partial(_fit, cfg), partial(_act, cfg)
    return Block(
        name=name,
        kind="control",
        init=partial(_init, cfg),
        begin_run=_begin_run,
        reset=partial(_reset, cfg),
        step=step,
        learns=True,
        due=_due,
        fit=fit,
        act=act,
        phases=(step, FitPhase(_due, fit, by_steps and n_steps_per_fit <= BATCHED_FIT_MAX_STEPS, views=True),
                SparsePhase(_restarts, partial(_restart, cfg)), SparsePhase(_recorded, act)),
        n_keys=2,  # one for the action, one for the episode start
        dataset=partial(_dataset, cfg),
        learned=partial(_learned, cfg),
        params=(f"{learner.name}, H={horizon}, "
                + (f"fit/{n_steps_per_fit} steps" if by_steps else f"fit/{n_episodes_per_fit} eps")),
    )


def _init(cfg: ControlSettings, key, input_specs):
    """The block's state for inputs of ``input_specs``: ``learner.init(key)`` and an empty dataset."""
    learner = cfg.learner
    ds = input_size(input_specs)
    lstate = learner.init(key)
    a_spec = jax.eval_shape(learner.act, lstate, jax.ShapeDtypeStruct((ds,), real_dtype()), key)
    info_spec = jax.eval_shape(learner.episode_info, lstate)
    a0 = jnp.zeros(a_spec.shape, a_spec.dtype)
    z = jnp.zeros((ds,), real_dtype())
    width = pack_step(z, a0, 0.0, z, False, False).shape[0]
    n_info = sum(math.prod(x.shape) for x in jax.tree_util.tree_leaves(info_spec))
    steps = jnp.zeros((cfg.step_capacity, width), real_dtype())
    episodes = jnp.zeros((cfg.episode_capacity, 1 + n_info), compute_dtype())
    i0, f0, b0 = jnp.zeros((), index_dtype()), jnp.zeros((), compute_dtype()), jnp.zeros((), bool)
    core = ControlCore(lstate, z, a0, i0, i0, i0, b0, f0, f0 + 1.0, b0, b0, b0, i0)
    return ControlState(a0, b0, core, Buffers((steps, episodes)))


def _begin_run(state):
    """Counters, running return and flags back to a run's start (the learner state is kept)."""
    c = state.core
    i0, b0 = jnp.zeros_like(c.ep_step), jnp.zeros((), bool)
    core = c._replace(ep_step=i0, ep_count=i0, n_rows=i0, need_reset=b0, due=b0, recorded=b0, restart=b0,
                      ep_return=jnp.zeros_like(c.ep_return), ep_discount=jnp.ones_like(c.ep_discount))
    return state._replace(output=jnp.zeros_like(state.output), alarm=b0, core=core)


def _draw(learner: Learner, lstate, s, key, deterministic, dtype):
    """The learner's action in ``s``: drawn, or the policy's mean where ``deterministic`` holds
    (a static ``False`` compiles the draw alone)."""
    a = learner.act(lstate, s, key).astype(dtype)
    if deterministic is False:
        return a
    if learner.act_mean is None:
        raise ControlBlockError(f"learner {learner.name!r} has no mean action (Learner.act_mean), so it cannot be "
                                "evaluated deterministically; compile without deterministic_evaluation")
    return jnp.where(deterministic, learner.act_mean(lstate, s).astype(dtype), a)


def _start_episode(learner: Learner, core, s, keys, deterministic=False):
    """A new own episode from state ``s``: ``episode_start``, then its first action ``a``."""
    lstate = learner.episode_start(core.learner, keys[1])
    a = _draw(learner, lstate, s, keys[0], deterministic, core.a_pending.dtype)
    return core._replace(learner=lstate, s_pending=s, a_pending=a, ep_step=jnp.zeros_like(core.ep_step),
                         need_reset=jnp.zeros((), bool), ep_return=jnp.zeros_like(core.ep_return),
                         ep_discount=jnp.ones_like(core.ep_discount)), a


def _reset(cfg: ControlSettings, state, inputs, ctx):
    """Env episode start: a new own episode; its first action is the output, the alarm is low."""
    core, a = _start_episode(cfg.learner, state.core, flat_inputs(inputs), ctx.key, ctx.deterministic)
    core = core._replace(recorded=jnp.zeros((), bool), restart=jnp.zeros((), bool), due=jnp.zeros((), bool))
    return state._replace(output=a, alarm=jnp.zeros((), bool), core=core)


def _step(cfg: ControlSettings, state, inputs, ctx):
    """Record phase: everything up to (not including) the fit."""
    c = state.core
    accept = ctx.accept
    s = flat_inputs(inputs)
    ep_step = c.ep_step + 1
    recorded = accept & ~c.need_reset
    restart = accept & c.need_reset & ~ctx.last
    term = cfg.termination(s).astype(bool) if cfg.termination is not None else jnp.zeros((), bool)
    local_last = term | (ep_step >= cfg.horizon)
    ep_end = local_last | ctx.last
    ret = c.ep_return + c.ep_discount * ctx.reward
    n_rows, ep_count = c.n_rows, c.ep_count
    steps, episodes = state.data
    learning = ctx.learn is not False  # True, or a traced per-lane flag (per-lane schedules)
    keep = recorded & ctx.learn if learning else None  # rows are kept only while learning
    if learning:  # data is only ever read by a fit, and evaluation runs never fit
        if cfg.step_capacity:
            row = pack_step(c.s_pending, c.a_pending, ctx.reward, s, ctx.absorbing | term, ctx.last | local_last)
            at = jnp.where(keep, n_rows, cfg.step_capacity)  # out of range -> dropped
            steps = set_row(steps, at, row)
        at = jnp.where(keep & ep_end, ep_count, cfg.episode_capacity)
        info = ravel_pytree(cfg.learner.episode_info(c.learner))[0].astype(episodes.dtype)
        episodes = set_row(episodes, at, jnp.concatenate([jnp.reshape(ret, (1,)).astype(episodes.dtype), info]))
    n_rows = jnp.where(recorded, n_rows + 1, n_rows)
    ep_count = jnp.where(recorded & ep_end, ep_count + 1, ep_count)
    if learning:
        due = keep & ((n_rows == cfg.n_steps_per_fit) if cfg.by_steps else (ep_count == cfg.n_episodes_per_fit))
    else:
        due = jnp.zeros((), bool)
    new_core = c._replace(
        ep_step=jnp.where(accept, ep_step, c.ep_step),
        n_rows=n_rows,
        ep_count=ep_count,
        need_reset=jnp.where(recorded, local_last, c.need_reset),
        ep_return=jnp.where(recorded, jnp.where(ep_end, 0.0, ret), c.ep_return),
        ep_discount=jnp.where(recorded, jnp.where(ep_end, 1.0, c.ep_discount * cfg.learner.gamma), c.ep_discount),
        s_pending=jnp.where(recorded, s, c.s_pending),
        recorded=recorded,
        restart=restart,
        due=due,
    )
    alarm = jnp.where(recorded, local_last, jnp.where(restart, False, state.alarm))
    return ControlState(state.output, alarm, new_core, Buffers((steps, episodes)))


def _due(state):
    """Whether the block is due to fit (set by the record phase)."""
    return state.core.due


def _restarts(state):
    """Whether this cycle starts a new own episode (which lanes run the restart phase)."""
    return state.core.restart


def _recorded(state):
    """Whether this cycle recorded a transition (which lanes run the act phase)."""
    return state.core.recorded


def _dataset(cfg: ControlSettings, state) -> Dataset:
    """The :class:`~hrljax.learners.base.Dataset` the block's state holds (what a fit reads).

    ``Block.dataset`` is this function with the block's settings bound: ``block.dataset(state)``."""
    c = state.core
    rows, table = state.data  # arrays, or in a fit of one lane of a batch LaneRows views (hrljax.rows)
    table = whole(table)
    one = cfg.learner.episode_info(c.learner)
    flat, unravel = ravel_pytree(one)
    info = jax.vmap(lambda x: unravel(x.astype(flat.dtype)))(table[:, 1:]) if flat.size else one
    ds = c.s_pending.shape[0]
    steps = unpack_steps(whole(rows), ds, c.a_pending.shape, c.a_pending.dtype)._replace(packed=rows)
    return Dataset(steps, c.n_rows, EpisodeTable(J=table[:, 0], info=info), c.ep_count)


def _learned(cfg: ControlSettings, state):
    """The learned parameters in the block's state (``Learner.learned`` of its learner state)."""
    return learned_params(cfg.learner, state.core.learner)


def _fit(cfg: ControlSettings, state):
    """Fit the learner on the dataset and empty it (counters to 0; the rows are overwritten later)."""
    c = state.core
    lstate = cfg.learner.fit(c.learner, _dataset(cfg, state))
    core = c._replace(learner=lstate, n_rows=jnp.zeros_like(c.n_rows), ep_count=jnp.zeros_like(c.ep_count),
                      due=jnp.zeros((), bool), n_fits=c.n_fits + 1)
    return state._replace(core=core)


def _restart(cfg: ControlSettings, state, inputs, ctx):
    """Start a new own episode (the cycle after the previous one ended, unless env-last).

    A sparse phase: the runner calls it only for the experiments whose ``core.restart``
    holds, so the episode start (e.g. drawing a 150-dimensional theta) is not paid by every
    experiment at every cycle.
    """
    c = state.core
    started, a = _start_episode(cfg.learner, c, flat_inputs(inputs), ctx.key, ctx.deterministic)
    started = started._replace(a_pending=a, restart=jnp.zeros((), bool))
    return state._replace(output=a, core=started)


def _act(cfg: ControlSettings, state, inputs, ctx):
    """Draw the next action after a recorded transition (the orphan one included).

    A sparse phase (``which = recorded``): a block that sleeps between alarms draws only in
    the cycles where some experiment recorded, and the draw is computed once, not fused
    into (and recomputed by) each of its consumers.
    """
    c = state.core
    a = _draw(cfg.learner, c.learner, flat_inputs(inputs), ctx.key[0], ctx.deterministic, c.a_pending.dtype)
    take = c.recorded & ~ctx.last
    core = c._replace(a_pending=jnp.where(take, a, c.a_pending))
    return state._replace(output=jnp.where(take, a, state.output), core=core)
