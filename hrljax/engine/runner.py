"""The two ways to drive the engine: lock-step runs (:class:`Runner`) and per-lane schedules
(:class:`ScheduleRunner`).

:class:`Runner` runs ``n_experiments`` experiments of a compiled diagram; ``learn`` and
``evaluate`` are lock-step runs (one-segment plans, jitted once each and reused). Its
:meth:`Runner.schedule` gives the :class:`ScheduleRunner` of a protocol plan, where every lane
runs the whole evaluate / learn / evaluate ... protocol at its own pace and the batch shrinks as
lanes finish:

* in lock-step runs an epoch lasts as long as its slowest experiment: a lane whose episodes reach
  the 5000-step horizon keeps 99 finished lanes waiting, and a batched cycle costs nearly as much
  for one active lane as for a hundred. Here each lane walks the plan's segments
  (:mod:`hrljax.engine.plan`) with its own segment counter;
* a call runs every lane up to a *sync point* (a segment boundary; checkpoints and the progress
  bar live there), and returns early when few lanes are still active; the runner then moves those
  lanes into a smaller batch (sizes :func:`shrink_ladder`, each compiled once) and carries on, so a
  long tail of one slow experiment costs a small batch's cycle, not a hundred-lane one.

A tail moves into a smaller batch once it has lasted ``grace_cycles`` cycles at the current size
(so short tails never wait for a compilation), or only ``READY_GRACE_CYCLES`` when the smaller
batch's program is already compiled (the background compilation of :meth:`ScheduleRunner.compile`
has finished): then a move costs a gather and a scatter, not a compilation. A batch bigger than
``GRACE_LANES`` lanes waits proportionally fewer cycles (the same lane-cycles). Where a lane runs
never changes its numbers: the same settings give the same numbers, and a run resumed from a
sync point repeats the uninterrupted one exactly. Experiment values do not depend on the other
lanes nor on the batch size: a batch of one runs as two lanes (:data:`hrljax.engine.lanes.MIN_LANES`).
"""
from __future__ import annotations

import time
from concurrent.futures import ThreadPoolExecutor
from typing import Callable, Optional, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from hrljax._xla_flags import compile_options
from hrljax.blocks.base import strip_data
from hrljax.compile import CompiledDiagram, LaneState
from hrljax.engine.advance import NEVER, Carry, Recording, make_advance, make_run, start_carry
from hrljax.engine.devices import (DeviceSpec, Progress, in_parallel, join_lanes, lane_blocks, put, recorded_in,
                                   resolve_devices, split_lanes)
from hrljax.engine.lanes import MIN_LANES, experiment_ids_of, experiment_keys, pad_lanes, real_lanes
from hrljax.engine.plan import Plan
from hrljax.precision import within

SHRINK_SIZES = (16, 2)
SHRINK_RATIO = 4
GRACE_CYCLES = 100_000
READY_GRACE_CYCLES = 2_000
GRACE_LANES = 100  # the grace counts cycles of this many lanes; a bigger batch waits the same lane-cycles


def _check_record(compiled: CompiledDiagram, record: Recording, n_experiments: int) -> None:
    for i in record.trajectory_experiments:
        if not 0 <= i < n_experiments:
            raise ValueError(f"Recording.trajectory_experiments: {i} is not an experiment of this batch "
                             f"(0..{n_experiments - 1})")
    for name in record.fit_params:
        if name not in compiled.diagram.blocks:
            raise ValueError(f"Recording.fit_params: no block named {name!r} in the diagram")
    if record.trajectory_every < 1 or record.trajectory_episodes < 1 or record.max_fits < 1:
        raise ValueError("Recording: trajectory_every, trajectory_episodes and max_fits must be >= 1")


class Runner:
    """Runs ``n_experiments`` independent experiments of a compiled diagram.

    ``init()`` creates every experiment's state (lane ``j`` from ``fold_in(PRNGKey(seed), i_j)``,
    ``i_j = experiment_ids[j]`` or ``first_experiment + j``); ``learn(state, n)`` and
    ``evaluate(state, n)`` run ``n`` env episodes per experiment with learning on / off, in
    lock-step (evaluation still samples the stochastic policies, as in the thesis). Both are
    jitted once and reused. ``record`` asks for trajectories (evaluation and learning runs) and
    per-fit parameters (learning runs).

    ``devices`` spreads the experiments over devices (:mod:`hrljax.engine.devices`): ``None``
    the default device, an int ``D`` the first ``D`` local devices, or a list of devices (one:
    the runner's programs run there). Each device runs its own contiguous block of lanes with
    the same program; the numbers are the same on any number of devices, bit for bit. States go
    in and come out with ``n_experiments`` lanes on the default device.

    ``schedule(plan)`` is the :class:`ScheduleRunner` of a protocol plan for the same
    experiments; ``schedules`` keeps them, by plan, with their compiled programs.
    """

    def __init__(self, compiled: CompiledDiagram, n_experiments: int, seed: int = 0, first_experiment: int = 0,
                 record: Recording = Recording(), experiment_ids: Optional[Sequence[int]] = None,
                 devices: DeviceSpec = None):
        if n_experiments < 1:
            raise ValueError(f"n_experiments must be >= 1, got {n_experiments}")
        experiment_ids_of(n_experiments, first_experiment, experiment_ids)  # checks them
        _check_record(compiled, record, n_experiments)
        self.devices = resolve_devices(devices)
        self.blocks = lane_blocks(n_experiments, len(self.devices or (None,)))
        self.device = self.devices[0] if self.devices is not None and len(self.devices) == 1 else None
        self.compiled = compiled
        self.n_experiments = n_experiments
        self.seed = seed
        self.first_experiment = first_experiment
        self.experiment_ids = None if experiment_ids is None else tuple(int(i) for i in experiment_ids)
        self.record = record
        self.groups: list = []
        """On several devices: one single-device :class:`Runner` per block of lanes."""
        if len(self.blocks) > 1:
            ids = self.lane_experiments()
            self.groups = [Runner(compiled, b.stop - b.start, seed, 0,
                                  record._replace(trajectory_experiments=recorded_in(b, record.trajectory_experiments)),
                                  ids[b], devices=(d,)) for b, d in zip(self.blocks, self.devices)]
        self._init = jax.jit(lambda keys: real_lanes(jax.vmap(compiled.init)(pad_lanes(keys)), keys.shape[0]))
        options = compile_options(None if self.device is None else self.device.platform)
        self._learn = jax.jit(make_run(compiled, learn=True, record=record), compiler_options=options)
        self._evaluate = jax.jit(make_run(compiled, learn=False, record=record), compiler_options=options)
        self.compile_s = 0.0
        self.schedules: dict = {}
        """``{plan: ScheduleRunner}``: the per-lane schedules of :meth:`schedule`, built once each."""

    def lane_experiments(self) -> tuple:
        """The experiment index of every lane (``experiment_ids`` or ``first_experiment + j``)."""
        return experiment_ids_of(self.n_experiments, self.first_experiment, self.experiment_ids)

    def init(self) -> LaneState:
        """Every experiment's initial state (lanes in order), from the runner's current ``seed`` and
        experiments (both may be changed between runs: they are not compiled in)."""
        ids = self.lane_experiments()
        if self.groups:  # each block from this runner's seed and experiments, not the group's own copies
            return join_lanes([g._init(put(experiment_keys(self.seed, 0, b.stop - b.start, ids[b]), g.device))
                               for g, b in zip(self.groups, self.blocks)])
        return self._init(put(experiment_keys(self.seed, 0, self.n_experiments, ids), self.device))

    def compile(self, state: LaneState) -> float:
        """Compile ``learn`` and ``evaluate`` ahead of time; returns (and adds up) the seconds spent
        (on several devices, side by side)."""
        t0 = time.perf_counter()
        if self.groups:
            in_parallel([lambda g=g, p=p: g.compile(p) for g, p in zip(self.groups, self._split(state))])
        else:
            state, n = put(state, self.device), self._count(1)
            self._learn = self._learn.lower(state, n).compile()
            self._evaluate = self._evaluate.lower(state, n).compile()
        dt = time.perf_counter() - t0
        self.compile_s += dt
        return dt

    def learn(self, state: LaneState, n_episodes: int):
        """``(state, RunMetrics)`` after ``n_episodes`` learning episodes per experiment."""
        if self.groups:
            return self._join_runs(in_parallel([lambda g=g, p=p: jax.block_until_ready(g.learn(p, n_episodes))
                                                for g, p in zip(self.groups, self._split(state))]))
        return self._learn(put(state, self.device), self._count(n_episodes))

    def evaluate(self, state: LaneState, n_episodes: int):
        """``(state, RunMetrics)`` after ``n_episodes`` evaluation episodes per experiment."""
        if self.groups:
            return self._join_runs(in_parallel([lambda g=g, p=p: jax.block_until_ready(g.evaluate(p, n_episodes))
                                                for g, p in zip(self.groups, self._split(state))]))
        return self._evaluate(put(state, self.device), self._count(n_episodes))

    def _split(self, state: LaneState) -> list:
        """``state``'s lane blocks, each on its group's device."""
        return split_lanes(state, self.blocks, [g.device for g in self.groups])

    def _join_runs(self, runs) -> tuple:
        """The groups' ``(state, RunMetrics)`` (dispatched side by side) as one run's."""
        state = join_lanes([s for s, _ in runs])
        metrics = join_lanes([m._replace(trajectories=None) for _, m in runs])
        return state, metrics._replace(trajectories=self._join_recorded([m.trajectories for _, m in runs], 0))

    def _join_recorded(self, parts: Sequence, axis: int):
        """The groups' arrays over their recorded experiments (``axis``) in the order of
        ``record.trajectory_experiments``."""
        where = []  # (group, position within the group's recording) of each recorded experiment
        for i in self.record.trajectory_experiments:
            k = next(k for k, b in enumerate(self.blocks) if b.start <= i < b.stop)
            where.append((k, self.groups[k].record.trajectory_experiments.index(i - self.blocks[k].start)))
        host = [np.asarray(p) for p in parts]
        if not where:
            return jnp.asarray(host[0])
        return jnp.asarray(np.stack([np.take(host[k], j, axis=axis) for k, j in where], axis=axis))

    def schedule(self, plan: Plan, shrink_sizes: Optional[Sequence[int]] = None) -> "ScheduleRunner":
        """The :class:`ScheduleRunner` of ``plan`` for these experiments (built once, kept in
        :attr:`schedules`)."""
        key = (plan, None if shrink_sizes is None else tuple(shrink_sizes))
        if key not in self.schedules:
            if self.groups:
                self.schedules[key] = DeviceSchedules(self, [g.schedule(plan, shrink_sizes) for g in self.groups])
            else:
                self.schedules[key] = ScheduleRunner(self.compiled, plan, self.n_experiments, self.record,
                                                     shrink_sizes, device=self.device)
        return self.schedules[key]

    def _count(self, n: int) -> jax.Array:
        if int(n) < 1:
            raise ValueError(f"n_episodes must be >= 1, got {n}")
        return jnp.asarray(n, self.compiled.precision.index)


def shrink_ladder(n_experiments: int, sizes: Optional[Sequence[int]] = None) -> tuple:
    """The smaller batches a batch of ``n_experiments`` lanes moves its active lanes into, largest
    first: ``sizes``, or by default :data:`SHRINK_SIZES` and, in a big batch, every
    ``n / SHRINK_RATIO^k`` above ``SHRINK_RATIO`` times the largest of them (5 000 lanes: 1 250, 312,
    78, 16, 2), so that no batch runs long with fewer than a quarter of its lanes active (the
    slowest of 5 000 lanes lags far behind the 16th slowest: 5 000-lane cycles were spent on a
    handful of lanes)."""
    chosen = {max(int(s), MIN_LANES) for s in (SHRINK_SIZES if sizes is None else sizes) if int(s) > 0}
    if sizes is None and chosen:
        n = n_experiments // SHRINK_RATIO
        while n > SHRINK_RATIO * max(SHRINK_SIZES):
            chosen.add(n)
            n //= SHRINK_RATIO
    return tuple(sorted((s for s in chosen if s < n_experiments), reverse=True))


def _spec(x, shape=None, device=None) -> jax.ShapeDtypeStruct:
    """The abstract value of array ``x`` (with another ``shape``, on ``device``), as its program expects it."""
    sharding = None if device is None else jax.sharding.SingleDeviceSharding(device)
    return jax.ShapeDtypeStruct(x.shape if shape is None else shape, x.dtype, weak_type=getattr(x, "weak_type", False),
                                sharding=sharding)


def _distinct(tree):
    """``tree`` with every array leaf its own buffer (a repeated one copied): a donated argument
    may not hold the same buffer twice."""
    seen = set()

    def own(x):
        if id(x) in seen:
            return jnp.array(x, copy=True)
        seen.add(id(x))
        return x

    return jax.tree_util.tree_map(own, tree)


class ScheduleRunner:
    """Runs a :class:`~hrljax.engine.plan.Plan` for ``n_experiments`` experiments, each lane at its own pace.

    ``start(state)`` wraps freshly initialised (or checkpointed) lane states at a sync point;
    ``run_to(carry, point)`` runs every experiment through evaluation point ``point`` (shrinking
    the batch for long tails); ``curves(carry)`` reads the curves. Compiled programs (one per
    batch size) are kept and reused. ``compile(carry)`` compiles the full batch's program and
    starts compiling the smaller batches' in a background thread, while the run goes on (a run
    of hoisted loops keeps one core busy, the compiler takes the other); ``compile_s`` adds up
    the seconds the run waited for a compiler. ``on_progress(min_segment)`` (if set) is called
    after every program call with the slowest lane's segment. With ``device``, every program runs
    there (the carry is committed to it).

    A carry is *consumed* by the call it is given to (its buffers are donated to the result, so
    a flat agent's dataset is not copied at every call): use the returned carry, and do not read
    the state given to :meth:`start` once the carry has run.
    """

    def __init__(self, compiled: CompiledDiagram, plan: Plan, n_experiments: int,
                 record: Recording = Recording(), shrink_sizes: Optional[Sequence[int]] = None,
                 grace_cycles: int = GRACE_CYCLES, device=None):
        plan.check()
        if grace_cycles < 0:
            raise ValueError(f"grace_cycles must be >= 0, got {grace_cycles}")
        self.compiled, self.plan, self.n_experiments, self.record = compiled, plan, n_experiments, record
        self.device = device
        # a smaller batch has at least MIN_LANES lanes (a program for one would compile two anyway)
        self.sizes = shrink_ladder(n_experiments, shrink_sizes)
        self.grace_cycles = int(grace_cycles)
        # the carry is donated: its buffers (a flat agent's dataset is ~2 GB per 100 experiments)
        # become the result's instead of being copied at every call
        self._advance = jax.jit(within(compiled.precision, make_advance(compiled, plan, record)),
                                compiler_options=compile_options(None if device is None else device.platform),
                                donate_argnums=0)
        self._programs: dict = {}
        self._pending: dict = {}  # batch size -> Future of its compiled program
        self._gather = jax.jit(lambda tree, idx: jax.tree_util.tree_map(lambda x: x[idx], tree))
        self._scatter = jax.jit(lambda full, part, idx: jax.tree_util.tree_map(
            lambda f, p: f.at[idx].set(p, mode="drop"), full, part), donate_argnums=0)
        self.compile_s = 0.0
        self.on_progress: Optional[Callable[[int], None]] = None

    # -- carry -------------------------------------------------------------------------------
    def start(self, state: LaneState, segment: int = 0) -> Carry:
        """The carry for lane states ``state`` about to start ``segment`` (a sync point)."""
        return _distinct(start_carry(self.compiled, self.plan, self.record, put(state, self.device), segment))

    # -- running -------------------------------------------------------------------------------
    def _count(self, v) -> jax.Array:
        return jnp.asarray(v, self.compiled.precision.index)

    def _lower_compile(self, carry):
        i = jax.ShapeDtypeStruct((), self.compiled.precision.index)
        return self._advance.lower(carry, i, i, i, (i, i)).compile()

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
                small = Carry(jax.tree_util.tree_map(lambda x: _spec(x, (n,) + x.shape[1:], self.device), carry.lanes),
                              jax.tree_util.tree_map(lambda x: _spec(x, device=self.device), carry.traj))
                self._pending[n] = pool.submit(self._lower_compile, small)
            pool.shutdown(wait=False)
        return self.compile_s - before

    def finish_compiling(self) -> float:
        """Wait for the smaller batches' programs that :meth:`compile` started compiling in the
        background; returns the seconds waited (a benchmark calls it before timing a run, so
        that no timed run waits for a compiler)."""
        t0 = time.perf_counter()
        for size in list(self._pending):
            self._programs[size] = self._pending.pop(size).result()
        return time.perf_counter() - t0

    def _call(self, carry, stop, min_active, max_cycles) -> Carry:
        episodes = (self._count(self.plan.learn_episodes), self._count(self.plan.eval_episodes))
        out = self._program(carry)(carry, self._count(stop), self._count(min_active), self._count(max_cycles), episodes)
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
        return self._run(carry, Plan.stop_segment(point), 0)

    def _run(self, carry: Carry, stop: int, level: int) -> Carry:
        size = int(carry.lanes.segment.shape[0])
        if level >= len(self.sizes) or self.sizes[level] >= size:
            return self._call(carry, stop, 0, NEVER)
        smaller = self.sizes[level]
        carry = self._call(carry, stop, smaller, NEVER)
        if self._n_active(carry, stop) == 0:
            return carry
        carry = self._call(carry, stop, 0, self._grace(smaller, size))  # a short tail is not worth a compilation
        if self._n_active(carry, stop) == 0:
            return carry
        active = np.flatnonzero(np.asarray(carry.lanes.segment) < stop)
        if len(active) > smaller:  # more than fit (only when grace_cycles is 0)
            return self._call(carry, stop, 0, NEVER)
        return self._run_tail(carry, stop, level, active, smaller)

    def _grace(self, smaller: int, size: int) -> int:
        """Cycles a tail runs in its batch of ``size`` lanes before moving into one of ``smaller``:
        ``grace_cycles`` (or ``READY_GRACE_CYCLES`` once that program is compiled) for a batch of
        up to ``GRACE_LANES`` lanes, proportionally fewer for a bigger one (2 000 cycles of a
        5 000-lane batch with 16 lanes active cost a 4 s run)."""
        pending = self._pending.get(smaller)
        ready = smaller in self._programs or (pending is not None and pending.done())
        cycles = min(self.grace_cycles, READY_GRACE_CYCLES) if ready else self.grace_cycles
        return min(cycles, max(1, cycles * GRACE_LANES // size))

    def _run_tail(self, carry: Carry, stop: int, level: int, active, smaller: int) -> Carry:
        """Run the ``active`` lanes in a batch of ``smaller`` lanes, then put them back."""
        size = int(carry.lanes.segment.shape[0])
        index = self.compiled.precision.index
        idx = np.concatenate([active, np.full(smaller - len(active), active[0])]).astype(index)
        part = self._gather(carry.lanes, put(jnp.asarray(idx), self.device))
        pad = jnp.arange(smaller) >= len(active)
        part = part._replace(segment=jnp.where(put(pad, self.device), stop, part.segment))  # padding lanes never run
        small = self._run(Carry(part, carry.traj), stop, level + 1)
        back = np.where(np.arange(smaller) < len(active), idx, size).astype(index)  # padding -> dropped
        lanes = self._scatter(carry.lanes, small.lanes, put(jnp.asarray(back), self.device))
        return Carry(lanes, small.traj)

    # -- results -------------------------------------------------------------------------------
    def curves(self, carry: Carry):
        """``J``, ``L`` ``[experiments, points]`` (means over each evaluation's episodes)."""
        lanes = carry.lanes
        n = float(self.plan.eval_episodes)
        return np.asarray(lanes.J_sum) / n, np.asarray(lanes.L_sum) / n

    def trajectories_of(self, carry: Carry) -> np.ndarray:
        """``[trajectory points, experiments recorded, episodes, samples, obs]`` (NaN-padded)."""
        return np.asarray(carry.traj)

    def lanes_of(self, carry: Carry):
        """The carry's per-lane values (:class:`~hrljax.engine.advance.Lanes`) without the lane states."""
        return carry.lanes._replace(state=None)

    def state_of(self, carry: Carry):
        """The lane states of ``carry``, as :meth:`start` takes them back."""
        return carry.lanes.state

    def placed(self, state: LaneState):
        """``state`` on this schedule's device, as :meth:`start` takes it (so that the caller
        can let the original go before the run)."""
        return put(state, self.device)

    def stripped(self, state) -> LaneState:
        """``state`` (from :meth:`state_of`) without its dataset buffers, as one tree."""
        return strip_data(state)

    def joined(self, state) -> LaneState:
        """``state`` (from :meth:`state_of`) as one tree of lanes."""
        return state


class DeviceSchedules:
    """The :class:`ScheduleRunner` interface over several devices' schedules, one per block of
    lanes (:attr:`Runner.groups`); every call runs the devices side by side, each at its own pace
    between two sync points. The carry and the state are lists, one entry per device."""

    def __init__(self, runner: Runner, schedules: Sequence[ScheduleRunner]):
        self.runner, self.schedules = runner, list(schedules)
        self.compiled, self.plan, self.n_experiments, self.record = (runner.compiled, schedules[0].plan,
                                                                     runner.n_experiments, runner.record)
        self.on_progress: Optional[Callable[[int], None]] = None

    @property
    def compile_s(self) -> float:
        """The seconds the slowest device waited for its compilers (they compile side by side)."""
        return max(s.compile_s for s in self.schedules)

    def start(self, state, segment: int = 0) -> list:
        """The devices' carries for ``state`` (one tree of every lane, or :meth:`state_of`'s list)."""
        parts = state if isinstance(state, list) else self.runner._split(state)
        return [s.start(p, segment) for s, p in zip(self.schedules, parts)]

    def compile(self, carry: list) -> float:
        before = self.compile_s
        in_parallel([lambda s=s, c=c: s.compile(c) for s, c in zip(self.schedules, carry)])
        return self.compile_s - before

    def finish_compiling(self) -> float:
        """:meth:`ScheduleRunner.finish_compiling` on every device; returns the seconds waited."""
        t0 = time.perf_counter()
        for s in self.schedules:
            s.finish_compiling()
        return time.perf_counter() - t0

    def run_to(self, carry: list, point: int) -> list:
        if self.on_progress is not None:
            progress = Progress(len(self.schedules), self.on_progress)
            for k, s in enumerate(self.schedules):
                s.on_progress = progress.callback(k)
        try:
            return in_parallel([lambda s=s, c=c: s.run_to(c, point) for s, c in zip(self.schedules, carry)])
        finally:
            for s in self.schedules:
                s.on_progress = None

    def lanes_of(self, carry: list):
        return join_lanes([s.lanes_of(c) for s, c in zip(self.schedules, carry)])

    def state_of(self, carry: list) -> list:
        return [s.state_of(c) for s, c in zip(self.schedules, carry)]

    def placed(self, state) -> list:
        return state if isinstance(state, list) else self.runner._split(state)

    def stripped(self, state) -> LaneState:
        return join_lanes([strip_data(p) for p in state]) if isinstance(state, list) else strip_data(state)

    def joined(self, state) -> LaneState:
        return join_lanes(state) if isinstance(state, list) else state

    def curves(self, carry: list):
        parts = [s.curves(c) for s, c in zip(self.schedules, carry)]
        return tuple(np.concatenate([p[i] for p in parts]) for i in (0, 1))

    def trajectories_of(self, carry: list) -> np.ndarray:
        return np.asarray(self.runner._join_recorded([s.trajectories_of(c) for s, c in zip(self.schedules, carry)], 1))
