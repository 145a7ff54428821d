"""The precision policy: the one place that decides the dtypes of a compiled diagram.

A :class:`Precision` names three dtypes:

* ``real`` — the environment's state, observations and rewards, block outputs, the features of
  function blocks, the actions sent to the env and the rows of the datasets;
* ``compute`` — what learners keep and compute: policy parameters, distributions, optimiser
  states, the policies' evaluation (``act`` as well as ``fit``, so a draw and its score agree),
  returns, baselines, gradients, the REPS dual, the weighted fits, and the episode returns of
  the datasets;
* ``index`` — counters and indices (episode and step counters, tile indices, discrete actions).

Three policies are defined: ``"float32"`` (everything 32-bit), ``"float64"`` (everything 64-bit,
as numpy computed the thesis's runs) and ``"mixed"`` (the env, block outputs and dataset rows in float32,
the learners and their policies in float64).

How a policy reaches the code: :func:`hrljax.compile_diagram` takes ``precision=`` and runs every
function of the compiled diagram inside :func:`use`, so blocks, learners, envs, policies and
distributions read the dtypes with :func:`real_dtype`, :func:`compute_dtype` and
:func:`index_dtype` while they are traced. The scope is per thread, but it is entered by the
compiled functions themselves, in whichever thread traces them (a background compile thread
included), so no caller has to set it. Outside any scope the policy is ``"float32"``.

64-bit dtypes need JAX's x64 mode, which hrljax never switches on by itself: call
``jax.config.update("jax_enable_x64", True)`` first thing in a script or notebook (before any
array is created). :func:`require_x64` raises a :class:`~hrljax.errors.PrecisionError` saying so.
A float32 policy gives the same bits with x64 on or off.
"""
from __future__ import annotations

import contextlib
import functools
import threading
from typing import Any, Callable, NamedTuple, Union

import jax
import jax.numpy as jnp
import numpy as np

from hrljax.errors import PrecisionError


class Precision(NamedTuple):
    """A precision policy (hashable, so it can be a static argument)."""

    name: str
    real: np.dtype
    compute: np.dtype
    index: np.dtype

    @property
    def needs_x64(self) -> bool:
        return any(np.dtype(d).itemsize == 8 for d in (self.real, self.compute, self.index))


FLOAT32 = Precision("float32", np.dtype(np.float32), np.dtype(np.float32), np.dtype(np.int32))
FLOAT64 = Precision("float64", np.dtype(np.float64), np.dtype(np.float64), np.dtype(np.int64))
MIXED = Precision("mixed", np.dtype(np.float32), np.dtype(np.float64), np.dtype(np.int32))

PRECISIONS = {p.name: p for p in (FLOAT32, FLOAT64, MIXED)}

# Host-side numbers exchanged between the processes of a run (hrljax.cluster), whatever the policy:
HOST_COUNT = np.dtype(np.int32)  # byte counts (JAX keeps 32 bits without x64)
HOST_INT = np.dtype(np.int64)  # counters of experiments, devices, steps
HOST_FLOAT = np.dtype(np.float64)  # seconds
PrecisionLike = Union[None, str, Precision]


def get_precision(precision: PrecisionLike) -> Precision:
    """The :class:`Precision` named by ``precision`` (``None`` is ``"float32"``)."""
    if precision is None:
        return FLOAT32
    if isinstance(precision, Precision):
        return precision
    if isinstance(precision, str) and precision in PRECISIONS:
        return PRECISIONS[precision]
    raise PrecisionError(f"unknown precision {precision!r}; choose one of {', '.join(PRECISIONS)} "
                         f"or pass a hrljax.precision.Precision")


def require_x64(precision: Precision) -> None:
    """Raise unless JAX's x64 mode is on when ``precision`` needs 64-bit dtypes."""
    if precision.needs_x64 and not jax.config.jax_enable_x64:
        raise PrecisionError(
            f"precision {precision.name!r} computes in 64 bits, but JAX's x64 mode is off; call "
            f'jax.config.update("jax_enable_x64", True) at the start of the program (before creating any array)')


_scope = threading.local()


def current() -> Precision:
    """The policy of the innermost active :func:`use` in this thread (``"float32"`` outside any)."""
    stack = getattr(_scope, "stack", None)
    return stack[-1] if stack else FLOAT32


@contextlib.contextmanager
def use(precision: PrecisionLike):
    """Trace the code inside with ``precision``'s dtypes (in this thread)."""
    p = get_precision(precision)
    require_x64(p)
    stack = getattr(_scope, "stack", None)
    if stack is None:
        stack = _scope.stack = []
    stack.append(p)
    try:
        yield p
    finally:
        stack.pop()


def within(precision: Precision, fn: Callable) -> Callable:
    """``fn`` that always runs inside ``use(precision)``, whichever thread calls it."""

    @functools.wraps(fn)
    def wrapped(*args, **kwargs):
        with use(precision):
            return fn(*args, **kwargs)

    return wrapped


def real_dtype() -> np.dtype:
    """dtype of env states, observations, block outputs, features and dataset rows."""
    return current().real


def compute_dtype() -> np.dtype:
    """dtype of learner parameters and statistics (returns, baselines, gradients, fits)."""
    return current().compute


def index_dtype() -> np.dtype:
    """dtype of counters and indices."""
    return current().index


def as_compute(x) -> jax.Array:
    """``x`` as an array of the compute dtype (how factories' initial parameters enter a trace)."""
    return jnp.asarray(x, compute_dtype())


def cast_numbers(tree: Any, floating) -> Any:
    """``tree`` with floating leaves cast to ``floating``, signed integer leaves to the index dtype
    and no leaf weakly typed (bool, unsigned and key leaves keep their dtype): what a foreign
    library's state (a gymnax env's, an evosax strategy's) becomes inside a diagram, so that its
    dtypes stay the same from one step or fit to the next."""

    def cast(x):
        x = jnp.asarray(x)
        if jnp.issubdtype(x.dtype, jnp.floating):
            return x.astype(floating)
        if jnp.issubdtype(x.dtype, jnp.signedinteger):
            return x.astype(index_dtype())
        return x.astype(x.dtype)

    return jax.tree_util.tree_map(cast, tree)


def cast_floats(tree: Any, dtype) -> Any:
    """``tree`` with every floating-point leaf cast to ``dtype`` (other leaves unchanged)."""

    def cast(x):
        x = jnp.asarray(x)
        return x.astype(dtype) if jnp.issubdtype(x.dtype, jnp.floating) else x

    return jax.tree_util.tree_map(cast, tree)
