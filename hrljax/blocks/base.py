"""The block interface: a block is an immutable record of pure functions.

Like optax's ``GradientTransformation``, a block closes over its static hyper-parameters and
keeps everything that changes in a state pytree. Every block state is a ``NamedTuple`` with (at
least) the fields ``output`` (the block's *last output*, a fixed-shape array) and ``alarm`` (its
*alarm output*, a bool scalar). ``None`` outputs of the original framework are zeros here.

Lifecycle (spec §2), for ONE experiment (the runner vmaps):

* ``init(key, input_specs) -> state`` once per experiment (learned parameters are created here
  and persist across runs).
* ``begin_run(state) -> state`` at the start of every learn/evaluate run (the spec's ``init()``:
  empties datasets, counters and outputs; keeps learned parameters).
* ``reset(state, inputs, ctx) -> state`` at the start of every environment episode.
* ``step(state, inputs, ctx) -> state`` once per cycle (one environment step).

Control blocks additionally split their cycle at the fit (spec §3.10: the fit happens after the
transition is recorded and before the next action is drawn): ``step`` records, ``due(state)``
says whether a fit is due, ``fit(state) -> state`` fits, and ``act(state, inputs, ctx)`` draws
the next action. The compiler hoists the fit out of the per-experiment code so that it is paid
only when some experiment is due (design.md, "The vmap trap").

Acceptance (does the block wake this cycle) is data: blocks compute ``ctx.accept`` and select
between new and old state. The compiler masks finished experiments (``ctx.active``) by
selecting the old state over every field except ``data``; a block that owns a large ``data``
field (a dataset buffer) must itself write it only where ``ctx.active`` holds, one row at a time.
"""
from __future__ import annotations

from typing import Any, Callable, NamedTuple, Optional, Sequence

import jax
import jax.numpy as jnp

Array = jax.Array
PyTree = Any
Inputs = Sequence[Array]


class Context(NamedTuple):
    """What the graph hands a block besides its inputs, for one experiment and one cycle.

    ``alarm`` is the OR of the block's alarm sources' current alarm outputs (True when it has no
    alarm connection, as the original graph passes ``[True]``); ``reward`` is the first element
    of its reward source's last output (0 when it has none); ``accept = active & (alarm | last)``
    is the default acceptance rule of spec §2.
    """

    reward: Array
    alarm: Array
    absorbing: Array
    last: Array
    active: Array
    key: Array
    learn: bool  # static: True in learning runs

    @property
    def accept(self) -> Array:
        return self.active & (self.alarm | self.last)


class BlockState(NamedTuple):
    """State of a block with nothing but its outputs."""

    output: Array
    alarm: Array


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


def select_tree(pred: Array, new: PyTree, old: PyTree) -> PyTree:
    """``new`` where ``pred`` holds, else ``old``, leaf by leaf (``pred`` is a bool scalar)."""
    return jax.tree_util.tree_map(lambda n, o: jnp.where(pred, n, o), new, old)


def mask_inactive(active: Array, new: PyTree, old: PyTree) -> PyTree:
    """Keep ``old`` for a finished experiment, except a ``data`` field (the block masks it)."""
    if hasattr(new, "_fields") and "data" in new._fields:
        masked = select_tree(active, new._replace(data=()), old._replace(data=()))
        return masked._replace(data=new.data)
    return select_tree(active, new, old)


def identity_begin_run(state: PyTree) -> PyTree:
    return state


def flat_inputs(inputs: Inputs) -> Array:
    """Concatenate the inputs into one 1-D float32 vector (spec §1)."""
    if len(inputs) == 0:
        return jnp.zeros((0,), jnp.float32)
    return jnp.concatenate([jnp.ravel(x).astype(jnp.float32) for x in inputs])


def input_size(input_specs: Sequence[jax.ShapeDtypeStruct]) -> int:
    size = 0
    for spec in input_specs:
        n = 1
        for d in spec.shape:
            n *= d
        size += n
    return size


def first_element(x: Array) -> Array:
    """First element of an output as a float32 scalar (how rewards are read, spec §1)."""
    return jnp.ravel(x)[0].astype(jnp.float32)
