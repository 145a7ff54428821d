"""Whole while loops compiled as single functions on CPU (XLA's small-while-loop hoisting).

XLA:CPU's thunk runtime launches every fused kernel of a loop body separately, and a diagram
cycle is a few hundred small kernels over 100-lane arrays: the launches, not the arithmetic,
set the cost of a cycle. XLA compiles a ``while`` loop whose cost analysis accesses fewer than
``xla_cpu_small_while_loop_byte_threshold`` bytes (1 kB by default) into one function instead,
as the CPU runtime before the thunk runtime did for every program. hrljax raises the threshold
before the CPU backend starts, so that each run's loop (the cycles, the env's sub-steps, the
fits inside) becomes one function: about 1.5x the throughput (``scripts/bench.py``). Results
are reproducible either way, but some fits round differently in the last bit than on the thunk
runtime (in the thesis's chapter: all campaigns but H-PGPE and H-PI on the small domain).

A loop that contains an op this path cannot compile stays on the thunk runtime: a ``scatter``,
a custom call, or a YNNPACK fusion (XLA:CPU hands reductions over 256 or more elements to that
library). hrljax therefore writes its datasets and baseline tables with loops of in-place row
updates instead of scatters when hoisting is on (:mod:`hrljax.rows`), and compiles its runs
without YNNPACK fusions (:func:`compile_options`).

The option is set only when it can take effect and the user has not set it: before the first
JAX computation, with no ``xla_backend_extra_options`` in ``XLA_FLAGS``, and unless
``HRLJAX_XLA_FLAGS=0``.
"""
from __future__ import annotations

import functools
import os
import re
import sys
from typing import Optional

OPTION = "xla_cpu_small_while_loop_byte_threshold"
THRESHOLD = 10**15  # every loop hrljax builds: the flat agents' datasets are ~1 GB per 100 lanes


def _threshold(flags: str):
    m = re.search(OPTION + r"=(\d+)", flags)
    return int(m.group(1)) if m else None


def _backend_may_have_started() -> bool:
    """False when JAX is not imported yet (public: then no backend can exist)."""
    return "jax" in sys.modules


def configure() -> bool:
    """Add the option to ``XLA_FLAGS`` if it can still take effect; returns whether loops are hoisted."""
    flags = os.environ.get("XLA_FLAGS", "")
    theirs = _threshold(flags)
    if theirs is not None:  # the user's own setting
        return theirs >= THRESHOLD
    if os.environ.get("HRLJAX_XLA_FLAGS", "1") == "0" or "xla_backend_extra_options" in flags:
        return False
    if not _backend_may_have_started():
        os.environ["XLA_FLAGS"] = f"{flags} --xla_backend_extra_options={OPTION}={THRESHOLD}".strip()
        return True
    try:  # JAX is imported: only its private state says whether a backend exists yet
        from jax._src import xla_bridge

        if xla_bridge.backends_are_initialized():
            return False
    except Exception:  # noqa: BLE001 - private API: without it, do not touch the flags
        return False
    os.environ["XLA_FLAGS"] = f"{flags} --xla_backend_extra_options={OPTION}={THRESHOLD}".strip()
    return True


HOISTED_LOOPS = configure()


NO_YNN_FUSIONS = {"xla_cpu_experimental_ynn_fusion_type": ""}


@functools.lru_cache(maxsize=None)
def _known(option: str, value) -> bool:
    import jax

    try:
        jax.jit(lambda x: x + 1, compiler_options={option: value}).lower(1.0).compile()
        return True
    except Exception:  # noqa: BLE001 - an XLA without this option
        return False


def compile_options(platform: Optional[str] = None) -> dict:
    """The XLA options hrljax compiles its runs with on ``platform`` (default: JAX's default
    backend): on CPU, no YNNPACK fusions
    when loops are hoisted (else a flat agent's fit, reducing over 300 parameters, keeps its run
    on the thunk runtime); nothing on other platforms, when hoisting is off or when this XLA does
    not know the option."""
    if not HOISTED_LOOPS:
        return {}
    if platform is None:
        import jax

        platform = jax.default_backend()
    if platform != "cpu":
        return {}
    return {k: v for k, v in NO_YNN_FUSIONS.items() if _known(k, v)}
