"""Differentiable rollouts: evaluation episodes of one experiment as a function ``jax.grad`` goes through.

The engine (:mod:`hrljax.engine`) loops with ``lax.while_loop`` and writes rows with
batching rules of its own; reverse-mode differentiation goes through neither. :func:`rollout`
runs the same cycle (``CompiledDiagram.stages(False, prune=False)``: evaluation, every block
computed) in a ``lax.scan`` over a static number of cycles, chunked, with ``jax.checkpoint`` on
every chunk, rare phases computed densely behind a ``lax.cond``, episode resets behind a
``lax.cond`` and plain indexed writes. So ``jax.grad``, ``jax.jacfwd`` and ``jax.vmap`` work
through it with respect to the blocks' learned parameters (and hyper-parameters), passed in as
an argument.

Where the gradient flows and where it is cut (README, "Differentiable prototyping"):

* it flows through everything smooth in a cycle: the env dynamics, function blocks, the
  deterministic policies (``a = -|K| dtheta``; ``|.|`` has a kink at 0), the means of stochastic
  policies and, pathwise, their draws (``mu + std * noise``: the noise is fixed by the key, so
  ``d a / d mu = 1``), accumulators, and each control block's discounted own return;
* it is cut at every event: the cycle on which an episode ends (leaving the map, crossing the
  gate, the horizon), an alarm fires, a control block's own episode ends or a discrete index
  is chosen is a discrete function of the parameters. A small change of the parameters that
  does not move any event leaves the event times fixed and the gradient is exact; one that
  moves an event changes the return by a jump the gradient does not see. Saturations (the
  ship's clipped turning rate, ``wrap`` of an angle) are flat or jumping pieces too.

Hence the env's own return of ship steering (-1 per step, -100 / 0 at the events) has gradient 0
almost everywhere, while the low level's return ``sum_t gamma^t cos(dtheta_t)`` has a useful one.
"""
from __future__ import annotations

import math
from typing import Mapping, NamedTuple, Optional

import jax
import jax.numpy as jnp

from hrljax.blocks.control import ControlState
from hrljax.blocks.placeholders import STATE
from hrljax.compile import CompiledDiagram, LaneState, reward_and_alarm
from hrljax.errors import ConfigError
from hrljax.hyper import set_lane_hyper
from hrljax.parameters import with_learned
from hrljax.precision import compute_dtype, index_dtype, within


class Rollout(NamedTuple):
    """Per-episode results of :func:`rollout` (``E`` = its ``episodes``).

    Attributes:
      env_return: ``[E]`` the env's discounted return ``sum_t gamma^t r_t`` (env gamma).
      length: ``[E]`` env steps of each episode.
      finished: ``[E]`` bool: the episode ended within the rollout's cycles (else its numbers are
        those of its first steps).
      block_return: ``{control block: [E]}`` the mean, over the block's own episodes that ended in
        the env episode, of its own discounted return ``sum_k gamma_b^k r_k`` (its learner's
        ``gamma_b``, ``k`` its own steps, ``r`` its reward connection): what its learner would have
        recorded in its dataset. 0 where no own episode ended.
      block_episodes: ``{control block: [E]}`` how many own episodes of the block ended.
      trajectory: ``[E, steps + 1, obs]`` the observations of each episode (the reset one
        first), NaN past its end; ``None`` unless asked for.
    """

    env_return: jax.Array
    length: jax.Array
    finished: jax.Array
    block_return: dict
    block_episodes: dict
    trajectory: Optional[jax.Array] = None


def control_blocks(compiled: CompiledDiagram) -> tuple:
    """The control blocks of a compiled diagram (inside selectors too), whose own returns a
    :class:`Rollout` reports."""
    lane = jax.eval_shape(compiled.init, jax.random.PRNGKey(0))
    dg = compiled.diagram
    return tuple(n for n in dg.all_blocks() if isinstance(dg.state_of(lane.blocks, n), ControlState))


def with_params(state: LaneState, diagram, params: Mapping = None, hyper: Mapping = None) -> LaneState:
    """One lane's ``state`` with learned parameters ``params`` (``{block: pytree}``, as
    :func:`hrljax.learned_params` returns them) and hyper-parameters ``hyper``
    (``{"BLOCK.PARAM": value}``) put in; the values may be traced."""
    for name, p in (params or {}).items():
        state = with_learned(state, diagram, name, p)
    return set_lane_hyper(state, diagram, hyper or {})


class _Tally(NamedTuple):
    """What the scan carries besides the lane: the running episode and the per-episode sums."""

    episode: jax.Array  # index of the running episode (== episodes once all are done)
    ret: jax.Array  # discounted env return of the running episode so far
    disc: jax.Array  # gamma^t
    length: jax.Array
    env_return: jax.Array  # [E]
    lengths: jax.Array  # [E]
    finished: jax.Array  # [E]
    block_sum: dict  # block -> [E] sum of its ended own-episode returns
    block_count: dict  # block -> [E]
    trajectory: Optional[jax.Array]  # [E, steps + 1, obs] or None


def _own_return(diagram, name, before: LaneState, after: LaneState):
    """``(ended, return)`` of control block ``name``'s own episode in this cycle: the return it
    recorded, ``ep_return + ep_discount * r`` with the values it had at the cycle's start (the
    reward source precedes it in the static order, so its output after the cycle is the reward
    the block read)."""
    old = diagram.state_of(before.blocks, name).core
    new = diagram.state_of(after.blocks, name)
    reward, _ = reward_and_alarm(diagram, name, after.blocks)
    ended = new.core.recorded & (new.alarm | after.last)
    return ended, old.ep_return + old.ep_discount * reward.astype(old.ep_return.dtype)


def _one_cycle(compiled, stages, blocks_tracked, gamma, n_episodes, record, carry):
    lane, tally = carry
    active = tally.episode < n_episodes
    before = lane
    for st in stages:
        if st.kind == "lane":
            lane = st.fn(lane, active)
        elif st.kind == "sparse":
            which = active & st.phase.which(lane.blocks[st.block])
            lane = jax.lax.cond(which, lambda l, st=st: st.fn(l, jnp.ones((), bool)), lambda l: l, lane)
    dg = compiled.diagram
    cd = tally.ret.dtype
    hit = jax.nn.one_hot(tally.episode, n_episodes, dtype=bool) & active  # [E]: the running episode
    ret = tally.ret + jnp.where(active, tally.disc * lane.reward.astype(cd), 0.0)
    length = tally.length + active.astype(tally.length.dtype)
    block_sum, block_count = dict(tally.block_sum), dict(tally.block_count)
    for name in blocks_tracked:
        ended_b, r_b = _own_return(dg, name, before, lane)
        add = hit & ended_b
        block_sum[name] = block_sum[name] + jnp.where(add, r_b.astype(cd), 0.0)
        block_count[name] = block_count[name] + add.astype(block_count[name].dtype)
    trajectory = tally.trajectory
    if record:
        obs = lane.blocks[STATE].output.astype(trajectory.dtype)
        at = jnp.where(active & (length < trajectory.shape[1]), length, trajectory.shape[1])
        trajectory = trajectory.at[jnp.minimum(tally.episode, n_episodes - 1), at].set(obs, mode="drop")
    ended = active & lane.last
    tally = tally._replace(
        episode=tally.episode + ended.astype(tally.episode.dtype),
        ret=jnp.where(ended, 0.0, ret), disc=jnp.where(ended, 1.0, jnp.where(active, tally.disc * gamma, tally.disc)),
        length=jnp.where(ended, 0, length),
        env_return=jnp.where(hit & ended, ret, tally.env_return),
        lengths=jnp.where(hit & ended, length, tally.lengths),
        finished=tally.finished | (hit & ended),
        block_sum=block_sum, block_count=block_count, trajectory=trajectory)
    again = ended & (tally.episode < n_episodes)
    lane = jax.lax.cond(again, compiled.reset, lambda l: l, lane)
    if record:
        first = lane.blocks[STATE].output.astype(trajectory.dtype)
        row = jnp.where(again, tally.episode, n_episodes)
        tally = tally._replace(trajectory=tally.trajectory.at[row, 0].set(first, mode="drop"))
    return lane, tally


def rollout(compiled: CompiledDiagram, state: LaneState, key, *, episodes: int, cycles: Optional[int] = None,
            params: Mapping = None, hyper: Mapping = None, chunk: int = 100, trajectory: bool = False) -> Rollout:
    """``episodes`` evaluation episodes of one experiment, differentiable in ``params`` and ``hyper``.

    ``state``: one lane's state (``compiled.init(key)``, or one lane of a runner's state); its
    blocks' learned parameters are replaced by ``params`` (``{block: pytree}`` shaped as
    :func:`hrljax.learned_params` returns them) and its hyper-parameters by ``hyper``
    (``{"BLOCK.PARAM": value}``), so ``jax.grad(lambda p: rollout(c, s, k, episodes=2,
    params=p).block_return["low"].mean())(params)`` differentiates the low level's mean return.
    ``key``: the rollout's randomness (draws, resets); the same key gives the same episodes.

    The diagram runs as in an evaluation run (no fit; the policies sample, or act with their
    means if ``compiled`` was built with ``deterministic_evaluation=True``), but every block is
    computed, reward sources included, so every control block's own return is reported
    (:class:`Rollout`). Episodes run back to back, each starting with a reset, for ``cycles``
    cycles in all (static, rounded up to a multiple of ``chunk``; default ``episodes * env.horizon``,
    enough for every episode to end);
    once ``episodes`` have ended the remaining cycles are masked. Memory: one lane state per
    ``chunk`` cycles is kept for the backward pass (``jax.checkpoint`` per chunk).

    For many experiments, ``jax.vmap`` it over lanes and keys. See the module docstring for
    where the gradient is cut (at events).
    """
    episodes, chunk = int(episodes), int(chunk)
    if episodes < 1:
        raise ConfigError(f"rollout: episodes must be a positive integer, got {episodes}")
    if chunk < 1:
        raise ConfigError(f"rollout: chunk must be a positive integer, got {chunk}")
    horizon = compiled.env.horizon
    cycles = episodes * horizon if cycles is None else int(cycles)
    if cycles < 1:
        raise ConfigError(f"rollout: cycles must be a positive integer, got {cycles}")
    return within(compiled.precision, _rollout)(compiled, state, key, episodes, cycles, params, hyper, chunk,
                                                bool(trajectory))


def _rollout(compiled, state, key, episodes, cycles, params, hyper, chunk, record):
    dg = compiled.diagram
    lane = with_params(state, dg, params, hyper)
    fresh = jax.random.split(key)
    lane = lane._replace(key=fresh[0], keys=fresh[1], learning=jnp.zeros_like(lane.learning))
    lane = compiled.reset(compiled.begin_run(lane))
    stages = compiled.stages(False, prune=False)
    tracked = control_blocks(compiled)
    cd, ix = compute_dtype(), index_dtype()
    zf, zi = jnp.zeros((episodes,), cd), jnp.zeros((episodes,), ix)
    obs = lane.blocks[STATE].output
    traj = None
    if record:
        steps = min(cycles, compiled.env.horizon)
        traj = jnp.full((episodes, steps + 1) + obs.shape, jnp.nan, obs.dtype).at[0, 0].set(obs)
    tally = _Tally(jnp.zeros((), ix), jnp.zeros((), cd), jnp.ones((), cd), jnp.zeros((), ix), zf, zi,
                   jnp.zeros((episodes,), bool), {n: zf for n in tracked}, {n: zi for n in tracked}, traj)
    step = lambda c, _: (_one_cycle(compiled, stages, tracked, compiled.env.gamma, episodes, record, c), None)  # noqa: E731
    n_chunks = math.ceil(cycles / chunk)

    @jax.checkpoint
    def run_chunk(carry, _):
        return jax.lax.scan(step, carry, None, length=chunk)[0], None

    lane, tally = jax.lax.scan(run_chunk, (lane, tally), None, length=n_chunks)[0]
    running = jax.nn.one_hot(tally.episode, episodes, dtype=bool)  # an episode cut by the last cycle
    tally = tally._replace(env_return=jnp.where(running, tally.ret, tally.env_return),
                           lengths=jnp.where(running, tally.length, tally.lengths))
    mean = {n: jnp.where(tally.block_count[n] > 0, tally.block_sum[n] / jnp.maximum(tally.block_count[n], 1), 0.0)
            for n in tracked}
    return Rollout(tally.env_return, tally.lengths, tally.finished, mean, tally.block_count, tally.trajectory)


__all__ = ["Rollout", "control_blocks", "rollout", "with_params"]
