"""``split`` and ``fold_in`` of raw PRNG keys as integer arithmetic that XLA:CPU vectorises.

On the CPU, ``jax.random`` hashes with Threefry-2x32 lowered as a rolled 5-trip loop, which in a
vmapped diagram cycle costs 35 ns per lane for the one ``split`` every cycle makes. The same hash
written out here as twenty rounds of ``uint32`` adds, rotations and xors fuses into the cycle and
vectorises over the lanes (measured: 37 -> 9 ns per lane for a split, 49 -> 16 for a split and a
``fold_in``, 100 lanes, float64 diagram).

The results are the bits of ``jax.random`` with its default implementation (``threefry2x32``,
partitionable): with ``tf(k, c1, c2)`` the Threefry-2x32 hash of the counter pair ``(c1, c2)``
under key ``k = (k1, k2)``,

    fold_in(k, d)  = tf(k, 0, d)            (d < 2^32)
    split(k)[i]    = tf(k, 0, i),  i = 0, 1

whatever ``jax_threefry_partitionable`` says (a run's numbers never depend on that flag).
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

_U = np.uint32
_ROTATIONS = ((13, 15, 26, 6), (17, 29, 16, 24))
_PARITY = _U(0x1BD11BDA)


def threefry2x32(k1, k2, x1, x2):
    """Threefry-2x32 (20 rounds) of the counters ``(x1, x2)`` under the key ``(k1, k2)``,
    elementwise over broadcast ``uint32`` arrays; returns the two output words."""
    ks = (k1, k2, k1 ^ k2 ^ _PARITY)
    x1, x2 = x1 + ks[0], x2 + ks[1]
    for i in range(5):
        for r in _ROTATIONS[i % 2]:
            x1 = x1 + x2
            x2 = x1 ^ ((x2 << _U(r)) | (x2 >> _U(32 - r)))
        x1 = x1 + ks[(i + 1) % 3]
        x2 = x2 + ks[(i + 2) % 3] + _U(i + 1)
    return x1, x2


def _hash(key: jax.Array, counter) -> jax.Array:
    key = jnp.asarray(key, jnp.uint32)
    y1, y2 = threefry2x32(key[..., 0], key[..., 1], jnp.zeros((), jnp.uint32), jnp.asarray(counter, jnp.uint32))
    return jnp.stack([y1, y2], axis=-1)


def fold_in(key: jax.Array, data) -> jax.Array:
    """``jax.random.fold_in(key, data)`` of a raw key ``uint32[..., 2]`` and ``0 <= data < 2^32``."""
    return _hash(key, data)


def split(key: jax.Array) -> jax.Array:
    """``jax.random.split(key)`` (two keys, ``[..., 2, 2]``) of a raw key ``uint32[..., 2]``."""
    return jnp.stack([_hash(key, 0), _hash(key, 1)], axis=-2)
