"""Feature maps phi(x): small records of a static size and a pure function.

A :class:`Features` is ``(n_features, apply)`` with ``apply(x) -> phi`` mapping a 1-D state ``x``
to a 1-D feature vector of static length ``n_features``; tile codings add ``active(x)``, their
non-zero entries, which :func:`linear` uses to compute ``W @ phi(x)`` from those weights only.
Records are callable (``features(x)``), compose with ``jax.vmap`` and carry no state.

Dtypes follow the input (see :mod:`hrljax.precision`): a floating ``x`` gives features of
``x.dtype``, a non-floating one features in the policy's real dtype (:func:`float_dtype`); static
tables (tiling ranges, exponents) are kept as numpy arrays and cast where they are used, and tile
indices are computed in the policy's index dtype.
"""
from __future__ import annotations

import itertools
from typing import Callable, NamedTuple, Optional, Sequence, Union

import jax
import jax.numpy as jnp
import numpy as np

from hrljax.precision import index_dtype, real_dtype

Array = jax.Array


def float_dtype(x) -> np.dtype:
    """The dtype a feature map, policy or distribution computes in for the input ``x``: ``x``'s
    own dtype when it is a floating-point array, else the real dtype of the precision policy."""
    dt = getattr(x, "dtype", None)
    if dt is not None and jnp.issubdtype(dt, jnp.floating):
        return np.dtype(dt)
    return real_dtype()


class Features(NamedTuple):
    """A feature map ``phi: R^{d} -> R^{n_features}``.

    Attributes:
      n_features: static length of ``phi(x)``.
      apply: ``apply(x) -> phi``, ``x`` a 1-D array, ``phi`` ``[n_features]`` in
        :func:`float_dtype` of ``x``.
      active: for a sparse coding, ``active(x) -> (index [k], value [k])`` with
        ``phi(x) = sum_k value_k e_{index_k}`` (tile codings: one entry per tiling); ``None``
        otherwise. :func:`linear` uses it to read only the active weights.
    """

    n_features: int
    apply: Callable[[Array], Array]
    active: Optional[Callable] = None

    def __call__(self, x: Array) -> Array:
        return self.apply(x)


def linear(W: Array, features: Features, x: Array) -> Array:
    """``W @ phi(x)`` for ``W [rows, n_features]``.

    A sparse coding (``features.active``: ``phi = sum_k value_k e_{index_k}``) reads only its
    active columns, ``W[:, index] @ value``. For finite weights that is the same number: the
    dense product only adds zeros to it. Derivatives are the dense ones (``d/dW = g phi^T``, no
    scatter: a scatter would keep a run's loop off XLA:CPU's single-function path).
    """
    if features.active is None:
        return W @ features(x)
    index, value = features.active(x)
    return _active_columns(W, index, value)


def _dense(index: Array, value: Array, n: int) -> Array:
    """``sum_k value_k e_{index_k}`` as a length-``n`` vector."""
    return jnp.sum(jax.nn.one_hot(index, n, dtype=value.dtype) * value[:, None], axis=0)


@jax.custom_jvp
def _active_columns(W, index, value):
    return jnp.take(W, index, axis=1, mode="clip") @ value


@_active_columns.defjvp
def _active_columns_jvp(primals, tangents):
    W, index, value = primals
    dW, _, dvalue = tangents
    columns = jnp.take(W, index, axis=1, mode="clip")
    return columns @ value, dW @ _dense(index, value, W.shape[1]) + columns @ dvalue


def constant() -> Features:
    """phi(x) = [1] (the polynomial basis with no dimensions)."""

    def apply(x: Array) -> Array:
        return jnp.ones((1,), float_dtype(x))

    return Features(1, apply)


def identity(n: int) -> Features:
    """phi(x) = x, for states of exactly ``n`` components (checked at trace time)."""

    def apply(x: Array) -> Array:
        if x.shape[-1] != n:
            raise ValueError(f"identity({n}) features got a state of shape {x.shape}")
        return jnp.asarray(x, float_dtype(x))

    return Features(int(n), apply)


def select(indices: Sequence[int]) -> Features:
    """phi(x) = (x_{k_1}, ..., x_{k_m}) for the static ``indices`` k."""
    idx = np.asarray(indices, dtype=int).reshape(-1)

    def apply(x: Array) -> Array:
        return jnp.asarray(x, float_dtype(x))[jnp.asarray(idx, index_dtype())]

    return Features(int(idx.size), apply)


def tiling_ranges(low, high, n_tiles, n_tilings: int = 1):
    """Ranges ``[n_tilings, D]`` (lows, highs) of the M-2018 tiling generation.

    offset = (high - low) / (N n_t - n_t + 1); tiling i in [0, n_t) covers
    [low - (n_t - 1 - i) offset, high + i offset]. With n_t = 1 this is [low, high].
    """
    low = np.asarray(low, dtype=float).reshape(-1)
    high = np.asarray(high, dtype=float).reshape(-1)
    n = np.broadcast_to(np.asarray(n_tiles, dtype=int), low.shape)
    offset = (high - low) / (n * n_tilings - n_tilings + 1)
    i = np.arange(n_tilings)[:, None]
    lows = low[None, :] - (n_tilings - 1 - i) * offset[None, :]
    highs = high[None, :] + i * offset[None, :]
    return lows, highs


def tiling_ranges_sept2018(low, high, n_tiles, n_tilings: int = 1, uniform: bool = False):
    """Ranges ``[n_tilings, D]`` (lows, highs) of the Sept-2018 tiling generation.

    shift = 1 if ``uniform`` else 2 d + 1 for dimension d (1, 3, 5, ...);
    width = (high - low) / (N n_t - shift n_t + shift); tiling i in [0, n_t) covers
    [low - (n_t - 1 - i) width shift, high + i width]. The upper end is *not* multiplied by
    shift, so with ``uniform=False`` the tilings of a dimension d > 0 have unequal spans (as in
    the 2018 code). With ``uniform=True`` this equals :func:`tiling_ranges`.
    """
    low = np.asarray(low, dtype=float).reshape(-1)
    high = np.asarray(high, dtype=float).reshape(-1)
    n = np.broadcast_to(np.asarray(n_tiles, dtype=int), low.shape)
    shift = np.ones_like(low) if uniform else 2.0 * np.arange(low.size) + 1.0
    width = (high - low) / (n * n_tilings - shift * n_tilings + shift)
    i = np.arange(n_tilings)[:, None]
    lows = low[None, :] - (n_tilings - 1 - i) * (width * shift)[None, :]
    highs = high[None, :] + i * width[None, :]
    return lows, highs


def tilings(lows, highs, n_tiles, components: Sequence[int] | None = None) -> Features:
    """One-hot tile coding over explicit tilings.

    Tiling t covers the box ``[lows[t, i], highs[t, i])`` of the state components
    ``components`` (default: the first D) with ``n_tiles[t, i]`` tiles along dimension i
    (``n_tiles`` may be ``[D]``, shared by all tilings, or ``[n_t, D]``). For a point inside the
    box the active tile of tiling t is
    ``sum_i floor(N_ti (x_i - lo_ti)/(hi_ti - lo_ti)) prod_{j<i} N_tj`` (first dimension
    fastest); outside it, tiling t contributes an all-zero block. ``phi`` concatenates the
    tilings' one-hot blocks, ``n_features = sum_t prod_i N_ti``.

    Args:
      lows, highs: ``[n_t, D]`` (or ``[D]`` for one tiling) range ends.
      n_tiles: tiles per dimension, ``[D]`` or ``[n_t, D]`` (an int is broadcast).
      components: the state components the D dimensions read (static indices).
    """
    lows = np.atleast_2d(np.asarray(lows, dtype=float))
    highs = np.atleast_2d(np.asarray(highs, dtype=float))
    if lows.shape != highs.shape:
        raise ValueError(f"lows {lows.shape} and highs {highs.shape} must have the same shape")
    n_t, d = lows.shape
    n = np.broadcast_to(np.asarray(n_tiles, dtype=int), (n_t, d))
    if np.any(n < 1):
        raise ValueError(f"every tiling needs at least one tile per dimension, got {n_tiles}")
    if np.any(highs <= lows):
        raise ValueError("every range needs high > low")
    comps = np.arange(d) if components is None else np.asarray(components, dtype=int).reshape(-1)
    if comps.size != d:
        raise ValueError(f"components has {comps.size} entries for {d} dimensions")
    mult = np.concatenate([np.ones((n_t, 1), dtype=int), np.cumprod(n, axis=1)[:, :-1]], axis=1)
    sizes = np.prod(n, axis=1)
    offsets = np.concatenate([[0], np.cumsum(sizes)[:-1]])
    total = int(np.sum(sizes))
    widths = highs - lows  # [n_t, D], computed once on the host

    def active(x: Array):
        dt, ix = float_dtype(x), index_dtype()
        lo, hi, width, nf = (jnp.asarray(v, dt) for v in (lows, highs, widths, n))
        xs = jnp.asarray(x, dt)[jnp.asarray(comps, ix)]
        inside = jnp.all((xs >= lo) & (xs < hi), axis=-1)  # [n_t]
        comp = jnp.floor((xs - lo) * nf / width).astype(ix)
        comp = jnp.clip(comp, 0, jnp.asarray(n - 1, ix))  # float rounding just below hi
        index = jnp.asarray(offsets, ix) + jnp.sum(comp * jnp.asarray(mult, ix), axis=-1, dtype=ix)  # [n_t]
        return index, inside.astype(dt)

    def apply(x: Array) -> Array:
        return _dense(*active(x), total)

    return Features(total, apply, active)


def tiles(
    low: Sequence[float],
    high: Sequence[float],
    n_tiles: Union[int, Sequence[int]],
    n_tilings: int = 1,
    generation: str = "m2018",
    uniform: bool = False,
    components: Sequence[int] | None = None,
) -> Features:
    """One-hot tile coding over ``n_tilings`` tilings of D dims.

    For each tiling with ranges [lo_i, hi_i) and N_i tiles, if lo_i <= x_i < hi_i for all i the
    active tile is ``index = sum_i floor(N_i (x_i - lo_i)/(hi_i - lo_i)) * prod_{j<i} N_j`` (first
    dim fastest); otherwise the tiling contributes an all-zero block. Only the first D components
    of ``x`` are used (or ``components``). ``phi`` concatenates the tilings' one-hot blocks:
    ``n_features = n_tilings * prod_i N_i``.

    The tilings' ranges come from ``generation``: ``"m2018"`` (thesis era,
    :func:`tiling_ranges`) or ``"sept2018"`` (with the ``uniform`` flag,
    :func:`tiling_ranges_sept2018`). See :func:`tilings` for explicit ranges.

    Example (thesis flat agents): ``tiles([0, 0, -pi], [150, 150, pi], [5, 5, 6])`` -> 150.
    """
    if generation == "m2018":
        lows, highs = tiling_ranges(low, high, n_tiles, n_tilings)
    elif generation == "sept2018":
        lows, highs = tiling_ranges_sept2018(low, high, n_tiles, n_tilings, uniform)
    else:
        raise ValueError(f"unknown tiling generation {generation!r}; choose 'm2018' or 'sept2018'")
    d = lows.shape[1]
    return tilings(lows, highs, np.broadcast_to(np.asarray(n_tiles, dtype=int), (d,)), components)


def tabular(n_states: int) -> Features:
    """phi(x) = one_hot(int(x[0]), n_states): a tabular state held as an index (e.g. from a
    discretisation block) in a length-1 float array. An index outside ``[0, n_states)`` gives
    all zeros."""
    n_states = int(n_states)

    def apply(x: Array) -> Array:
        idx = jnp.asarray(x).reshape(-1)[0].astype(index_dtype())
        return jax.nn.one_hot(idx, n_states, dtype=float_dtype(x))

    return Features(n_states, apply)


def polynomial(degrees) -> Features:
    """Polynomial basis phi_j(x) = prod_d x_d^{k_jd}.

    ``degrees`` is an integer matrix ``[n_features, D]`` of exponents (one row per basis
    function, over the first D components of x); a row of zeros is the constant 1, an empty
    ``D = 0`` row gives the constant basis. Powers are exact repeated products (negative x fine).

    Example: ``polynomial([[0, 0], [1, 0], [0, 1], [1, 1]])`` -> (1, x_0, x_1, x_0 x_1).
    """
    deg = np.asarray(degrees, dtype=int)
    if deg.ndim == 1:
        deg = deg[None, :]
    if deg.ndim != 2 or np.any(deg < 0):
        raise ValueError(f"degrees must be a non-negative integer matrix [n_features, D], got {degrees}")
    n_f, d = deg.shape
    kmax = int(deg.max()) if deg.size else 0

    def apply(x: Array) -> Array:
        dt, ix = float_dtype(x), index_dtype()
        deg_j, cols = jnp.asarray(deg, ix), jnp.arange(d, dtype=ix)[None, :]
        xs = jnp.asarray(x, dt).reshape(-1)[:d]
        pows = [jnp.ones((d,), dt)]
        for _ in range(kmax):
            pows.append(pows[-1] * xs)
        table = jnp.stack(pows)  # [kmax + 1, D]
        if d == 0:
            return jnp.ones((n_f,), dt)
        return jnp.prod(table[deg_j, cols], axis=1)

    return Features(int(n_f), apply)


def polynomial_degrees(max_degree: int, input_size: int) -> np.ndarray:
    """All exponent rows of total degree <= ``max_degree`` over ``input_size`` dimensions, by
    increasing total degree then lexicographically decreasing exponents (constant first), as the
    ``degrees`` argument of :func:`polynomial` (the M-2018 ``PolynomialBasis.generate`` set)."""
    rows = [np.zeros(input_size, dtype=int)]
    for total in range(1, int(max_degree) + 1):
        level = []
        for combo in itertools.combinations_with_replacement(range(input_size), total):
            r = np.zeros(input_size, dtype=int)
            for c in combo:
                r[c] += 1
            level.append(r)
        rows.extend(level)
    return np.stack(rows)
