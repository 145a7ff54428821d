"""gymnax environments as hrljax environments: :func:`from_gymnax`.

A gymnax environment (``gymnax.environments.environment.Environment``) already is a pair of pure
functions over explicit state and params; :func:`from_gymnax` wraps its *raw* transition
``step_env`` (never ``step``, which resets by itself when an episode ends) and ``reset_env`` in an
:class:`~hrljax.envs.base.Environment`, so the diagram's runner keeps the episode bookkeeping:

==================  =========================================================================
hrljax field        from gymnax
==================  =========================================================================
``reset``           ``reset_env(key, params)``; the observation flattened to a vector
``step``            ``step_env(key, state, action, params)``; ``absorbing`` is its
                    ``terminated`` flag, which since gymnax 1.0 never includes the time limit
                    (``step_env`` keeps the time limit out; ``step`` applies it)
``horizon``         ``params.max_steps_in_episode`` (gymnax's time limit), or ``horizon=``
``gamma``           the ``gamma=`` argument (gymnax has no discount)
``obs_shape``       ``(prod(observation_space(params).shape),)``
``action_shape``    ``Box``: its shape (``(1,)`` for a scalar box), ``action_kind="real"``;
                    ``Discrete``: ``(1,)``, ``action_kind="index"`` (the one index is handed
                    to gymnax as a scalar)
``default_params``  ``params`` (default ``env.default_params``) with numpy leaves
==================  =========================================================================

**Dtypes.** gymnax states mix Python ints, float32 and default-dtype arrays; hrljax's contract
wants the state to keep its dtypes from step to step, in the precision policy's dtypes
(:mod:`hrljax.precision`). The wrapper casts every floating leaf of the state and of the params to
the real dtype and every signed integer leaf (gymnax's ``time`` counter) to the index dtype, on the
way in and out; the observation and the reward are in the real dtype, ``absorbing`` is bool. When
the real dtype is 32-bit, gymnax's functions are traced with JAX's x64 mode off
(``jax.enable_x64(False)``), so arrays gymnax creates with default dtypes are 32-bit too: a
float32 or mixed run computes the same bits whether x64 is on or off, and the same bits as
gymnax's own loop with x64 off. A float64 run (x64 on) computes gymnax's dynamics in float64.

gymnax is an optional dependency (``pip install 'hrljax[gymnax]'``); importing hrljax never
imports it.
"""
from __future__ import annotations

import contextlib
import math
from typing import Any, Optional

import jax
import jax.numpy as jnp
import numpy as np

from hrljax.envs.base import Environment
from hrljax.envs.contract import check_env
from hrljax.errors import EnvContractError
from hrljax.precision import cast_numbers, index_dtype, real_dtype

INSTALL_HINT = "pip install 'hrljax[gymnax]' (or pip install 'gymnax>=1.0,<2')"


def import_gymnax():
    """The ``gymnax`` module, or an :class:`ImportError` saying what to install."""
    try:
        import gymnax
    except ImportError as err:
        raise ImportError(f"hrljax.envs.from_gymnax needs the optional package gymnax, which is not installed "
                          f"({err}); install it with {INSTALL_HINT}") from err
    return gymnax


def to_policy_dtypes(tree: Any) -> Any:
    """``tree`` with floating leaves in the real dtype and signed integer leaves in the index dtype
    (:func:`hrljax.precision.cast_numbers`)."""
    return cast_numbers(tree, real_dtype())


def _gymnax_width():
    """The x64 mode gymnax's functions are traced in: off when the real dtype is 32-bit."""
    return jax.enable_x64(False) if np.dtype(real_dtype()).itemsize < 8 else contextlib.nullcontext()


def _as_numpy(params: Any) -> Any:
    """``params`` with numpy leaves (Python floats become float64, exactly)."""
    return jax.tree_util.tree_map(np.asarray, params)


def _fail(name: str, what: str) -> EnvContractError:
    return EnvContractError(f"gymnax environment {name!r}: {what}")


def _action_declaration(space, name: str, spaces) -> tuple:
    """``(action_shape, action_kind, n_actions or None)`` of a gymnax action space."""
    if isinstance(space, spaces.Discrete):
        return (1,), "index", int(space.n)
    if isinstance(space, spaces.Box):
        shape = tuple(int(d) for d in space.shape)
        return (shape or (1,)), "real", None
    raise _fail(name, f"its action space is a {type(space).__name__}; from_gymnax takes a Discrete (discrete "
                      f"actions) or a Box (continuous actions) action space")


def from_gymnax(env_or_id, params: Any = None, *, gamma: float = 0.99, horizon: Optional[int] = None,
                name: Optional[str] = None, **make_kwargs) -> Environment:
    """An hrljax :class:`~hrljax.envs.base.Environment` running the gymnax environment
    ``env_or_id`` (an id for ``gymnax.make``, e.g. ``"Pendulum-v1"``, or a gymnax environment
    object) with ``params`` (default: its ``default_params``); see the module docstring.

    ``gamma``: the discount of the env's return ``J``; ``horizon``: the episode length in steps
    (default ``params.max_steps_in_episode``, gymnax's time limit; the runner ends an episode at
    ``t = horizon`` or when gymnax's ``terminated`` flag is up); ``name``: for messages (default
    ``"gymnax/<env name>"``); ``make_kwargs`` go to ``gymnax.make``. The result is checked
    against its declaration (:func:`hrljax.envs.contract.check_env`) before it is returned, so a
    gymnax env whose functions disagree with its spaces is refused here, in words.
    """
    gymnax = import_gymnax()
    from gymnax.environments import environment as gx_environment
    from gymnax.environments import spaces

    if isinstance(env_or_id, str):
        if env_or_id not in gymnax.registered_envs:
            raise ValueError(f"from_gymnax: unknown gymnax environment id {env_or_id!r}; gymnax.registered_envs "
                             f"lists the known ones, e.g. 'Pendulum-v1', 'CartPole-v1'")
        gx_env, gx_default = gymnax.make(env_or_id, **make_kwargs)
    elif isinstance(env_or_id, gx_environment.Environment):
        if make_kwargs:
            raise ValueError(f"from_gymnax: keyword arguments {sorted(make_kwargs)} are for gymnax.make and need "
                             f"an environment id, not an environment object")
        gx_env, gx_default = env_or_id, env_or_id.default_params
    else:
        raise TypeError(f"from_gymnax: env_or_id must be a gymnax environment id (a string such as 'Pendulum-v1') "
                        f"or a gymnax Environment, got {type(env_or_id).__name__}")
    params = gx_default if params is None else params
    name = name or f"gymnax/{gx_env.name}"
    if not hasattr(params, "max_steps_in_episode") and horizon is None:
        raise _fail(name, "params has no max_steps_in_episode (not gymnax EnvParams?); pass gymnax params or "
                          "horizon=")
    if horizon is None:
        horizon = params.max_steps_in_episode
    if isinstance(horizon, bool) or not isinstance(horizon, (int, np.integer)) or int(horizon) <= 0:
        raise _fail(name, f"horizon must be a positive int (default params.max_steps_in_episode), got {horizon!r}")
    if isinstance(gamma, bool) or not isinstance(gamma, (int, float, np.floating)) or not 0.0 <= gamma <= 1.0:
        raise _fail(name, f"gamma must be a real number in [0, 1] (the discount of J), got {gamma!r}")

    action_shape, action_kind, _ = _action_declaration(gx_env.action_space(params), name, spaces)
    scalar_action = action_kind == "index" or not tuple(gx_env.action_space(params).shape)
    obs_space_shape = tuple(int(d) for d in gx_env.observation_space(params).shape)
    obs_shape = (math.prod(obs_space_shape),)

    def reset(key, env_params):
        p = to_policy_dtypes(env_params)
        with _gymnax_width():
            obs, state = gx_env.reset_env(key, p)
            state = to_policy_dtypes(state)
        return jnp.reshape(obs, (-1,)).astype(real_dtype()), state

    def step(key, state, action, env_params):
        p = to_policy_dtypes(env_params)
        state = to_policy_dtypes(state)
        a = action.astype(real_dtype() if action_kind == "real" else index_dtype())
        if scalar_action:
            a = jnp.reshape(a, ())
        with _gymnax_width():
            obs, state, reward, terminated, _ = gx_env.step_env(key, state, a, p)
            state = to_policy_dtypes(state)
        return (jnp.reshape(obs, (-1,)).astype(real_dtype()), state,
                jnp.reshape(reward, ()).astype(real_dtype()), jnp.reshape(terminated, ()).astype(bool))

    env = Environment(name, reset, step, _as_numpy(params), obs_shape, action_shape, int(horizon), float(gamma),
                      action_kind)
    _check_observation_space(env, gx_env, obs_space_shape)
    check_env(env)
    return env


def _check_observation_space(env: Environment, gx_env, space_shape: tuple) -> None:
    """``reset_env``'s observation has the shape ``observation_space`` declares."""
    from hrljax.precision import cast_floats

    params = to_policy_dtypes(cast_floats(env.default_params, real_dtype()))
    try:
        with _gymnax_width():
            obs = jax.eval_shape(lambda k: gx_env.reset_env(k, params)[0], jax.random.PRNGKey(0))
    except Exception as err:  # noqa: BLE001 - reported in words, naming the env
        raise _fail(env.name, f"reset_env raised {type(err).__name__} while traced abstractly ({err}); the gymnax "
                              f"environment does not run with these params") from err
    if not hasattr(obs, "shape"):
        raise _fail(env.name, f"reset_env returns a {type(obs).__name__} observation; from_gymnax takes array "
                              f"observations only")
    if tuple(obs.shape) != space_shape:
        raise _fail(env.name, f"reset_env returns an observation of shape {tuple(obs.shape)}, but its "
                              f"observation_space declares shape {space_shape}; the gymnax environment disagrees "
                              f"with itself")
