"""Function blocks (spec §3.2): ``output = phi(*inputs)`` whenever the block is accepted."""
from __future__ import annotations

from typing import Callable

import jax
import jax.numpy as jnp

from hrljax.blocks.base import Block, BlockState, select_tree


def _output_init(fn: Callable):
    def init(key, input_specs):
        del key
        out = jax.eval_shape(fn, *input_specs)
        return BlockState(output=jnp.zeros(out.shape, out.dtype), alarm=jnp.zeros((), bool))

    return init


def _clear_output(state):
    return state._replace(output=jnp.zeros_like(state.output), alarm=jnp.zeros((), bool))


def function_block(name: str, fn: Callable, kind: str = "function", params: str = "") -> Block:
    """A block computing ``fn(*inputs)`` (the inputs in connection order).

    ``reset``: ``output <- fn(inputs)`` unconditionally. ``step``: if accepted (any alarm or env
    last), ``output <- fn(inputs)``. The alarm output is always low.
    """

    def reset(state, inputs, ctx):
        del ctx
        return state._replace(output=fn(*inputs).astype(state.output.dtype), alarm=jnp.zeros((), bool))

    def step(state, inputs, ctx):
        new = state._replace(output=fn(*inputs).astype(state.output.dtype))
        return select_tree(ctx.accept, new, state)

    return Block(
        name=name,
        kind=kind,
        init=_output_init(fn),
        begin_run=_clear_output,
        reset=reset,
        step=step,
        params=params or getattr(fn, "__name__", ""),
    )
