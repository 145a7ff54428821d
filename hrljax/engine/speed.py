"""The engine's speed machinery: how a vmapped diagram cycle runs fast. Block authors need not
know it; blocks only declare their phases (``FitPhase``, ``SparsePhase``, :mod:`hrljax.blocks.base`).

A diagram cycle is written for one experiment and vmapped over the lanes (:func:`cycle`). Under
``vmap`` every branch runs in every lane, so three kinds of work are kept out of the dense path:

* **fits** (:func:`fit_due`): a control block's fit is due in a few lanes every few hundred
  cycles. The due lanes are visited one at a time in a ``while_loop`` behind ``cond(any(due))``,
  carrying only their small (non-``data``) state, so a cycle pays for the fits actually due.
  Fits that are cheap and frequent (``FitPhase.batched``) run for every lane at once instead.
* **rare phases** (:func:`sparse_due`) and **episode resets** (:func:`reset_where`): both go
  through :func:`_where`, which runs a function only in the cycles where some lane needs it,
  carries only the leaves it writes (found at trace time by :func:`_written_leaves`), and picks
  lane by lane or dense by how much it writes (:data:`DENSE_MAX_ELEMENTS`) and how many lanes
  need it.
* **recording** (:func:`append_rows`, :func:`fit_row`): fitted parameters are written by row
  updates outside the fit loop (``hrljax.rows``: no scatter, so the run's loop compiles into one
  function; README, "How it runs fast").

None of this changes a number: each lane computes exactly what the one-experiment cycle would.
"""
from __future__ import annotations

import math

import jax
import jax.numpy as jnp

from hrljax.blocks.base import lane_views, mask_inactive, restore_data, select_tree, strip_data
from hrljax.compile import LaneState
from hrljax.precision import compute_dtype, index_dtype
from hrljax.rows import set_rows


def _zero_data(batched):
    """A single-lane stand-in for the ``data`` fields (zero-size): phases never read them."""
    return jax.tree_util.tree_map(lambda x: jnp.zeros((0,) + x.shape[2:], x.dtype), batched)


def _learner_of(block_state):
    core = getattr(block_state, "core", None)
    return getattr(core, "learner", block_state)


def _write_lane(batch, i, old, new):
    """``batch`` with lane ``i`` set to ``new``, writing only the leaves that are not ``old``'s
    (the same tracer: returned untouched). One kernel less per leaf on CPU, and the slice that
    produced an untouched leaf becomes dead code."""
    return jax.tree_util.tree_map(lambda x, o, y: x if y is o else x.at[i].set(y), batch, old, new)


def visit_lanes(which, visit, carry):
    """``carry = visit(i, carry)`` for every lane ``i`` where ``which``, in increasing order.

    The ``k``-th lane is found by a binary search of the running count of ``which`` (computed
    once), not by a pass over every lane per visit: in a 10 000-lane batch, where a hundred lanes
    may end an episode in one cycle, a pass per visit made the visits cost more than the cycle.
    """
    count = jnp.cumsum(which.astype(index_dtype()))

    def body(k, carry):
        return visit(jnp.searchsorted(count, k + 1, method="scan").astype(index_dtype()), carry)

    return jax.lax.fori_loop(jnp.zeros((), index_dtype()), count[-1], body, carry)


def fit_due(lanes: LaneState, name: str, phase, row=None):
    """Fit block ``name`` in the lanes that are due; returns ``(lanes, fitted)``.

    Under vmap, a per-lane ``cond`` computes the fit in every lane at every step, and even a
    batched fit hoisted behind ``jnp.any(due)`` pays for all lanes whenever one is due. Here the
    due lanes are visited in a ``while_loop``: each iteration slices one lane out, fits it and
    writes back its (small) non-data state, so the cost is the cost of the fits actually due.
    Fits on a few steps (``phase.batched``, e.g. one-step TD) run for all lanes at once instead,
    the due ones keeping the result.

    ``row(learner_state) -> array`` asks for a record of each fit: ``fitted`` is then
    ``(rows [lanes, d], hit [lanes])``, the flattened row of every lane fitted in this call. It
    is a small buffer on purpose: a per-run history carried through the fit loop would be copied
    on every fit (measured: 14 us per cycle); :func:`append_rows` writes it outside.
    """
    bs = lanes.blocks[name]
    due = jax.vmap(phase.due)(bs)
    n = due.shape[0]
    fitted = None
    if row is not None:
        one = jax.tree_util.tree_map(lambda x: jax.ShapeDtypeStruct(x.shape[1:], x.dtype), bs)
        d = jax.eval_shape(lambda b: fit_row(row, b), one).shape[0]
        fitted = (jnp.zeros((n, d), compute_dtype()), jnp.zeros((n,), bool))
    if phase.batched:
        def fit_all(carry):
            bs, out = carry
            new = jax.vmap(phase.fit)(bs)
            if out is not None:
                out = (jnp.where(due[:, None], jax.vmap(lambda b: fit_row(row, b))(new), out[0]), due)
            return jax.vmap(mask_inactive)(due, new, bs), out

        bs, fitted = jax.lax.cond(jnp.any(due), fit_all, lambda c: c, (bs, fitted))
        return lanes._replace(blocks={**lanes.blocks, name: bs}), fitted

    def fit_one(i, carry):
        small, out = carry
        if phase.views:  # the fit reads lane i's buffers in place (slicing one out copies it)
            lane = restore_data(jax.tree_util.tree_map(lambda x: x[i], strip_data(bs)), lane_views(bs, i))
        else:
            lane = jax.tree_util.tree_map(lambda x: x[i], bs)
        new = phase.fit(lane)
        # the data buffers (read-only here) stay out of the loop and cond carries, which would
        # otherwise copy them
        small = _write_lane(small, i, strip_data(lane), strip_data(new))
        if out is not None:
            out = (out[0].at[i].set(fit_row(row, new)), out[1].at[i].set(True))
        return small, out

    def fit_all_due(carry):
        return visit_lanes(due, fit_one, carry)

    small, fitted = jax.lax.cond(jnp.any(due), fit_all_due, lambda c: c, (strip_data(bs), fitted))
    return lanes._replace(blocks={**lanes.blocks, name: restore_data(small, bs)}), fitted


def append_rows(history, count, fitted, index=()):
    """Append each fitted lane's row to its history: ``history[lane, *index, count[lane]] = row``.

    ``history`` ``[lanes, ..., max_fits, d]``; rows beyond ``max_fits`` are dropped. Returns
    ``(history, count)``.
    """
    rows, hit = fitted
    at = jnp.where(hit, count, history.shape[-2])  # out of range -> dropped
    history = set_rows(history, (jnp.arange(rows.shape[0], dtype=index_dtype()),) + tuple(index) + (at,), rows)
    return history, count + hit.astype(count.dtype)


DENSE_MAX_ELEMENTS = 64  # a rare phase writing at most this many values per lane runs densely (or compact); more: lane by lane
COMPACT_LANES = 32  # in a batch of at least COMPACT_MIN_BATCH lanes, up to this many are computed as a block
COMPACT_MIN_BATCH = 256


def compact_lanes(batch: int) -> int:
    """The block of a compact phase in a batch of ``batch`` lanes: :data:`COMPACT_LANES`, or in a
    big batch a 32nd of it rounded up to a power of two (5 000 lanes: 256), so that the block holds
    the lanes one cycle needs when episodes last 30 cycles or more (the lanes ending an episode in
    a cycle grow with the batch: a fixed block sent a 5 000-lane batch to every lane in most cycles)."""
    return max(COMPACT_LANES, 1 << max(0, batch // 32 - 1).bit_length())


def _written_leaves(fn, lane) -> list:
    """For each leaf of ``lane``, whether ``fn(lane) -> lane`` writes it (returns another value
    than the one it got), found at trace time (``lane`` may be abstract)."""
    changed = []

    def probe(lane):
        new = fn(lane)
        changed.extend(x is not old for x, old in zip(jax.tree_util.tree_leaves(new), jax.tree_util.tree_leaves(lane)))
        return 0

    jax.eval_shape(probe, lane)
    return changed


def _where(lanes: LaneState, which, fn) -> LaneState:
    """The lanes after ``fn(lane, i) -> lane`` in the lanes ``which``, unchanged elsewhere.

    Runs only in the cycles where some lane needs it (a ``cond`` / ``switch``) and carries only
    the leaves ``fn`` writes through it (the others are read, never copied), one of two ways:

    * *lane by lane*: a ``while_loop`` visits the lanes ``which``, so the cost is that of the few
      lanes that need it. Always so, in a batch of any size, when ``fn`` writes more than
      :data:`DENSE_MAX_ELEMENTS` values per lane (e.g. drawing a 150-dimensional theta), else
      when one lane needs it. (A block of 32 lanes of which a few needed such a phase cost more
      than visiting those few: flat PGPE learning, float64, 463 -> 253 ns per lane-cycle at 300
      lanes, 674 -> 389 at 10 000.)
    * *dense*, when two or more lanes need a phase that writes little: ``fn`` for every lane at
      once, kept where ``which`` (about the cost of two visits). Either way the result leaves
      the ``cond`` computed once: fused into every consumer instead, XLA would recompute a
      random draw in each.
    * *compact*, in a batch of :data:`COMPACT_MIN_BATCH` lanes or more, when between two and
      :func:`compact_lanes` lanes need a phase that writes little: those lanes are gathered into
      a block, ``fn`` runs on the block and the rows are written back. In a big batch some lane
      needs a reset in nearly every cycle; dense, that would cost a reset of every lane per cycle
      (a 10 000-lane run computed its rare phases for all lanes in every cycle).

    Measured on 100 lanes of H-PGPE evaluation: 26.5 (always lane by lane) / 17.6 (always
    dense) / 17.5 us per cycle on the small domain, 23.3 / 24.5 / 21.1 on the regular one, whose
    random env reset is dear to compute for every lane.
    """
    small = strip_data(lanes)
    zero = _zero_data(lanes)
    one = jax.tree_util.tree_map(lambda x: jax.ShapeDtypeStruct(x.shape[1:], x.dtype), small)
    lane_fn = lambda lane, i: strip_data(fn(restore_data(lane, zero), i))  # noqa: E731
    changed = _written_leaves(lambda lane: lane_fn(lane, jnp.zeros((), index_dtype())), one)
    leaves, treedef = jax.tree_util.tree_flatten(small)

    def written(tree):
        return [x for x, c in zip(jax.tree_util.tree_leaves(tree), changed) if c]

    per_lane = sum(math.prod(x.shape[1:]) for x in written(small))
    block_size = compact_lanes(which.shape[0])
    lane_index = jnp.arange(which.shape[0], dtype=index_dtype())

    def every_lane(_):
        return written(jax.vmap(lambda lane, w, i: select_tree(w, lane_fn(lane, i), lane))(small, which, lane_index))

    def lane_by_lane(_):
        def visit(i, out):
            # lane i's own values are still the original ones: read them from ``small``
            new = written(lane_fn(jax.tree_util.tree_map(lambda x: x[i], small), i))
            return [o.at[i].set(y) for o, y in zip(out, new)]

        return visit_lanes(which, visit, written(small))

    def compact(_):
        n = jnp.sum(which.astype(index_dtype()))
        # the k-th lane that needs it: the first whose running count reaches k + 1 (no scatter, unlike nonzero)
        count = jnp.cumsum(which.astype(index_dtype()))
        k = jnp.arange(1, block_size + 1, dtype=index_dtype())
        idx = jnp.searchsorted(count, jnp.minimum(k, n), method="scan").astype(index_dtype())  # spares: the last
        block = jax.tree_util.tree_map(lambda x: x[idx], small)
        new = written(jax.vmap(lane_fn)(block, idx))

        def write(k, out):  # row updates, not a scatter (see hrljax.rows)
            return [o.at[idx[k]].set(y[k]) for o, y in zip(out, new)]

        return jax.lax.fori_loop(0, n, write, written(small))

    unchanged = lambda _: written(small)  # noqa: E731
    n = jnp.sum(which.astype(index_dtype()))
    if per_lane > DENSE_MAX_ELEMENTS:  # only the lanes that need it, whatever the batch
        out = jax.lax.cond(jnp.any(which), lane_by_lane, unchanged, None)
    elif which.shape[0] >= COMPACT_MIN_BATCH:  # none / one / a block of up to block_size / every lane
        mode = jnp.where(n <= 1, n, jnp.where(n <= block_size, 2, 3))
        out = jax.lax.switch(mode, (unchanged, lane_by_lane, compact, every_lane), None)
    else:  # one lane: visit it; more: all at once (computing every lane costs about two visits)
        out = jax.lax.switch(jnp.minimum(n, 2), (unchanged, lane_by_lane, every_lane), None)
    out = iter(out)
    merged = [next(out) if c else x for x, c in zip(leaves, changed)]
    return restore_data(jax.tree_util.tree_unflatten(treedef, merged), lanes)


def sparse_due(lanes: LaneState, st, active) -> LaneState:
    """Run a rarely needed block phase (stage ``st``) only in the lanes that need it (:func:`_where`)."""
    which = active & jax.vmap(st.phase.which)(lanes.blocks[st.block])
    return _where(lanes, which, lambda lane, i: st.fn(lane, jnp.ones((), bool)))


def reset_where(lanes: LaneState, which, start) -> LaneState:
    """``start(lane, i)`` (a new episode) in the lanes ``which`` (:func:`_where`).

    Episodes end in a few lanes per cycle: a reset is computed only in the cycles where one ends,
    and lane by lane when it writes much (e.g. a 150-dimensional theta).
    """
    return _where(lanes, which, start)


def cycle(stages, lanes: LaneState, active, rows: dict = None):
    """One diagram cycle of every lane: lane stages vmapped, fit and sparse stages where due.

    ``rows``: ``{block: row_fn}`` to record after each fit (see :func:`fit_due`); returns
    ``(lanes, {block: (rows, hit)})``.
    """
    rows = rows or {}
    fitted = {}
    for st in stages:
        if st.kind == "lane":
            lanes = jax.vmap(st.fn)(lanes, active)
        elif st.kind == "sparse":
            lanes = sparse_due(lanes, st, active)
        else:
            lanes, out = fit_due(lanes, st.block, st.phase, rows.get(st.block))
            if out is not None:
                fitted[st.block] = out
    return lanes, fitted


def fit_row(fn, block_state) -> jax.Array:
    """The recorded row ``fn(learner state)`` of a fitted block, flattened, in the compute dtype."""
    return jnp.ravel(fn(_learner_of(block_state))).astype(compute_dtype())
