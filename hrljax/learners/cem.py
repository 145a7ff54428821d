"""The cross-entropy method, CEM (Rubinstein 1999; Mannor et al. 2003), over a deterministic policy's
parameters: the worked example of docs/learners.md ("Write your own learner").

Episode-based, like PGPE: theta ~ N(mu, diag(std^2)) is drawn at each own episode start and the fit
reads only ``dataset.episodes`` (the return J_i and the theta_i of each episode). With the elite
set I = the k valid episodes of largest J, k = max(1, round(elite_fraction * E)), E the episode
table's capacity (``n_episodes_per_fit`` of a control block fitting by episodes, whose fits always
see E valid episodes; with fewer valid rows the elite is the best min(k, n_episodes)):

  mu_I = mean_{i in I} theta_i,  std_I = sqrt(mean_{i in I} (theta_i - mu_I)^2)
  mu'  = alpha mu_I + (1 - alpha) mu,  std' = max(alpha std_I + (1 - alpha) std, min_std)

(alpha = ``smoothing``). A fit without any valid episode leaves (mu, std) unchanged.
"""
from __future__ import annotations

import numbers
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from hrljax.distributions import DiagGaussianRho
from hrljax.hyper import Hyper, hyper
from hrljax.learners.base import Array, Dataset, Learner, compute_dataset, policy_obs, policy_params, valid_mask
from hrljax.policies import DeterministicPolicy
from hrljax.precision import as_compute, real_dtype


class CEMState(NamedTuple):
    """``mu``, ``std`` ``[n]``: the search distribution; ``theta`` ``[n]``: the current own
    episode's parameters; ``hyper``: ``smoothing`` as data (hyper-parameter ``BLOCK.smoothing``)."""

    mu: Array
    std: Array
    theta: Array
    hyper: Hyper


def elite_mask(J: Array, mask: Array, k: int) -> Array:
    """Bool ``[E]``: the ``k`` rows with ``mask = True`` of largest ``J`` (ties: the earlier row)."""
    order = jnp.argsort(-jnp.where(mask, J, -jnp.inf))  # valid rows first, best first (stable sort)
    rank = jnp.zeros_like(order).at[order].set(jnp.arange(J.shape[0], dtype=order.dtype))
    return mask & (rank < k)


def cem(policy: DeterministicPolicy, mu, std, elite_fraction: float = 0.2, smoothing: float = 1.0,
        min_std: float = 0.0, gamma: float = 0.99) -> Learner:
    """CEM learner, episode-based (``needs_steps=False``); the update is in the module docstring.

    Args:
      policy: a :class:`~hrljax.policies.DeterministicPolicy` over flat theta ``[n_params]``.
      mu, std: the initial search distribution ``[n_params]`` (a scalar std is broadcast; > 0).
      elite_fraction: the share of the episodes kept as the elite, in (0, 1]; a Python constant,
        since it fixes the integer k.
      smoothing: alpha in (0, 1] (1: no smoothing); data, ``state.hyper["smoothing"]``, so it can
        differ between the lanes of one program (:func:`hrljax.hyper.set_hyper`).
      min_std: the floor of std' (>= 0), which keeps the search from collapsing.
      gamma: the learner's own discount factor (the control block uses it for J_i).
    """
    mu0, std0 = _check(policy, mu, std, elite_fraction, smoothing, min_std, gamma)

    def draw(s: CEMState, key: Array) -> CEMState:
        return s._replace(theta=s.mu + s.std * jax.random.normal(key, s.mu.shape, s.mu.dtype))

    def init(key: Array) -> CEMState:
        mu, std = as_compute(mu0), as_compute(std0)
        return draw(CEMState(mu, std, mu, hyper(smoothing=smoothing, positive=("smoothing",))), key)

    def apply(theta: Array, obs: Array) -> Array:
        return policy.apply(policy_params(theta), policy_obs(obs)).astype(real_dtype())

    def fit(s: CEMState, dataset: Dataset) -> CEMState:
        table = compute_dataset(dataset).episodes
        E = table.J.shape[0]
        mask = valid_mask(dataset.n_episodes, E)
        elite = elite_mask(table.J, mask, max(1, round(elite_fraction * E)))
        w = elite / jnp.maximum(jnp.sum(elite), 1).astype(s.mu.dtype)
        thetas = jnp.where(elite[:, None], table.info, 0.0)  # invalid rows may hold garbage
        mu_e = w @ thetas
        std_e = jnp.sqrt(w @ jnp.square(thetas - mu_e))
        a = s.hyper["smoothing"]
        mu, std = a * mu_e + (1 - a) * s.mu, jnp.maximum(a * std_e + (1 - a) * s.std, min_std)
        some = jnp.any(mask)
        return s._replace(mu=jnp.where(some, mu, s.mu), std=jnp.where(some, std, s.std))

    return Learner(init=init, episode_start=draw, act=lambda s, obs, key: apply(s.theta, obs), fit=fit,
                   episode_info=lambda s: s.theta, gamma=float(gamma), needs_steps=False, name="CEM",
                   act_mean=lambda s, obs: apply(s.mu, obs), learned=lambda s: DiagGaussianRho(s.mu, s.std))


def _check(policy, mu, std, elite_fraction, smoothing, min_std, gamma):
    """``(mu, std)`` of :func:`cem` as float arrays ``[n_params]``; a ValueError names the first
    invalid argument."""
    if not isinstance(policy, DeterministicPolicy):
        raise ValueError(f"cem: policy must be a DeterministicPolicy, got {type(policy).__name__}")
    mu0, std0 = np.asarray(mu, dtype=float).reshape(-1), np.asarray(std, dtype=float)
    if mu0.shape != (policy.n_params,):
        raise ValueError(f"cem: mu must have the policy's {policy.n_params} parameters, got shape {mu0.shape}")
    if std0.shape not in ((), (1,), mu0.shape):
        raise ValueError(f"cem: std must be a scalar or [{policy.n_params}], got shape {std0.shape}")
    std0 = np.broadcast_to(std0, mu0.shape)
    if not np.all(std0 > 0):
        raise ValueError(f"cem: std must be > 0, got {std0.tolist()}")
    for label, value, ok, want in (("elite_fraction", elite_fraction, lambda v: 0 < v <= 1, "in (0, 1]"),
                                   ("smoothing", smoothing, lambda v: 0 < v <= 1, "in (0, 1]"),
                                   ("min_std", min_std, lambda v: v >= 0, ">= 0"),
                                   ("gamma", gamma, lambda v: 0 <= v <= 1, "in [0, 1]")):
        if isinstance(value, bool) or not isinstance(value, numbers.Real) or not ok(value):
            raise ValueError(f"cem: {label} must be a number {want}, got {value!r}")
    return mu0, std0
