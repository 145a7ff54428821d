"""Row writes into fixed-capacity buffers: ``buf[i] = row``, ``table[idx] += values`` and
``buf[i_k, j_k, ...] = values_k``; and row reads from one lane of a batch of buffers, in place
(:class:`LaneRows`).

All drop a write whose index is past the end, like ``x.at[...].set(..., mode="drop")`` /
``.add``, and give the same bits (hrljax never passes negative indices, which ``.at`` would
count from the end). Which ops they lower to depends on :data:`hrljax._xla_flags.HOISTED_LOOPS`:

* hoisting on: a loop of in-place ``dynamic_update_slice`` row updates, never a ``scatter``
  (:func:`set_row` under ``vmap`` too: a ``custom_vmap`` rule loops over the lanes). XLA:CPU
  compiles a loop with no scatter in it into one function, where these loops cost a few machine
  instructions per row;
* hoisting off: a ``scatter``, the right op for the thunk runtime, where every loop trip would
  launch its own kernels.
"""
from __future__ import annotations

from typing import NamedTuple, Union

import jax
import jax.numpy as jnp

from hrljax._xla_flags import HOISTED_LOOPS
from hrljax.precision import index_dtype


def _update(table, index: tuple, value, add: bool):
    """``table[index]`` set to (or incremented by) ``value``, where ``index`` picks one row of the
    leading axes; unchanged if any index is out of range."""
    ok = jnp.ones((), bool)
    start = []
    for j, n in zip(index, table.shape):
        ok = ok & (j >= 0) & (j < n)
        start.append(jnp.clip(j, 0, n - 1).astype(index_dtype()))  # dynamic_slice wants one index dtype
    start = tuple(start) + (jnp.zeros((), index_dtype()),) * (table.ndim - len(index))
    size = (1,) * len(index) + table.shape[len(index):]
    old = jax.lax.dynamic_slice(table, start, size)
    value = jnp.reshape(value, size).astype(table.dtype)
    return jax.lax.dynamic_update_slice(table, jnp.where(ok, old + value if add else value, old), start)


def _batched(axis_size, in_batched, args):
    return [x if b else jnp.broadcast_to(x, (axis_size,) + jnp.shape(x)) for x, b in zip(args, in_batched)]


@jax.custom_batching.custom_vmap
def _set_row_loop(buf, i, row):
    return _update(buf, (i,), row, add=False)


@_set_row_loop.def_vmap
def _set_row_lanes(axis_size, in_batched, buf, i, row):
    buf, i, row = _batched(axis_size, in_batched, (buf, i, row))
    out = jax.lax.fori_loop(0, axis_size, lambda b, t: _update(t, (b, i[b]), row[b], add=False), buf)
    return out, True


def _add_rows_loop(table, idx, values):
    # no custom_vmap rule: fits run one lane at a time, and this stays differentiable
    return jax.lax.fori_loop(0, idx.shape[0], lambda k, t: _update(t, (idx[k],), values[k], add=True), table)


def set_row(buf: jax.Array, i, row: jax.Array) -> jax.Array:
    """``buf`` with ``buf[i] = row`` (``0 <= i``), unchanged if ``i >= len(buf)``."""
    i = jnp.asarray(i, index_dtype())
    if HOISTED_LOOPS:
        return _set_row_loop(buf, i, jnp.asarray(row, buf.dtype))
    return buf.at[i].set(row, mode="drop")


def add_rows(table: jax.Array, idx: jax.Array, values: jax.Array) -> jax.Array:
    """``table`` with ``table[idx[k]] += values[k]`` for every ``k`` in order; ``idx[k] >= len(table)`` dropped."""
    idx = jnp.asarray(idx, index_dtype())
    if HOISTED_LOOPS:
        return _add_rows_loop(table, idx, jnp.asarray(values, table.dtype))
    return table.at[idx].add(values, mode="drop")


def set_rows(buf: jax.Array, index: tuple, values: jax.Array) -> jax.Array:
    """``buf`` with ``buf[index[0][k], index[1][k], ...] = values[k]`` for every ``k``; a write
    with an index past its axis's end is dropped. ``index``: non-negative int arrays ``[n]`` (or
    scalars)."""
    n = values.shape[0]
    index = tuple(jnp.broadcast_to(jnp.asarray(i, index_dtype()), (n,)) for i in index)
    if HOISTED_LOOPS:
        values = jnp.asarray(values, buf.dtype)
        return jax.lax.fori_loop(0, n, lambda k, b: _update(b, tuple(i[k] for i in index), values[k], add=False), buf)
    return buf.at[index].set(values, mode="drop")


class LaneRows(NamedTuple):
    """Lane ``lane`` of a batch of buffers ``batch`` ``[lanes, capacity, ...]``, read in place.

    What a fit visiting one lane of a batch reads its dataset from: slicing the lane out of the
    batch copies the whole buffer (a flat agent's 200 000 rows, 19 MB, at every fit), reading
    rows through the view (:func:`read_rows`) copies only the rows read.
    """

    batch: jax.Array
    lane: jax.Array


Rows = Union[jax.Array, LaneRows]


def read_rows(buf: Rows, start, size: int) -> jax.Array:
    """Rows ``[start, start + size)`` of ``buf`` (an array ``[capacity, ...]`` or a
    :class:`LaneRows`); ``start`` may be traced, ``size`` is static."""
    if not isinstance(buf, LaneRows):
        return jax.lax.dynamic_slice_in_dim(buf, start, size)
    start = jnp.asarray(start, index_dtype())
    zero = jnp.zeros((), index_dtype())
    at = (jnp.asarray(buf.lane, index_dtype()), start) + (zero,) * (buf.batch.ndim - 2)
    return jax.lax.dynamic_slice(buf.batch, at, (1, size) + buf.batch.shape[2:])[0]


def whole(buf: Rows) -> jax.Array:
    """``buf`` as an array: a :class:`LaneRows` is sliced out of its batch (a copy, where it is used)."""
    return buf.batch[buf.lane] if isinstance(buf, LaneRows) else buf

