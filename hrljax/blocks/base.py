"""The block interface: a block is an immutable record of pure functions.

Like optax's ``GradientTransformation``, a block closes over its static hyper-parameters and
keeps everything that changes in a state pytree. Every block state is a ``NamedTuple`` with (at
least) the fields ``output`` (the block's *last output*, a fixed-shape array) and ``alarm`` (its
*alarm output*, a bool scalar). ``None`` outputs of the original framework are zeros here.

Lifecycle (docs/semantics.md#block-lifecycle), for ONE experiment (the runner vmaps):

* ``init(key, input_specs) -> state`` once per experiment (learned parameters are created here
  and persist across runs).
* ``begin_run(state) -> state`` at the start of every learn/evaluate run (the original code's
  ``init()``: empties datasets, counters and outputs; keeps learned parameters).
* ``reset(state, inputs, ctx) -> state`` at the start of every environment episode.
* ``step(state, inputs, ctx) -> state`` once per cycle (one environment step).

Control blocks additionally split their cycle at the fit (the fit happens after the transition
is recorded and before the next action is drawn: docs/semantics.md#the-dataset-and-the-fit):
``step`` records, ``due(state)`` says whether a fit is due, ``fit(state) -> state`` fits, and
``act(state, inputs, ctx)`` draws the next action. The compiler hoists the fit out of the
per-experiment code so that it is paid only when some experiment is due (README, "How it runs
fast": the vmap trap).

Acceptance (does the block wake this cycle) is data: blocks compute ``ctx.accept`` and select
between new and old state. The compiler masks finished experiments (``ctx.active``) by
selecting the old state over every leaf except those in :class:`Buffers`; a block that owns a
dataset buffer keeps it in a :class:`Buffers` and writes it only where ``ctx.active`` holds,
one row at a time.
"""
from __future__ import annotations

from typing import Any, Callable, NamedTuple, Optional, Sequence

import jax
import jax.numpy as jnp

from hrljax.precision import real_dtype
from hrljax.rows import LaneRows

Array = jax.Array
PyTree = Any
Inputs = Sequence[Array]


class Context(NamedTuple):
    """What the graph hands a block besides its inputs, for one experiment and one cycle.

    ``alarm`` is the OR of the block's alarm sources' current alarm outputs (True when it has no
    alarm connection, as the original graph passes ``[True]``); ``reward`` is the first element
    of its reward source's last output (0 when it has none); ``accept = active & (alarm | last)``
    is the default acceptance rule (docs/semantics.md#acceptance).
    """

    reward: Array
    alarm: Array
    absorbing: Array
    last: Array
    active: Array
    key: Array
    learn: bool  # static: True in learning runs
    inner: Any = None  # blocks with inner blocks (selectors): {inner name: InnerContext}
    deterministic: Any = False  # act with the policies' means (deterministic evaluation): static False, or a bool

    @property
    def accept(self) -> Array:
        return self.active & (self.alarm | self.last)


class InnerContext(NamedTuple):
    """The reward and alarm connections of one block inside a selector, as the compiler sees them.

    Sources outside the selector are read by the compiler (``reward``, ``alarm``); sources inside
    the same selector are named (static) so the selector reads them live, in its own order:

    * ``reward``: first element of the outside reward source's output (0 if none or inside);
    * ``alarm``: OR of the outside alarm sources' alarm outputs (False if none);
    * ``reward_from``: the reward source if it is inside the same selector, else ``None``;
    * ``alarm_from``: the alarm sources inside the same selector;
    * ``has_alarm``: whether the block has any alarm connection (without one its alarm is True).
    """

    reward: Array
    alarm: Array
    reward_from: Optional[str] = None
    alarm_from: tuple = ()
    has_alarm: bool = False


class BlockState(NamedTuple):
    """State of a block with nothing but its outputs."""

    output: Array
    alarm: Array


class FitPhase(NamedTuple):
    """A point of a block's cycle where a fit may be due (see the module docstring).

    ``due(state) -> bool``; ``fit(state) -> state`` must leave every :class:`Buffers` unchanged.
    ``batched``: fit all experiments at once (vmapped, masked) instead of visiting the due ones
    one at a time — right for cheap fits that are due almost every cycle (e.g. one-step TD).
    ``views``: ``fit`` reads its :class:`Buffers` through :func:`hrljax.rows.read_rows` /
    :func:`hrljax.rows.whole`, so that visiting one experiment of a batch may give it
    :class:`~hrljax.rows.LaneRows` views of the batch's buffers instead of copies of its own.
    """

    due: Callable[[PyTree], Array]
    fit: Callable[[PyTree], PyTree]
    batched: bool = False
    views: bool = False


class SparsePhase(NamedTuple):
    """A lane function that is rarely needed: ``fn(state, inputs, ctx) -> state`` runs only in
    the cycles where ``which(state)`` holds in some experiment, and its result is kept only in
    those experiments (computed for all of them at once when it writes little, else visiting
    them one at a time: :func:`hrljax.run.sparse_due`). ``fn`` must leave every :class:`Buffers`
    unchanged."""

    which: Callable[[PyTree], Array]
    fn: Callable[[PyTree, Inputs, Context], PyTree]


def dense(phase: SparsePhase) -> Callable:
    """A :class:`SparsePhase` as an ordinary lane function (computed, then selected)."""

    def fn(state, inputs, ctx):
        return select_tree(phase.which(state), phase.fn(state, inputs, ctx), state)

    return fn


class Block(NamedTuple):
    """A block of the diagram.

    Attributes:
      name: unique name in the diagram.
      kind: family name used in messages and drawings (``"function"``, ``"control"``, ...).
      init, begin_run, reset, step: see the module docstring.
      learns: whether the block can take a reward connection (control blocks).
      due, fit, act: the fit phase of learning blocks (``None`` otherwise).
      inner: blocks contained in this one (selector lists), for checks and ordering.
      params: static description shown in drawings and errors.
      n_keys: PRNG keys the block needs per cycle: ``ctx.key`` is ``[n_keys, 2]`` (fresh every cycle
        and every reset); 0 for deterministic blocks (their ``ctx.key`` is a constant).
      phases: the cycle as a sequence of lane functions ``fn(state, inputs, ctx) -> state``
        and :class:`FitPhase` records; empty means ``(step, FitPhase(due, fit), act)`` for a
        block with a fit and ``(step,)`` otherwise. In evaluation runs fit phases are skipped.
      index_range: for blocks whose output is an integer index, the static ``(low, high)``
        bounds of the values it can take (checked against a selector's lists); else ``None``.
      lists: a selector's block lists, a tuple of tuples of blocks (``inner`` is their
        concatenation); empty for every other block.
      learned: learning blocks: ``learned(state)`` -> the learned parameters in the block's state
        (:func:`hrljax.parameters.learned_params` reads them by block name).
      dataset: learning blocks: ``dataset(state)`` -> the
        :class:`~hrljax.learners.base.Dataset` the state holds (what the next fit reads); the
        :class:`Buffers` in its state are the block's own storage.

    A block with ``inner`` blocks keeps their states in a dict field ``inner`` of its state,
    keyed by inner block name (the compiler reads inner outputs and alarms from there).
    """

    name: str
    kind: str
    init: Callable[[Array, Sequence[jax.ShapeDtypeStruct]], PyTree]
    begin_run: Callable[[PyTree], PyTree]
    reset: Callable[[PyTree, Inputs, Context], PyTree]
    step: Callable[[PyTree, Inputs, Context], PyTree]
    learns: bool = False
    due: Optional[Callable[[PyTree], Array]] = None
    fit: Optional[Callable[[PyTree], PyTree]] = None
    act: Optional[Callable[[PyTree, Inputs, Context], PyTree]] = None
    inner: tuple = ()
    params: str = ""
    phases: tuple = ()
    n_keys: int = 0
    index_range: Optional[tuple] = None
    lists: tuple = ()
    dataset: Optional[Callable[[PyTree], Any]] = None
    learned: Optional[Callable[[PyTree], PyTree]] = None


def block_phases(block: Block) -> tuple:
    """The cycle of ``block`` as lane functions and :class:`FitPhase` records."""
    if block.phases:
        return tuple(block.phases)
    if block.fit is not None:
        return (block.step, FitPhase(block.due, block.fit), block.act)
    return (block.step,)


def select_tree(pred: Array, new: PyTree, old: PyTree) -> PyTree:
    """``new`` where ``pred`` holds, else ``old``, leaf by leaf (``pred`` is a bool scalar).

    A leaf of ``new`` that *is* the leaf of ``old`` (returned untouched) is passed through, so
    callers can still tell which leaves a function wrote (see :func:`hrljax.run.reset_where`).
    """
    return jax.tree_util.tree_map(lambda n, o: o if n is o else jnp.where(pred, n, o), new, old)


class Buffers(tuple):
    """The role *buffer*: a block's dataset storage (a tuple of arrays, e.g. a control block's step
    and episode rows), large and written one masked row at a time by its owner.

    Found by type, at any depth: :func:`strip_data` takes the buffers out of a state (what a
    checkpoint or a per-lane copy needs) and :func:`restore_data` puts them back."""

    __slots__ = ()


jax.tree_util.register_pytree_node(Buffers, lambda b: (tuple(b), None), lambda _, xs: Buffers(xs))


def _is_buffers(x) -> bool:
    return isinstance(x, Buffers)


def strip_data(tree: PyTree) -> PyTree:
    """``tree`` with every :class:`Buffers` in it (at any depth) emptied."""
    return jax.tree_util.tree_map(lambda x: Buffers(()) if _is_buffers(x) else x, tree, is_leaf=_is_buffers)


def restore_data(small: PyTree, full: PyTree) -> PyTree:
    """Inverse of :func:`strip_data`: put ``full``'s :class:`Buffers` back into ``small``."""
    return jax.tree_util.tree_map(lambda s, f: f if _is_buffers(s) else s, small, full, is_leaf=_is_buffers)


def lane_views(batch: PyTree, lane: Array) -> PyTree:
    """``batch`` (leaves ``[lanes, ...]``) with every array of its :class:`Buffers` replaced by the
    :class:`~hrljax.rows.LaneRows` view of lane ``lane``: what :func:`restore_data` puts into
    one lane's state for a fit that reads its buffers in place (``FitPhase.views``)."""
    return jax.tree_util.tree_map(lambda b: Buffers(tuple(LaneRows(x, lane) for x in b)) if _is_buffers(b) else b,
                                  batch, is_leaf=_is_buffers)


def mask_inactive(active: Array, new: PyTree, old: PyTree) -> PyTree:
    """``new`` where ``active`` holds, else ``old`` — except :class:`Buffers`, taken from ``new``.

    Their owners write dataset buffers one masked row at a time, so selecting whole buffers here
    (O(buffer) work per cycle) is never needed.
    """
    return restore_data(select_tree(active, strip_data(new), strip_data(old)), new)


def identity_begin_run(state: PyTree) -> PyTree:
    return state


def flat_inputs(inputs: Inputs) -> Array:
    """Concatenate the inputs into one 1-D vector of the real dtype, in connection order
    (docs/semantics.md#blocks-outputs-and-connections)."""
    if len(inputs) == 0:
        return jnp.zeros((0,), real_dtype())
    return jnp.concatenate([jnp.ravel(x).astype(real_dtype()) for x in inputs])


def input_size(input_specs: Sequence[jax.ShapeDtypeStruct]) -> int:
    size = 0
    for spec in input_specs:
        n = 1
        for d in spec.shape:
            n *= d
        size += n
    return size


def first_element(x: Array) -> Array:
    """First element of an output as a scalar of the real dtype (how rewards are read:
    docs/semantics.md#rewards)."""
    return jnp.ravel(x)[0].astype(real_dtype())
