"""Per-experiment schedules: every lane runs the whole evaluate / learn / evaluate ... protocol
(the thesis protocol; README, "How it runs fast") at its own pace, and the batch shrinks as lanes finish.

In lock-step runs (:class:`hrljax.run.Runner`) an epoch lasts as long as its slowest experiment:
a lane whose episodes reach the 5000-step horizon keeps 99 finished lanes waiting, and a batched
cycle costs nearly as much for one active lane as for a hundred. Here

* each lane walks the segments ``0, 1, 2, ...`` of the schedule — segment ``2p`` is evaluation
  point ``p`` (``eval_episodes`` episodes), segment ``2e - 1`` the learning run of epoch ``e``
  (``learn_episodes`` episodes) — with its own segment counter; the cycle is the learning cycle
  with a traced per-lane learning flag (``CompiledDiagram.stages(None)``), so a lane in an
  evaluation segment records nothing and never fits;
* a call runs every lane up to a *sync point* (a segment boundary; checkpoints and the progress
  bar live there), and returns early when few lanes are still active; the driver then moves those
  lanes into a smaller batch (sizes ``SHRINK_SIZES``, each compiled once) and carries on, so a long
  tail of one slow experiment costs a small batch's cycle, not a hundred-lane one.

A smaller batch is only compiled for a tail that has already lasted ``grace_cycles`` cycles at
the current size (so short tails never pay a compilation). Every decision depends on the lanes'
state only, never on wall time: the same settings give the same numbers, and a run resumed from a
sync point repeats the uninterrupted one exactly. Experiment values do not depend on the other
lanes nor on the batch size: a batch of one runs as two lanes (:data:`hrljax.run.MIN_LANES`).
"""
from __future__ import annotations

import time
from concurrent.futures import ThreadPoolExecutor
from typing import Callable, NamedTuple, Optional, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from hrljax._xla_flags import compile_options
from hrljax.blocks.base import select_tree
from hrljax.blocks.placeholders import STATE
from hrljax.compile import CompiledDiagram, LaneState
from hrljax.precision import index_dtype, within
from hrljax.rows import set_rows
from hrljax.run import MIN_LANES, Recording, append_rows, cycle, fit_row, pad_lanes, real_lanes, reset_where

SHRINK_SIZES = (16, 2)
GRACE_CYCLES = 100_000
_NEVER = 2**31 - 1  # no cycle limit (the largest 32-bit count)


class Lanes(NamedTuple):
    """Per-lane carry of a schedule run (every leaf has the batch as its leading axis)."""

    state: LaneState
    experiment: jax.Array  # index: the lane's experiment index within the full batch
    segment: jax.Array  # index: the segment being run
    done: jax.Array  # index: episodes completed in the segment
    starting: jax.Array  # bool: the segment has not started yet (begin_run + reset pending)
    ret: jax.Array  # compute: discounted return of the current episode so far
    disc: jax.Array  # compute: gamma^t
    length: jax.Array  # index: steps of the current episode
    J_sum: jax.Array  # compute [points]: sum over an evaluation's episodes of the return
    L_sum: jax.Array  # compute [points]: sum of their lengths
    learn_bad: jax.Array  # bool: a learning episode's return was NaN/inf
    steps: jax.Array  # index: env steps executed in this chunk
    fit_count: dict  # block -> index: fits recorded in the current learning run
    fit_hist: dict  # block -> compute [epochs, max_fits, d], NaN-padded


class Carry(NamedTuple):
    lanes: Lanes
    traj: jax.Array  # real [points recorded, experiments recorded, episodes, samples, obs]


class Plan(NamedTuple):
    """The static schedule of a run."""

    epochs: int
    learn_episodes: int
    eval_episodes: int
    trajectory_points: tuple = ()  # evaluation points whose last episodes are recorded


def make_advance(compiled: CompiledDiagram, plan: Plan, record: Recording = Recording()):
    """``advance(carry, stop, min_active, max_cycles) -> carry`` (not jitted; it traces in the
    compiled diagram's precision).

    Runs the lanes whose segment is below ``stop`` until none is, or until at most
    ``min_active`` are (and at least one cycle ran), or for ``max_cycles`` cycles.
    """
    stages = compiled.stages(None)
    gamma = compiled.env.gamma
    rec_fit = dict(record.fit_params)
    n_rec, n_keep, every, n_samples = (len(record.trajectory_experiments), record.trajectory_episodes,
                                       record.trajectory_every, record.trajectory_points)
    point_slot = np.full(plan.epochs + 1, -1, dtype=int)
    for k, p in enumerate(plan.trajectory_points):
        point_slot[p] = k
    n_points = plan.epochs + 1

    def episodes_of(segment):
        return jnp.where(segment % 2 == 1, plan.learn_episodes, plan.eval_episodes)

    def keep_fits(lanes: Lanes, fitted: dict) -> Lanes:
        """Append this cycle's fitted rows to each lane's history of its current epoch."""
        hist, count = dict(lanes.fit_hist), dict(lanes.fit_count)
        epoch = (lanes.segment + 1) // 2 - 1
        for name, out in fitted.items():
            hist[name], count[name] = append_rows(hist[name], count[name], out, (epoch,))
        return lanes._replace(fit_hist=hist, fit_count=count)

    def start(lanes: Lanes, which) -> Lanes:
        """A new episode in the lanes ``which``; a new segment (begin_run) where ``starting``."""
        def start_one(lane, i):
            fresh = compiled.begin_run(lane)
            lane = select_tree(lanes.starting[i], fresh, lane)
            return compiled.reset(lane._replace(learning=lanes.segment[i] % 2 == 1))

        state = reset_where(lanes.state, which, start_one)
        counts = {k: jnp.where(which & lanes.starting, 0, v) for k, v in lanes.fit_count.items()}
        return lanes._replace(state=state, starting=lanes.starting & ~which, fit_count=counts)

    def record_obs(traj, lanes: Lanes, segment, episode, t, mask):
        """The current observation of the recorded experiments, in their evaluation points."""
        if n_rec == 0 or not plan.trajectory_points:
            return traj
        rec_exps = jnp.asarray(record.trajectory_experiments, index_dtype())
        hit = lanes.experiment[None, :] == rec_exps[:, None]  # [recorded, lanes]
        pos = jnp.argmax(hit, axis=1)
        present = jnp.any(hit, axis=1)
        obs = lanes.state.blocks[STATE].output[pos]
        seg, ep, tt, m = segment[pos], episode[pos], t[pos], mask[pos]
        slot = jnp.where(seg % 2 == 0, jnp.asarray(point_slot, index_dtype())[seg // 2], -1)
        k = ep - (plan.eval_episodes - n_keep)
        j = tt // every
        ok = present & m & (slot >= 0) & (k >= 0) & (tt % every == 0) & (j < n_samples)
        big = len(plan.trajectory_points)
        return set_rows(traj, (jnp.where(ok, slot, big), jnp.arange(n_rec, dtype=index_dtype()), k, j), obs)

    def advance(carry: Carry, stop, min_active, max_cycles) -> Carry:
        lanes, traj = carry
        stop = jnp.asarray(stop, index_dtype())
        n_real = lanes.segment.shape[0]
        lanes = pad_lanes(lanes)  # never a one-lane loop (run.MIN_LANES)
        if lanes.segment.shape[0] > n_real:  # the padding lanes never run, fit or record
            pad = jnp.arange(lanes.segment.shape[0]) >= n_real
            lanes = lanes._replace(segment=jnp.where(pad, stop, lanes.segment),
                                   experiment=jnp.where(pad, -1, lanes.experiment))
        first = lanes.starting & (lanes.segment < stop)
        lanes = start(lanes, first)
        traj = record_obs(traj, lanes, lanes.segment, lanes.done, jnp.zeros_like(lanes.length), first)

        def cond(c):
            lanes, _, n = c
            n_active = jnp.sum(lanes.segment < stop)
            return (n_active > 0) & ((n == 0) | (n_active > min_active)) & (n < max_cycles)

        def body(c):
            lanes, traj, n = c
            active = lanes.segment < stop
            state, fitted = cycle(stages, lanes.state, active, rec_fit)
            lanes = keep_fits(lanes, fitted)
            ret = lanes.ret + jnp.where(active, lanes.disc * state.reward, 0.0)
            disc = jnp.where(active, lanes.disc * gamma, lanes.disc)
            length = lanes.length + active.astype(lanes.length.dtype)
            lanes = lanes._replace(state=state)
            traj = record_obs(traj, lanes, lanes.segment, lanes.done, length, active)
            ended = active & state.last
            evaluating = lanes.segment % 2 == 0
            point = jax.nn.one_hot(lanes.segment // 2, n_points, dtype=bool) & (ended & evaluating)[:, None]
            done = lanes.done + ended.astype(lanes.done.dtype)
            seg_end = ended & (done >= episodes_of(lanes.segment))
            segment = lanes.segment + seg_end.astype(lanes.segment.dtype)
            done = jnp.where(seg_end, 0, done)
            lanes = lanes._replace(
                segment=segment, done=done, starting=lanes.starting | seg_end,
                ret=jnp.where(ended, 0.0, ret), disc=jnp.where(ended, 1.0, disc),
                length=jnp.where(ended, 0, length),
                J_sum=lanes.J_sum + jnp.where(point, ret[:, None], 0.0),
                L_sum=lanes.L_sum + jnp.where(point, length[:, None].astype(lanes.L_sum.dtype), 0.0),
                learn_bad=lanes.learn_bad | (ended & ~evaluating & ~jnp.isfinite(ret)),
                steps=lanes.steps + active.astype(lanes.steps.dtype),
            )
            again = ended & (segment < stop)
            lanes = start(lanes, again)
            traj = record_obs(traj, lanes, segment, done, jnp.zeros_like(length), again)
            return lanes, traj, n + 1

        lanes, traj, _ = jax.lax.while_loop(cond, body, (lanes, traj, jnp.zeros((), index_dtype())))
        return Carry(real_lanes(lanes, n_real), traj)

    return advance


def _spec(x, shape=None) -> jax.ShapeDtypeStruct:
    """The abstract value of array ``x`` (with another ``shape``), as its program expects it."""
    return jax.ShapeDtypeStruct(x.shape if shape is None else shape, x.dtype, weak_type=getattr(x, "weak_type", False))


class ScheduleRunner:
    """Runs a :class:`Plan` for ``n_experiments`` experiments, each lane at its own pace.

    ``start(state)`` wraps freshly initialised (or checkpointed) lane states at a sync point;
    ``run_to(carry, point)`` runs every experiment through evaluation point ``point`` (shrinking
    the batch for long tails); ``results(carry)`` reads the curves. Compiled programs (one per
    batch size) are kept and reused. ``compile(carry)`` compiles the full batch's program and
    starts compiling the smaller batches' in a background thread, while the run goes on (a run
    of hoisted loops keeps one core busy, the compiler takes the other); ``compile_s`` adds up
    the seconds the run waited for a compiler.
    """

    def __init__(self, compiled: CompiledDiagram, plan: Plan, n_experiments: int,
                 record: Recording = Recording(), shrink_sizes: Sequence[int] = SHRINK_SIZES,
                 grace_cycles: int = GRACE_CYCLES):
        if plan.epochs < 0 or plan.learn_episodes < 1 or plan.eval_episodes < 1:
            raise ValueError(f"Plan: epochs must be >= 0 and episodes >= 1, got {plan}")
        if grace_cycles < 0:
            raise ValueError(f"grace_cycles must be >= 0, got {grace_cycles}")
        self.compiled, self.plan, self.n_experiments, self.record = compiled, plan, n_experiments, record
        # a smaller batch has at least MIN_LANES lanes (a program for one would compile two anyway)
        sizes = {max(int(s), MIN_LANES) for s in shrink_sizes if int(s) > 0}
        self.sizes = tuple(sorted((s for s in sizes if s < n_experiments), reverse=True))
        self.grace_cycles = int(grace_cycles)
        self._advance = jax.jit(within(compiled.precision, make_advance(compiled, plan, record)),
                                compiler_options=compile_options())
        self._programs: dict = {}
        self._pending: dict = {}  # batch size -> Future of its compiled program
        self._gather = jax.jit(lambda tree, idx: jax.tree_util.tree_map(lambda x: x[idx], tree))
        self._scatter = jax.jit(lambda full, part, idx: jax.tree_util.tree_map(
            lambda f, p: f.at[idx].set(p, mode="drop"), full, part))
        self.compile_s = 0.0
        self.on_progress: Optional[Callable[[int], None]] = None

    # -- carry -------------------------------------------------------------------------------
    def start(self, state: LaneState, segment: int = 0) -> Carry:
        """The carry for lane states ``state`` about to start ``segment`` (a sync point)."""
        n = self.n_experiments
        p = self.plan.epochs + 1
        prec = self.compiled.precision
        zi, zf = jnp.zeros((n,), prec.index), jnp.zeros((n,), prec.compute)
        one_lane = jax.tree_util.tree_map(lambda x: x[0], state.blocks)
        hist, count = {}, {}
        for name, fn in self.record.fit_params.items():
            d = jax.eval_shape(within(prec, lambda b: fit_row(fn, b)), one_lane[name]).shape[0]
            hist[name] = jnp.full((n, max(self.plan.epochs, 1), self.record.max_fits, d), jnp.nan, prec.compute)
            count[name] = zi
        lanes = Lanes(state, jnp.arange(n, dtype=prec.index), zi + segment, zi, jnp.ones((n,), bool), zf, zf + 1.0,
                      zi, jnp.zeros((n, p), prec.compute), jnp.zeros((n, p), prec.compute), jnp.zeros((n,), bool),
                      zi, count, hist)
        obs_dim = state.blocks[STATE].output.shape[-1]
        traj = jnp.full((len(self.plan.trajectory_points), len(self.record.trajectory_experiments),
                         self.record.trajectory_episodes, self.record.trajectory_points, obs_dim), jnp.nan, prec.real)
        return Carry(lanes, traj)

    # -- running -------------------------------------------------------------------------------
    def _lower_compile(self, carry):
        i = jax.ShapeDtypeStruct((), self.compiled.precision.index)
        return self._advance.lower(carry, i, i, i).compile()

    def _program(self, carry: Carry):
        size = int(carry.lanes.segment.shape[0])
        if size not in self._programs:
            t0 = time.perf_counter()
            pending = self._pending.pop(size, None)
            self._programs[size] = pending.result() if pending is not None else self._lower_compile(carry)
            self.compile_s += time.perf_counter() - t0
        return self._programs[size]

    def compile(self, carry: Carry) -> float:
        """Compile the full-batch program (returns the seconds spent) and start compiling the
        smaller batches' programs in the background."""
        before = self.compile_s
        self._program(carry)
        todo = [n for n in self.sizes if n not in self._programs and n not in self._pending]
        if todo:
            pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="hrljax-compile")
            for n in todo:
                small = Carry(jax.tree_util.tree_map(lambda x: _spec(x, (n,) + x.shape[1:]), carry.lanes),
                              jax.tree_util.tree_map(_spec, carry.traj))
                self._pending[n] = pool.submit(self._lower_compile, small)
            pool.shutdown(wait=False)
        return self.compile_s - before

    def _call(self, carry, stop, min_active, max_cycles) -> Carry:
        count = lambda v: jnp.asarray(v, self.compiled.precision.index)  # noqa: E731
        out = self._program(carry)(carry, count(stop), count(min_active), count(max_cycles))
        if self.on_progress is not None:
            self.on_progress(int(np.min(np.asarray(out.lanes.segment))))
        return out

    @staticmethod
    def _n_active(carry: Carry, stop: int) -> int:
        return int(np.sum(np.asarray(carry.lanes.segment) < stop))

    def run_to(self, carry: Carry, point: int) -> Carry:
        """Run every experiment through evaluation point ``point`` (segment ``2 point``)."""
        if not 0 <= point <= self.plan.epochs:
            raise ValueError(f"point must be in [0, {self.plan.epochs}], got {point}")
        return self._run(carry, 2 * point + 1, 0)

    def _run(self, carry: Carry, stop: int, level: int) -> Carry:
        if level >= len(self.sizes) or self.sizes[level] >= carry.lanes.segment.shape[0]:
            smaller = None
        else:
            smaller = self.sizes[level]
        if smaller is None:
            return self._call(carry, stop, 0, _NEVER)
        carry = self._call(carry, stop, smaller, _NEVER)
        if self._n_active(carry, stop) == 0:
            return carry
        carry = self._call(carry, stop, 0, self.grace_cycles)  # a short tail is not worth a compilation
        if self._n_active(carry, stop) == 0:
            return carry
        active = np.flatnonzero(np.asarray(carry.lanes.segment) < stop)
        if len(active) > smaller:  # more than fit (only when grace_cycles is 0)
            return self._call(carry, stop, 0, _NEVER)
        size = int(carry.lanes.segment.shape[0])
        index = self.compiled.precision.index
        idx = np.concatenate([active, np.full(smaller - len(active), active[0])]).astype(index)
        part = self._gather(carry.lanes, jnp.asarray(idx))
        pad = jnp.arange(smaller) >= len(active)
        part = part._replace(segment=jnp.where(pad, stop, part.segment))  # padding lanes never run
        small = self._run(Carry(part, carry.traj), stop, level + 1)
        back = np.where(np.arange(smaller) < len(active), idx, size).astype(index)  # padding -> dropped
        lanes = self._scatter(carry.lanes, small.lanes, jnp.asarray(back))
        return Carry(lanes, small.traj)

    # -- results -------------------------------------------------------------------------------
    def curves(self, carry: Carry):
        """``J``, ``L`` ``[experiments, points]`` (means over each evaluation's episodes)."""
        lanes = carry.lanes
        n = float(self.plan.eval_episodes)
        return np.asarray(lanes.J_sum) / n, np.asarray(lanes.L_sum) / n

    def trajectories_of(self, carry: Carry) -> np.ndarray:
        return np.asarray(carry.traj)


def sync_points(epochs: int, every: int, after: int = -1) -> list:
    """The evaluation points after point ``after`` at which every lane is synchronised: every
    ``every`` epochs, and the last one (``after = -1``: nothing has run yet)."""
    if every < 1:
        raise ValueError(f"sync_every must be >= 1 epoch, got {every}")
    return [p for p in list(range(every, epochs, every)) + [epochs] if p > after]
