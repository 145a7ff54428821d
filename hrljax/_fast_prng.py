"""Unrolled threefry on CPU: the same bits, one fused kernel instead of a 5-trip loop.

On CPU, JAX lowers the threefry hash behind every ``split`` / ``fold_in`` / ``normal`` as a
rolled ``fori_loop`` (to save compile time), i.e. several tiny kernels per call. Inside a
``while_loop`` running millions of cycles that dominates the cost of a cycle. The unrolled
lowering JAX uses on other platforms computes the identical hash; registering it for CPU is a
pure speed change (bit-identical random numbers). If JAX's internals move, nothing is changed.
"""
from __future__ import annotations

from functools import partial


def use_unrolled_threefry_on_cpu() -> bool:
    """Register the unrolled threefry lowering for CPU; returns whether it was applied."""
    try:
        from jax._src.interpreters import mlir
        from jax._src.random import threefry2x32 as tf

        rule = mlir.lower_fun(partial(tf._threefry2x32_lowering, use_rolled_loops=False), multiple_results=True)
        mlir.register_lowering(tf.threefry2x32_p, rule, platform="cpu")
        return True
    except Exception:  # noqa: BLE001 - private API; the default lowering gives the same numbers
        return False


UNROLLED_THREEFRY = use_unrolled_threefry_on_cpu()
