"""``sin`` and ``cos`` as polynomials that XLA:CPU vectorises over a batch of lanes.

XLA:CPU computes ``jnp.sin`` / ``jnp.cos`` by calling the C library once per element (``sincos``
in glibc, 10-25 ns a call in float64), so in a vmapped ship-steering diagram half of every cycle
went into those calls. Here the same functions are written as elementwise arithmetic, which
XLA fuses and LLVM vectorises (a few ns per element).

The method is the classic one of fdlibm / musl:

1. reduce ``x = n pi/2 + r``, ``|r| <= pi/4``, with ``n = round(2x/pi)`` and pi/2 split into
   two 33-bit parts (each ``n * part`` exact) and a rest, ``r`` carried as a head and a tail;
2. ``sin r = r + r^3 (S1 + r^2 P(r^2))`` and ``cos r = 1 - r^2/2 + r^4 Q(r^2)``, minimax
   polynomials on ``[-pi/4, pi/4]``;
3. pick ``(sin, cos)`` of ``x`` from ``n mod 4``: ``(s, c), (c, -s), (-s, -c), (-c, s)``.

Only float64 takes this path: within 0.8 ulp of the exact value for ``|x| <=
REDUCTION_LIMIT`` (1.6e6, where the reduction stops being exact; tested against extended
precision, close to multiples of pi/2 too), and equal to the C library's result in 97 % of
arguments. Beyond it, and for NaN and inf, the result is NaN: these functions are for angles
(the ship's heading is wrapped onto ``(-pi, pi]``), and a fallback to the C library would cost
its call on every element. Measured on this project's CPU: 3.6 ns per element for the pair
against 16 ns for ``jnp.sin`` and ``jnp.cos``. Other dtypes use ``jnp.sin`` / ``jnp.cos`` as
they are: in float32 a reduction by pi/2 without a wider type loses the bits that arguments
close to a multiple of pi/2 need.
"""
from __future__ import annotations

from typing import Tuple

import jax.numpy as jnp
import numpy as np

Array = jnp.ndarray

REDUCTION_LIMIT = 2.0 ** 19 * np.pi  # |n| < 2^20: every n * (33-bit part of pi/2) is exact

# fdlibm's split of pi/2 (two parts of 33 bits, then the rest) and 2/pi
_INV_PIO2 = 6.36619772367581382433e-01
_PIO2 = (1.57079632673412561417e+00, 6.07710050630396597660e-11, 2.02226624879595063154e-21)
# fdlibm's minimax polynomials on [-pi/4, pi/4]
_S = (-1.66666666666666324348e-01, 8.33333333332248946124e-03, -1.98412698298579493134e-04,
      2.75573137070700676789e-06, -2.50507602534068634195e-08, 1.58969099521155010221e-10)
_C = (4.16666666666666019037e-02, -1.38888888888741095749e-03, 2.48015872894767294178e-05,
      -2.75573143513906633035e-07, 2.08757232129817482790e-09, -1.13596475577881948265e-11)


def _reduce64(x: Array, n: Array) -> Tuple[Array, Array]:
    """``x - n pi/2`` as ``head + tail``: fdlibm's first round (exact), then its second (the next
    33 bits of pi/2, the subtraction's rounding error carried in the tail: good to 118 bits)."""
    p1, p2, p2t = _PIO2
    t = x - n * p1
    w = n * p2
    r = t - w
    w = n * p2t - ((t - r) - w)
    head = r - w
    return head, (r - head) - w


def _kernels64(x: Array, y: Array) -> Tuple[Array, Array]:
    """``(sin, cos)`` of ``x + y``, ``|x| <= pi/4``, ``|y|`` below half an ulp of ``x``."""
    s1, s2, s3, s4, s5, s6 = _S
    c1, c2, c3, c4, c5, c6 = _C
    z = x * x
    w = z * z
    v = z * x
    r = s2 + z * (s3 + z * s4) + z * w * (s5 + z * s6)
    sin = x - ((z * (0.5 * y - v * r) - y) - v * s1)
    rc = z * (c1 + z * (c2 + z * c3)) + w * w * (c4 + z * (c5 + z * c6))
    hz = 0.5 * z
    one_minus = 1.0 - hz
    cos = one_minus + (((1.0 - one_minus) - hz) + (z * rc - x * y))
    return sin, cos


def sin_cos(x) -> Tuple[Array, Array]:
    """``(sin x, cos x)`` elementwise: float64 by the polynomials above (NaN where
    ``|x| > REDUCTION_LIMIT``), any other dtype by ``jnp.sin`` / ``jnp.cos``."""
    x = jnp.asarray(x)
    if x.dtype != jnp.float64:
        return jnp.sin(x), jnp.cos(x)
    n = jnp.round(x * _INV_PIO2)
    s, c = _kernels64(*_reduce64(x, n))
    m = n - 4.0 * jnp.floor(n * 0.25)  # n mod 4, as a float
    odd = (m == 1.0) | (m == 3.0)
    sin = jnp.where(odd, c, s)
    cos = jnp.where(odd, s, c)
    sin = jnp.where(m >= 2.0, -sin, sin)
    cos = jnp.where((m == 1.0) | (m == 2.0), -cos, cos)
    sin = jnp.where(x == 0.0, x, sin)  # the reduction turns -0 into +0
    inside = jnp.abs(x) <= REDUCTION_LIMIT
    return jnp.where(inside, sin, jnp.nan), jnp.where(inside, cos, jnp.nan)


def sin(x) -> Array:
    """``sin x`` elementwise (:func:`sin_cos`)."""
    return sin_cos(x)[0]


def cos(x) -> Array:
    """``cos x`` elementwise (:func:`sin_cos`)."""
    return sin_cos(x)[1]
