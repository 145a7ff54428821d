r"""A switched integrator: a small hybrid system whose actuator reverses in one half-line.

State ``x`` (1-D, observation ``[x]``), action ``u`` (1-D, clipped to ``[-u_max, u_max]``).
One step of length ``dt``:

.. math::

    x' = \mathrm{clip}\big(x + dt\, b(x)\, u,\; -x_{max},\; x_{max}\big), \qquad
    b(x) = \begin{cases} +1 & x < 0 \quad(\text{mode } 0)\\ -1 & x \ge 0 \quad(\text{mode } 1)\end{cases}

reward ``r = -x'^2``; absorbing when ``|x'| < tol`` (the goal, reward ``-x'^2 ~ 0``). The start
is ``x_0 ~ U[x0_low, x0_high]``. No single linear law ``u = k x`` stabilises both modes (mode 0
needs ``k < 0``, mode 1 ``k > 0``), but one per mode does: the smallest example of a diagram that
switches between two controllers. ``J`` lies in ``[-x_max^2 / (1 - gamma), 0]``.

Like every hrljax environment it neither counts time nor resets itself (see
:mod:`hrljax.envs.base`). The state, observation and reward are in the real dtype of the precision
policy in force while ``reset`` / ``step`` are traced (:mod:`hrljax.precision`).
"""
from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from hrljax.envs.base import Environment
from hrljax.precision import real_dtype


class SwitchedParams(NamedTuple):
    x0_low: jax.Array
    x0_high: jax.Array


class SwitchedState(NamedTuple):
    x: jax.Array  # scalar, real dtype


def switched_integrator(horizon: int = 40, dt: float = 0.1, u_max: float = 4.0, x_max: float = 3.0,
                        tol: float = 0.02, x0_low: float = -2.0, x0_high: float = 2.0,
                        gamma: float = 0.99) -> Environment:
    """The switched integrator above; ``default_params`` holds the start range (change it per
    run with ``env.default_params._replace(x0_low=..., x0_high=...)``)."""
    dt, u_max, x_max, tol = float(dt), float(u_max), float(x_max), float(tol)

    def reset(key, params):
        real = real_dtype()
        x = jax.random.uniform(key, (), real, jnp.asarray(params.x0_low, real), jnp.asarray(params.x0_high, real))
        return jnp.reshape(x, (1,)), SwitchedState(x)

    def step(key, state, action, params):
        del key, params
        real = real_dtype()
        u = jnp.clip(jnp.ravel(action)[0].astype(real), -u_max, u_max)
        b = jnp.where(state.x < 0.0, 1.0, -1.0).astype(real)
        x = jnp.clip(state.x + dt * b * u, -x_max, x_max)
        return jnp.reshape(x, (1,)), SwitchedState(x), -jnp.square(x), jnp.abs(x) < tol

    params = SwitchedParams(np.asarray(x0_low, dtype=float), np.asarray(x0_high, dtype=float))
    return Environment("switched_integrator", reset, step, params, (1,), (1,), int(horizon), float(gamma))
