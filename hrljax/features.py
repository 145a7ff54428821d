"""Feature maps phi(x): small records of a static size and a pure function (spec §9.1).

A :class:`Features` is ``(n_features, apply)`` with ``apply(x) -> phi`` mapping a 1-D float32
state ``x`` to a 1-D float32 feature vector of static length ``n_features``. Records are callable
(``features(x)``), compose with ``jax.vmap`` and carry no state.
"""
from __future__ import annotations

from typing import Callable, NamedTuple, Sequence, Union

import jax
import jax.numpy as jnp
import numpy as np

Array = jax.Array


class Features(NamedTuple):
    """A feature map ``phi: R^{d} -> R^{n_features}``.

    Attributes:
      n_features: static length of ``phi(x)``.
      apply: ``apply(x) -> phi``, ``x`` a 1-D array, ``phi`` float32 ``[n_features]``.
    """

    n_features: int
    apply: Callable[[Array], Array]

    def __call__(self, x: Array) -> Array:
        return self.apply(x)


def constant() -> Features:
    """phi(x) = [1] (the polynomial basis with no dimensions)."""

    def apply(x: Array) -> Array:
        del x
        return jnp.ones((1,), jnp.float32)

    return Features(1, apply)


def identity(n: int) -> Features:
    """phi(x) = x, for states of exactly ``n`` components (checked at trace time)."""

    def apply(x: Array) -> Array:
        if x.shape[-1] != n:
            raise ValueError(f"identity({n}) features got a state of shape {x.shape}")
        return jnp.asarray(x, jnp.float32)

    return Features(int(n), apply)


def select(indices: Sequence[int]) -> Features:
    """phi(x) = (x_{k_1}, ..., x_{k_m}) for the static ``indices`` k."""
    idx = np.asarray(indices, dtype=np.int32).reshape(-1)

    def apply(x: Array) -> Array:
        return jnp.asarray(x, jnp.float32)[idx]

    return Features(int(idx.size), apply)


def tiling_ranges(low, high, n_tiles, n_tilings: int = 1):
    """Ranges ``[n_tilings, D]`` (lows, highs) of the M-2018 tiling generation (spec §9.1).

    offset = (high - low) / (N n_t - n_t + 1); tiling i in [0, n_t) covers
    [low - (n_t - 1 - i) offset, high + i offset]. With n_t = 1 this is [low, high].
    """
    low = np.asarray(low, np.float64).reshape(-1)
    high = np.asarray(high, np.float64).reshape(-1)
    n = np.broadcast_to(np.asarray(n_tiles, np.int64), low.shape)
    offset = (high - low) / (n * n_tilings - n_tilings + 1)
    i = np.arange(n_tilings)[:, None]
    lows = low[None, :] - (n_tilings - 1 - i) * offset[None, :]
    highs = high[None, :] + i * offset[None, :]
    return lows, highs


def tiles(
    low: Sequence[float],
    high: Sequence[float],
    n_tiles: Union[int, Sequence[int]],
    n_tilings: int = 1,
) -> Features:
    """One-hot tile coding over ``n_tilings`` tilings of D dims (spec §9.1, M-2018 generation).

    For each tiling with ranges [lo_i, hi_i) and N_i tiles, if lo_i <= x_i < hi_i for all i the
    active tile is ``index = sum_i floor(N_i (x_i - lo_i)/(hi_i - lo_i)) * prod_{j<i} N_j`` (first
    dim fastest); otherwise the tiling contributes an all-zero block. Only the first D components
    of ``x`` are used. ``phi`` concatenates the tilings' one-hot blocks:
    ``n_features = n_tilings * prod_i N_i``.

    Example (thesis flat agents): ``tiles([0, 0, -pi], [150, 150, pi], [5, 5, 6])`` -> 150.
    """
    lows, highs = tiling_ranges(low, high, n_tiles, n_tilings)
    d = lows.shape[1]
    n = np.broadcast_to(np.asarray(n_tiles, np.int64), (d,)).astype(np.int32)
    mult = np.concatenate([[1], np.cumprod(n)[:-1]]).astype(np.int32)
    size = int(np.prod(n))

    lo32 = jnp.asarray(lows, jnp.float32)  # [n_t, D]
    hi32 = jnp.asarray(highs, jnp.float32)
    width32 = jnp.asarray(highs - lows, jnp.float32)
    n32 = jnp.asarray(n, jnp.float32)

    def apply(x: Array) -> Array:
        xs = jnp.asarray(x, jnp.float32)[:d]
        inside = jnp.all((xs >= lo32) & (xs < hi32), axis=-1)  # [n_t]
        comp = jnp.floor((xs - lo32) * n32 / width32).astype(jnp.int32)
        comp = jnp.clip(comp, 0, jnp.asarray(n - 1))  # float rounding just below hi
        index = jnp.sum(comp * jnp.asarray(mult), axis=-1)  # [n_t]
        onehot = jax.nn.one_hot(index, size, dtype=jnp.float32)
        onehot = onehot * inside[:, None].astype(jnp.float32)
        return onehot.reshape(-1)

    return Features(int(n_tilings) * size, apply)
