"""The learned parameters of a diagram's blocks, read by block name.

A block that learns says where its learned parameters are (``Block.learned``; for a control
block, its learner's ``Learner.learned``: the policy parameters, the parameter distribution's
rho, the Q weights). Hyper-parameters are another role (:mod:`hrljax.hyper`), dataset buffers a
third (:class:`~hrljax.blocks.base.Buffers`).
"""
from __future__ import annotations

import jax
import jax.numpy as jnp

from hrljax.errors import ConfigError


def learned_params(state, diagram, name: str):
    """The learned parameters of block ``name`` in ``state`` (a lane state, or a batched one: every
    leaf then has the lanes first), e.g. ``learned_params(state, dg, "low").mu``."""
    blocks = diagram.all_blocks()
    if name not in blocks:
        raise ConfigError(f"no block {name!r} in diagram {diagram.name!r}")
    block = blocks[name]
    if block.learned is None:
        raise ConfigError(f"block {name!r} ({block.kind}) learns nothing; the blocks that learn are "
                          f"{[n for n, b in blocks.items() if b.learned is not None]}")
    st = diagram.state_of(state.blocks, name)
    return jax.vmap(block.learned)(st) if jnp.ndim(state.t) > 0 else block.learned(st)


class _Slot:
    """A stand-in leaf that only knows its position: any arithmetic on it fails (see :func:`_learned_slots`)."""

    __slots__ = ("index",)

    def __init__(self, index: int):
        self.index = index


def _learned_slots(block, block_state) -> list:
    """The positions, among the leaves of ``block_state``, of block ``block``'s learned parameters.

    ``Block.learned`` is called on the state's structure with :class:`_Slot` leaves: a learned
    parameter that is a part of the state comes back as its slot; one computed from the state
    fails (or comes back as something else) and is refused."""
    leaves, treedef = jax.tree_util.tree_flatten(block_state)
    try:
        picked = block.learned(jax.tree_util.tree_unflatten(treedef, [_Slot(i) for i in range(len(leaves))]))
        slots = jax.tree_util.tree_leaves(picked)
    except Exception:  # noqa: BLE001 - reported in words below
        slots = None
    if not slots or not all(isinstance(s, _Slot) for s in slots) or len({s.index for s in slots}) != len(slots):
        raise ConfigError(f"block {block.name!r}: its learned parameters are computed from its state, not a part "
                          f"of it, so they cannot be replaced")
    return [s.index for s in slots]


def with_learned(state, diagram, name: str, params):
    """``state`` with block ``name``'s learned parameters replaced by ``params`` (the inverse of
    :func:`learned_params`: the same structure and shapes, each leaf cast to the old dtype).

    ``params`` may be traced (e.g. the argument of a function being differentiated, see
    :func:`hrljax.rollout.rollout`). A lane state takes one block's parameters, a batched one
    ``[lanes, ...]`` leaves."""
    old = learned_params(state, diagram, name)  # checks the name and that the block learns
    block = diagram.all_blocks()[name]
    st = diagram.state_of(state.blocks, name)
    old_leaves, old_def = jax.tree_util.tree_flatten(old)
    new_leaves, new_def = jax.tree_util.tree_flatten(params)
    if new_def != old_def:
        raise ConfigError(f"block {name!r}: its learned parameters have the structure {old_def}, got {new_def}")
    for o, n in zip(old_leaves, new_leaves):
        if jnp.shape(o) != jnp.shape(n):
            raise ConfigError(f"block {name!r}: a learned parameter of shape {jnp.shape(o)} was given shape "
                              f"{jnp.shape(n)}")
    leaves, treedef = jax.tree_util.tree_flatten(st)
    for i, o, n in zip(_learned_slots(block, st), old_leaves, new_leaves):
        leaves[i] = jnp.asarray(n).astype(jnp.result_type(o))
    new_st = jax.tree_util.tree_unflatten(treedef, leaves)
    return state._replace(blocks=diagram.with_state(state.blocks, name, new_st))
