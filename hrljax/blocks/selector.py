"""The selector (multiplexer) block (docs/semantics.md#selectors): one of several block lists acts per cycle.

``selector_block(name, lists)`` holds block lists; its **first input is an integer index** ``k``
choosing the list that acts this cycle, the remaining inputs are the data handed to the lists.
Under ``vmap`` every experiment may select a different list, so — like ``lax.switch`` under
``vmap`` — every list is *computed* every cycle and the result *selected*; a list that is not
selected is masked completely: it neither acts, records nor fits (its states are kept as they
were, dataset buffers included, and its blocks' alarm outputs are forced low).

Inputs of the blocks of a list:

* the first block receives the selector's inputs after the index (``inputs[1:]``);
* every later block receives ``[output of the previous block of the list]`` (a serial chain).

The original passes the *same* inputs to every block of a list at reset (H-code) and, in a
call, the previous block's output as a bare array, which breaks a control block further down the
list — so only single-block lists ever worked there. hrljax chains the outputs
properly in reset and call alike (the T-code intent), so longer lists work; single-block lists
behave as in the original.

Reward and alarm connections of inner blocks are their own: register them on the diagram
(``dg.connect_reward("f2", "cb_left")``, ``dg.connect_alarm("cb_left", "high")``). The compiler
reads the sources outside the selector and hands them over in ``ctx.inner`` (one
:class:`~hrljax.blocks.base.InnerContext` per inner block); sources inside the same selector are
read live, in list order. A reward source must be outside the selector or earlier in the same
list (checked by the diagram).

Per list ``l`` a flag ``first[l]``: the first time list ``l`` is selected in a run (and, with
``first_fixed=True``, in each env episode) its blocks are *reset* instead of called.

* ``begin_run``: every inner ``begin_run``; ``first[:] = True``; output zeros.
* ``reset`` (env episode start): ``k = index``; reset every block of list ``k`` (chained
  inputs); ``first[k] = False``; every other list ``first[j] = True`` (``first_fixed=True``,
  the 2018-04-07 fix of the later code) or left unchanged (``first_fixed=False``, the thesis-era
  code: a list selected in an earlier episode then continues its stale own episode).
  ``output`` = last output of the last block of list ``k``.
* ``step`` (default acceptance: any alarm or env last; a selector normally has no alarm
  connection, so every cycle): for list ``k``: if ``first[k]``: reset its blocks, ``first[k] =
  False`` (no call this cycle); else call each block of the list in order, with its own reward
  and alarm. For every other list: alarms forced low. ``output`` = last output of the last
  block of list ``k``. Re-selecting a list whose control block finished its own episode works
  through that block's own ``need_reset`` (as in the original; ``first`` is not set back when
  another list is selected during a call).

The index is clipped into ``[0, n_lists)`` at run time (``lax.switch`` semantics); when the
index source's values are known statically (constants, discretisation blocks) the diagram
rejects a source that can leave that range. The selector's own alarm output is always low: wake
a higher level with the inner control blocks' alarms (inactive ones are forced low).

Fits: each phase of each inner block becomes a phase of the selector (see
:func:`hrljax.blocks.base.block_phases`); an inner :class:`~hrljax.blocks.base.FitPhase` is due
when the inner block is due *and* its list was called this cycle, and it comes before the inner
block's act phase, so an inner control block fits before it draws its next action, batched over
experiments by the runner like any control block. Nested selectors are not supported.
"""
from __future__ import annotations

from functools import partial
from typing import NamedTuple, Sequence, Union

import jax
import jax.numpy as jnp

from hrljax.blocks.base import (Block, Context, FitPhase, SparsePhase, block_phases, dense, first_element,
                                mask_inactive)
from hrljax.blocks.placeholders import PLACEHOLDER_KINDS
from hrljax.errors import DiagramError, DuplicateNameError, SelectorError, ShapeError
from hrljax.precision import index_dtype, real_dtype


class SelectorState(NamedTuple):
    output: jax.Array  # last output of the last block of the selected list
    alarm: jax.Array  # always low
    inner: dict  # inner block name -> its state
    first: jax.Array  # [n_lists] bool
    index: jax.Array  # index dtype: the list selected at the latest accepted cycle or reset
    reset_now: jax.Array  # [n_lists] bool, phase flag: list is reset this cycle
    called: jax.Array  # [n_lists] bool, phase flag: list is called this cycle


def is_index_spec(spec) -> bool:
    """Whether an input of this shape/dtype can be a selector index (one integer or bool)."""
    size = 1
    for d in spec.shape:
        size *= d
    return size == 1 and (jnp.issubdtype(spec.dtype, jnp.integer) or jnp.issubdtype(spec.dtype, jnp.bool_))


def _inner_error(selector: str, block: str, what: str, err: Exception) -> DiagramError:
    msg = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
    return ShapeError(f"block {block!r} inside selector {selector!r}: its {what} failed with the inputs the selector "
                      f"hands it ({msg}); the first block of a list receives the selector's inputs after the index, "
                      f"a later block the previous block's output")


class SelectorLists(NamedTuple):
    """The static settings of one selector, fixed when it is built; its functions receive them as
    their first argument (bound with :func:`functools.partial`)."""

    name: str
    lists: tuple  # one tuple of blocks per index value
    flat: tuple  # every inner block, list by list
    pos: dict  # inner block name -> its position in ``flat``
    key_offset: dict  # inner block name -> first row of its keys in the selector's keys
    n_keys: int
    first_fixed: bool

    @property
    def n_lists(self) -> int:
        return len(self.lists)


def selector_block(name: str, lists: Sequence[Union[Block, Sequence[Block]]], first_fixed: bool = True) -> Block:
    """A selector over ``lists`` (each a block or a sequence of blocks); see the module docstring.

    Args:
      name: the selector's name.
      lists: one entry per index value: a block, or a sequence of blocks run in order.
      first_fixed: ``True`` (default): at every env-episode reset the lists not selected are
        marked ``first`` again, so a list selected later in the episode starts fresh (the later
        code's fix). ``False``: the thesis-era behaviour (flags only reset at the run's start).
    """
    lists = _checked_lists(name, lists)
    flat = tuple(b for blist in lists for b in blist)
    names = [b.name for b in flat]
    dups = sorted({n for n in names if names.count(n) > 1})
    if dups:
        raise DuplicateNameError(f"selector {name!r}: inner block name(s) {', '.join(map(repr, dups))} used more than "
                                 f"once; every block needs a unique name")
    pos = {b.name: i for i, b in enumerate(flat)}
    key_offset, n_keys = {}, 0  # the selector's keys [n_keys, 2] are its inner blocks' keys, in order
    for b in flat:
        key_offset[b.name] = n_keys
        n_keys += b.n_keys
    sel = SelectorLists(name, lists, flat, pos, key_offset, n_keys, first_fixed)
    phases = _phases(sel)
    desc = " | ".join("[" + ", ".join(b.name for b in blist) + "]" for blist in lists)
    return Block(name=name, kind="selector", init=partial(_init, sel), begin_run=partial(_begin_run, sel),
                 reset=partial(_reset, sel), step=partial(_step, phases),
                 inner=flat, params=desc + ("" if first_fixed else " (thesis first flags)"), phases=phases,
                 n_keys=n_keys, lists=lists)


def _checked_lists(name: str, lists) -> tuple:
    """``lists`` as a tuple of non-empty block tuples; raises (naming the selector) on anything else."""
    if isinstance(lists, Block) or not isinstance(lists, (list, tuple)) or len(lists) == 0:
        raise SelectorError(f"selector {name!r}: lists must be a non-empty list of block lists, one per index value "
                            f"(got {lists!r})")
    norm = []
    for l, blist in enumerate(lists):
        blist = (blist,) if isinstance(blist, Block) else tuple(blist)
        if not blist:
            raise SelectorError(f"selector {name!r}: list {l} is empty; every list needs at least one block "
                                f"(the last block's output is the selector's output)")
        for b in blist:
            if not isinstance(b, Block):
                raise SelectorError(f"selector {name!r}: list {l} holds {b!r}, which is not a Block")
            if b.lists or b.inner:
                raise SelectorError(f"selector {name!r}: block {b.name!r} of list {l} contains blocks itself; nested "
                                    f"selectors are not supported — flatten the lists")
            if b.name in PLACEHOLDER_KINDS or b.name == name:
                raise DuplicateNameError(f"selector {name!r}: inner block name {b.name!r} is reserved; rename it")
        norm.append(blist)
    return tuple(norm)


def _index(sel: SelectorLists, inputs):
    """The selected list: the first input, clipped into ``[0, n_lists)``."""
    if len(inputs) == 0:
        raise SelectorError(f"selector {sel.name!r} has no inputs; its first input must be the list index")
    return jnp.clip(jnp.ravel(inputs[0])[0].astype(index_dtype()), 0, sel.n_lists - 1)


def _chain_inputs(sel: SelectorLists, inner: dict, inputs, l: int, j: int):
    """Inputs of block ``j`` of list ``l``: the selector's data inputs, or the previous block's output."""
    return list(inputs[1:]) if j == 0 else [inner[sel.lists[l][j - 1].name].output]


def _ctx(sel: SelectorLists, ctx: Context, inner: dict, b: Block, active) -> Context:
    """The context of inner block ``b``: its own reward and alarm (from ``ctx.inner`` or live), its keys."""
    links = (ctx.inner or {}).get(b.name)
    if links is None:
        reward, alarm = jnp.zeros((), real_dtype()), jnp.ones((), bool)
    else:
        reward = first_element(inner[links.reward_from].output) if links.reward_from else links.reward
        if links.has_alarm:
            alarm = jnp.asarray(links.alarm, bool)
            for src in links.alarm_from:
                alarm = alarm | inner[src].alarm.astype(bool)
        else:
            alarm = jnp.ones((), bool)
    off = sel.key_offset[b.name]
    return Context(reward=jnp.asarray(reward, real_dtype()), alarm=alarm, absorbing=ctx.absorbing, last=ctx.last,
                   active=active, key=ctx.key[off:off + b.n_keys], learn=ctx.learn, deterministic=ctx.deterministic)


def _selected_output(sel: SelectorLists, inner: dict, k, default):
    """The output of the last block of list ``k``."""
    out = default
    for l, blist in enumerate(sel.lists):
        out = jnp.where(k == l, inner[blist[-1].name].output, out)
    return out


def _init(sel: SelectorLists, key, input_specs):
    """Every inner block's state (chained shapes); checks the index input and the lists' outputs."""
    name, lists = sel.name, sel.lists
    if len(input_specs) == 0:
        raise SelectorError(f"selector {name!r} has no inputs; connect the list index first (then the data for "
                            f"the lists)")
    if not is_index_spec(input_specs[0]):
        spec = input_specs[0]
        raise SelectorError(f"selector {name!r}: its first input (the list index) has shape {tuple(spec.shape)} and "
                            f"dtype {jnp.dtype(spec.dtype).name}; it must be one integer or bool — connect an index "
                            f"first (a discretization_block, a constant_block(k), or a function block returning "
                            f"an integer array)")
    inner = {}
    for l, blist in enumerate(lists):
        specs = list(input_specs[1:])
        for j, b in enumerate(blist):
            try:
                st = b.init(jax.random.fold_in(key, 1 + sel.pos[b.name]), specs)
            except DiagramError:
                raise
            except Exception as err:  # noqa: BLE001 - reported in words, naming the block
                raise _inner_error(name, b.name, "initialisation", err) from None
            inner[b.name] = st
            specs = [jax.ShapeDtypeStruct(st.output.shape, st.output.dtype)]
    outs = [inner[blist[-1].name].output for blist in lists]
    for l, o in enumerate(outs[1:], start=1):
        if o.shape != outs[0].shape or o.dtype != outs[0].dtype:
            raise ShapeError(f"selector {name!r}: list 0 ends with {lists[0][-1].name!r} (output {tuple(outs[0].shape)} "
                             f"{jnp.dtype(outs[0].dtype).name}) but list {l} ends with {lists[l][-1].name!r} (output "
                             f"{tuple(o.shape)} {jnp.dtype(o.dtype).name}); every list must end with the same output "
                             f"shape and dtype")
    b0 = jnp.zeros((sel.n_lists,), bool)
    return SelectorState(jnp.zeros_like(outs[0]), jnp.zeros((), bool), inner, ~b0, jnp.zeros((), index_dtype()), b0, b0)


def _begin_run(sel: SelectorLists, state):
    """Every inner ``begin_run``; every list ``first`` again; output zeros."""
    inner = {b.name: b.begin_run(state.inner[b.name]) for b in sel.flat}
    b0 = jnp.zeros((sel.n_lists,), bool)
    return SelectorState(jnp.zeros_like(state.output), jnp.zeros((), bool), inner, ~b0, jnp.zeros_like(state.index),
                         b0, b0)


def _reset(sel: SelectorLists, state, inputs, ctx):
    """Env episode start: reset the blocks of the selected list (the others masked); see the module docstring."""
    k = _index(sel, inputs)
    on = jnp.arange(sel.n_lists, dtype=k.dtype) == k
    inner = dict(state.inner)
    for l, blist in enumerate(sel.lists):
        for j, b in enumerate(blist):
            st = inner[b.name]
            ins = _chain_inputs(sel, inner, inputs, l, j)
            try:
                new = b.reset(st, ins, _ctx(sel, ctx, inner, b, on[l] & ctx.active))
            except DiagramError:
                raise
            except Exception as err:  # noqa: BLE001
                raise _inner_error(sel.name, b.name, "reset", err) from None
            new = mask_inactive(on[l], new, st)
            inner[b.name] = new._replace(alarm=jnp.where(on[l], new.alarm, False))
    first = jnp.where(on, False, True if sel.first_fixed else state.first)
    b0 = jnp.zeros((sel.n_lists,), bool)
    return state._replace(output=_selected_output(sel, inner, k, state.output), alarm=jnp.zeros((), bool), inner=inner,
                          first=first, index=k, reset_now=b0, called=b0)


# -- the cycle, as phases ----------------------------------------------------------------------
def _phases(sel: SelectorLists) -> tuple:
    """The selector's cycle: ``pre``, every phase of every inner block (list by list), ``post``."""
    phases = [partial(_pre, sel)]
    for l, blist in enumerate(sel.lists):
        for j, b in enumerate(blist):
            with_reset = True
            for ph in block_phases(b):
                if isinstance(ph, SparsePhase):  # inside a selector: computed and selected
                    ph = dense(ph)
                if isinstance(ph, FitPhase):
                    phases.append(_fit_phase(l, b, ph))
                else:
                    phases.append(partial(_lane_phase, sel, l, j, b, ph, with_reset))
                    with_reset = False
    phases.append(partial(_post, sel))
    return tuple(phases)


def _pre(sel: SelectorLists, state, inputs, ctx):
    """Read the index; flag the selected list as reset (its ``first`` flag) or called this cycle."""
    k = _index(sel, inputs)
    on = jnp.arange(sel.n_lists, dtype=k.dtype) == k
    acc = ctx.accept
    return state._replace(
        index=jnp.where(acc, k, state.index),
        reset_now=acc & on & state.first,
        called=acc & on & ~state.first,
        first=jnp.where(acc & on, False, state.first),
    )


def _lane_phase(sel: SelectorLists, l: int, j: int, b: Block, fn, with_reset: bool, state, inputs, ctx):
    """Phase ``fn`` of block ``j`` of list ``l``, masked unless the list is called (its first phase
    resets the block first where the list is reset this cycle)."""
    inner = dict(state.inner)
    st = inner[b.name]
    ins = _chain_inputs(sel, inner, inputs, l, j)
    try:
        if with_reset:
            r = b.reset(st, ins, _ctx(sel, ctx, inner, b, state.reset_now[l] & ctx.active))
            st = mask_inactive(state.reset_now[l], r, st)
            inner[b.name] = st
        called = state.called[l]
        new = fn(st, ins, _ctx(sel, ctx, inner, b, called))
    except DiagramError:
        raise
    except Exception as err:  # noqa: BLE001
        raise _inner_error(sel.name, b.name, "cycle", err) from None
    inner[b.name] = mask_inactive(called, new, st)
    return state._replace(inner=inner)


def _fit_phase(l: int, b: Block, fp: FitPhase) -> FitPhase:
    """Inner fit phase ``fp`` of block ``b`` as a selector phase: due only where list ``l`` was called."""
    return FitPhase(partial(_inner_due, l, b.name, fp.due), partial(_inner_fit, b.name, fp.fit), fp.batched, fp.views)


def _inner_due(l: int, block: str, due, state):
    return state.called[l] & jnp.asarray(due(state.inner[block]), bool)


def _inner_fit(block: str, fit, state):
    return state._replace(inner={**state.inner, block: fit(state.inner[block])})


def _post(sel: SelectorLists, state, inputs, ctx):
    """Alarms of the lists not selected forced low; output = last output of the selected list."""
    del inputs
    acc = ctx.accept
    inner = dict(state.inner)
    for l, blist in enumerate(sel.lists):
        off = acc & (state.index != l)
        for b in blist:
            inner[b.name] = inner[b.name]._replace(alarm=jnp.where(off, False, inner[b.name].alarm))
    out = jnp.where(acc, _selected_output(sel, inner, state.index, state.output), state.output)
    b0 = jnp.zeros((sel.n_lists,), bool)
    return state._replace(output=out, inner=inner, reset_now=b0, called=b0)


def _step(phases: tuple, state, inputs, ctx):
    """The whole cycle for direct use, fits applied where due in learning runs (``lax.cond``).

    The compiler does not call this: it runs ``phases``, so that the runner batches fits."""
    for ph in phases:
        if isinstance(ph, FitPhase):
            if ctx.learn:
                state = jax.lax.cond(ph.due(state), ph.fit, lambda s: s, state)
        else:
            state = ph(state, inputs, ctx)
    return state
