"""Functional environment interface (gymnax style, without auto-reset).

An environment is an immutable record of two pure functions plus static metadata. It is written
for **one** experiment (no batch dimension); callers ``jax.vmap`` over experiments.

* ``reset(key, params) -> (obs, state)``
* ``step(key, state, action, params) -> (obs, state, reward, absorbing)``

``step`` never resets by itself and does not count time: the runner keeps the step counter and
computes ``last = (t >= horizon) | absorbing``. ``state`` and ``params`` are pytrees
(NamedTuples of arrays), so both functions are ``jit``/``vmap`` compatible; everything that
changes the *structure* of the computation (conventions, number of sub-steps, ...) is closed over
as a static Python value when the environment is built.

**Dtypes.** ``default_params`` keeps numbers as numpy floats; :func:`hrljax.compile_diagram` casts
them to the policy's real dtype, and ``reset`` / ``step`` read :func:`hrljax.precision.real_dtype`
while they are traced: the state, observation and reward are in that dtype (``float32`` outside
any precision policy).
"""
from __future__ import annotations

from typing import Any, Callable, NamedTuple


class Environment(NamedTuple):
    """A functional environment.

    Attributes:
      name: human-readable name, e.g. ``"ship_steering/small/nautical"``.
      reset: ``reset(key, params) -> (obs, state)``.
      step: ``step(key, state, action, params) -> (obs, state, reward, absorbing)``; no
        auto-reset; ``reward`` is a scalar, ``absorbing`` a bool scalar.
      default_params: a pytree (NamedTuple) of the environment's parameters.
      obs_shape: shape of one observation (static tuple).
      action_shape: shape of one action (static tuple).
      horizon: episode horizon in env steps (static Python int).
      gamma: discount factor (static Python float).
    """

    name: str
    reset: Callable
    step: Callable
    default_params: Any
    obs_shape: tuple
    action_shape: tuple
    horizon: int
    gamma: float
