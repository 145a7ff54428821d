"""Hyper-parameters as data: a :class:`Hyper` record inside a block's state, addressed ``BLOCK.PARAM``.

A learner or optimiser that keeps a hyper-parameter (a step size, a KL bound, an inverse
temperature) as a leaf of a :class:`Hyper` in its state, instead of closing over it as a Python
constant, lets it differ between experiment lanes of one compiled program and be differentiated:
``adaptive_step``'s ``eps``, REPS's ``eps`` and RWR's ``beta`` do. Hyper-parameters are found by
the type of their container, never by field names, at any depth of a block's state (inside a
selector's inner blocks too), so any block can have them.

Functions of a diagram's batched state (``LaneState``, every leaf ``[lanes, ...]``):

* :func:`hyper_names` — ``{"BLOCK.PARAM": (shape, dtype)}`` of a compiled diagram;
* :func:`get_hyper` — the values ``[lanes]`` of one hyper-parameter;
* :func:`set_hyper` — the state with some hyper-parameters replaced, one value for every lane
  or one per lane (hyper-parameter grids run as lanes of one program).

``optax.inject_hyperparams`` states are recognised too: their ``hyperparams`` (e.g. Adam's
``learning_rate``) are addressed the same way.
"""
from __future__ import annotations

from typing import Any, Mapping, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from hrljax.errors import ConfigError
from hrljax.precision import compute_dtype


@jax.tree_util.register_pytree_with_keys_class
class Hyper:
    """An immutable mapping ``name -> array`` of hyper-parameters, a pytree node (names static).

    ``positive``: the names whose values must be > 0 (checked by :func:`check_hyper_values`).
    """

    __slots__ = ("_values", "positive")

    def __init__(self, values: Mapping[str, Any] = (), positive: Sequence[str] = ()):
        object.__setattr__(self, "_values", dict(sorted(dict(values).items())))
        object.__setattr__(self, "positive", tuple(sorted(positive)))

    def __getitem__(self, name: str):
        return self._values[name]

    def __iter__(self):
        return iter(self._values)

    def __len__(self) -> int:
        return len(self._values)

    def items(self):
        return self._values.items()

    def replace(self, **values) -> "Hyper":
        """A copy with ``values`` replaced (each cast to the dtype and shape of the old leaf)."""
        unknown = set(values) - set(self._values)
        if unknown:
            raise KeyError(f"no hyper-parameter {sorted(unknown)[0]!r} here; there are {sorted(self._values)}")
        new = dict(self._values)
        for name, v in values.items():
            old = new[name]
            new[name] = jnp.broadcast_to(jnp.asarray(v, old.dtype), jnp.shape(old))
        return Hyper(new, self.positive)

    def __repr__(self) -> str:
        return f"Hyper({self._values!r})"

    def tree_flatten_with_keys(self):
        return [(jax.tree_util.DictKey(k), v) for k, v in self._values.items()], (tuple(self._values), self.positive)

    @classmethod
    def tree_unflatten(cls, aux, values):
        names, positive = aux
        return cls(zip(names, values), positive)


def hyper(positive: Sequence[str] = (), **values) -> Hyper:
    """A :class:`Hyper` of scalars in the compute dtype (call it where the state is created, e.g. in
    ``init``, so the precision policy in force decides the dtype); ``positive`` names those that
    must stay > 0."""
    return Hyper({k: jnp.asarray(v, compute_dtype()) for k, v in values.items()}, positive)


def _is_container(x) -> bool:
    return isinstance(x, Hyper) or _is_injected(x)


def _is_injected(x) -> bool:
    return hasattr(x, "hyperparams") and hasattr(x, "inner_state") and isinstance(x.hyperparams, dict)


def block_hyper(block_state, positive: bool = False) -> dict:
    """``{PARAM: leaf}`` of every hyper-parameter in one block's state (any depth); with
    ``positive``, ``{PARAM: must be > 0}`` instead."""
    found: dict = {}
    for node in jax.tree_util.tree_leaves(block_state, is_leaf=_is_container):
        if not _is_container(node):
            continue
        items = node.items() if isinstance(node, Hyper) else node.hyperparams.items()
        for name, leaf in items:
            if name in found:
                raise ConfigError(f"two hyper-parameters named {name!r} in one block; name them apart")
            found[name] = (name in node.positive) if positive and isinstance(node, Hyper) else (
                False if positive else leaf)
    return found


def _replace_in_block(block_state, values: dict):
    left = dict(values)

    def swap(node):
        if isinstance(node, Hyper):
            mine = {k: left.pop(k) for k in list(left) if k in node}
            return node.replace(**mine) if mine else node
        if _is_injected(node):
            hp = dict(node.hyperparams)
            for k in [k for k in list(left) if k in hp]:
                old = jnp.asarray(hp[k])
                hp[k] = jnp.broadcast_to(jnp.asarray(left.pop(k), old.dtype), old.shape)
            return node._replace(hyperparams=hp)
        return node

    return jax.tree_util.tree_map(swap, block_state, is_leaf=_is_container)


def own_state(diagram, states: dict, name: str):
    """Block ``name``'s state without the states of the blocks inside it (a selector's ``inner``:
    those are blocks of their own, addressed by their own names)."""
    st = diagram.state_of(states, name)
    return st._replace(inner={}) if diagram.all_blocks()[name].inner else st


def replace_hyper(diagram, states: dict, block: str, values: dict) -> dict:
    """``states`` with block ``block``'s hyper-parameters ``{PARAM: value}`` replaced (each value
    cast to its leaf's dtype and broadcast to its shape; values may be traced)."""
    new = _replace_in_block(own_state(diagram, states, block), values)
    if diagram.all_blocks()[block].inner:
        new = new._replace(inner=diagram.state_of(states, block).inner)
    return diagram.with_state(states, block, new)


def _split(name: str):
    block, dot, param = name.partition(".")
    if not dot or not block or not param:
        raise ConfigError(f"hyper-parameter {name!r}: write it BLOCK.PARAM (e.g. 'high.eps')")
    return block, param


def _abstract_lane(compiled):
    return jax.eval_shape(compiled.init, jax.random.PRNGKey(0))


def hyper_names(compiled, lane=None) -> dict:
    """``{"BLOCK.PARAM": jax.ShapeDtypeStruct}`` of every hyper-parameter of a compiled diagram,
    found abstractly (nothing is computed; ``lane``: its abstract lane state, if at hand)."""
    lane = _abstract_lane(compiled) if lane is None else lane
    out = {}
    for block in compiled.diagram.all_blocks():
        for param, leaf in block_hyper(own_state(compiled.diagram, lane.blocks, block)).items():
            out[f"{block}.{param}"] = jax.ShapeDtypeStruct(leaf.shape, leaf.dtype)
    return out


def check_hyper_names(compiled, names, lane=None) -> None:
    """Raise :class:`~hrljax.errors.ConfigError` naming the first of ``names`` that is no
    hyper-parameter of ``compiled`` (and listing the ones there are)."""
    known = hyper_names(compiled, lane)
    for name in names:
        block, _ = _split(name)
        if name in known:
            continue
        if block not in set(compiled.diagram.all_blocks()):
            raise ConfigError(f"hyper-parameter {name!r}: no block {block!r} in the diagram "
                              f"(hyper-parameters: {', '.join(sorted(known)) or 'none'})")
        raise ConfigError(f"hyper-parameter {name!r}: block {block!r} has no such hyper-parameter "
                          f"(it has: {', '.join(k for k in sorted(known) if k.startswith(block + '.')) or 'none'})")


def check_hyper_values(compiled, values: Mapping[str, Any]) -> None:
    """Check ``{"BLOCK.PARAM": value or values}`` against ``compiled`` (names, and > 0 where a
    hyper-parameter must be positive); raises :class:`~hrljax.errors.ConfigError`."""
    lane = _abstract_lane(compiled)
    check_hyper_names(compiled, values, lane)
    for name, v in values.items():
        block, param = _split(name)
        if block_hyper(own_state(compiled.diagram, lane.blocks, block), positive=True)[param] and not np.all(np.asarray(v) > 0):
            raise ConfigError(f"hyper-parameter {name}: must be > 0, got {np.asarray(v).tolist()}")


def get_hyper(state, diagram, name: str) -> jax.Array:
    """The values ``[lanes]`` of hyper-parameter ``name`` (``"BLOCK.PARAM"``) in a batched state."""
    block, param = _split(name)
    return _found(diagram, state.blocks, block, [param])[param]


def _found(diagram, states: dict, block: str, params) -> dict:
    """``block_hyper`` of ``block``, checked to hold every one of ``params``."""
    if diagram.owner(block) not in states:
        raise ConfigError(f"hyper-parameter {block}.{params[0]}: no block {block!r} in the diagram")
    found = block_hyper(own_state(diagram, states, block))
    for param in params:
        if param not in found:
            raise ConfigError(f"hyper-parameter {block}.{param}: block {block!r} has none named {param!r} "
                              f"(it has: {sorted(found)})")
    return found


def _by_block(values: Mapping[str, Any]) -> dict:
    """``{"BLOCK.PARAM": v}`` -> ``{BLOCK: {PARAM: v}}``."""
    by_block: dict = {}
    for name, v in values.items():
        block, param = _split(name)
        by_block.setdefault(block, {})[param] = v
    return by_block


def set_lane_hyper(state, diagram, values: Mapping[str, Any]):
    """One lane's ``state`` with hyper-parameters ``{"BLOCK.PARAM": v}`` replaced; the values may be
    traced (e.g. the argument of a function being differentiated, :func:`hrljax.rollout.rollout`)."""
    blocks = dict(state.blocks)
    for block, params in _by_block(values).items():
        _found(diagram, blocks, block, list(params))
        blocks = replace_hyper(diagram, blocks, block, params)
    return state._replace(blocks=blocks)


def set_hyper(state, diagram, values: Mapping[str, Any]):
    """``state`` (batched, ``[lanes, ...]`` leaves) with hyper-parameters replaced.

    ``values``: ``{"BLOCK.PARAM": v}`` with ``v`` a number (every lane) or an array ``[lanes]``
    (one value per lane); each is cast to the leaf's dtype.
    """
    blocks = dict(state.blocks)
    n = state.t.shape[0]
    for block, params in _by_block(values).items():
        _found(diagram, blocks, block, list(params))
        lanes = {p: np.broadcast_to(np.asarray(v), (n,)) for p, v in params.items()}
        blocks = replace_hyper(diagram, blocks, block, lanes)
    return state._replace(blocks=blocks)
