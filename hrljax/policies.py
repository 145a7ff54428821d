"""Parametric policies as records of pure functions (spec §9.3).

* :class:`Policy` — stochastic, differentiable in its parameter pytree (for policy gradients):
  ``init() -> params``, ``sample(params, obs, key) -> action``,
  ``log_prob(params, obs, action) -> scalar``, ``mean(params, obs) -> action``.
* :class:`DeterministicPolicy` — ``apply(theta, obs) -> action`` with theta a flat float32
  vector of static length ``n_params`` (what the BBO parameter distributions sample).

Policies apply their own feature map to the 1-D observation.
"""
from __future__ import annotations

import math
from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp

from hrljax.features import Features

Array = jax.Array


class Policy(NamedTuple):
    """A stochastic policy pi_params(a | s)."""

    init: Callable[[], object]
    sample: Callable[[object, Array, Array], Array]
    log_prob: Callable[[object, Array, Array], Array]
    mean: Callable[[object, Array], Array]


class DeterministicPolicy(NamedTuple):
    """A deterministic policy a = f_theta(s), theta flat float32 ``[n_params]``."""

    n_params: int
    apply: Callable[[Array, Array], Array]


class GaussianParams(NamedTuple):
    """Parameters of :func:`diag_gaussian`: mean weights and (signed) standard deviations."""

    W: Array  # [action_dim, n_features]
    std: Array  # [action_dim]


def diag_gaussian(features: Features, mean_weights, std) -> Policy:
    """Diagonal Gaussian policy a ~ N(W phi(s), diag(std^2)) (spec §9.3).

    Parameters ``GaussianParams(W [da, nf], std [da])``; std is stored directly and may become
    negative, only std^2 enters the density:

      log pi(a|s) = -1/2 sum_j [(a_j - mu_j)^2 / std_j^2 + log std_j^2 + log 2 pi],  mu = W phi(s)
      d/dW log pi = diag(1/std^2) (a - mu) phi(s)^T
      d/dstd_j log pi = -1/std_j + (a_j - mu_j)^2 / std_j^3

    Args:
      features: the feature map phi.
      mean_weights: initial W, shape ``[action_dim, n_features]``.
      std: initial std, shape ``[action_dim]`` (a scalar is broadcast).
    """
    W0 = jnp.asarray(mean_weights, jnp.float32)
    if W0.ndim != 2 or W0.shape[1] != features.n_features:
        raise ValueError(
            f"mean_weights must be [action_dim, {features.n_features}], got {W0.shape}")
    std0 = jnp.broadcast_to(jnp.asarray(std, jnp.float32), (W0.shape[0],))
    action_dim = W0.shape[0]

    def init() -> GaussianParams:
        return GaussianParams(W0, std0)

    def mean(params: GaussianParams, obs: Array) -> Array:
        return params.W @ features(obs)

    def sample(params: GaussianParams, obs: Array, key: Array) -> Array:
        eps = jax.random.normal(key, (action_dim,), jnp.float32)
        return mean(params, obs) + params.std * eps

    def log_prob(params: GaussianParams, obs: Array, action: Array) -> Array:
        var = jnp.square(params.std)
        diff = jnp.asarray(action, jnp.float32) - mean(params, obs)
        return -0.5 * jnp.sum(jnp.square(diff) / var + jnp.log(var) + math.log(2.0 * math.pi))

    return Policy(init=init, sample=sample, log_prob=log_prob, mean=mean)


def deterministic_linear(features: Features, action_dim: int) -> DeterministicPolicy:
    """a = W phi(s), W = theta reshaped row-major to ``[action_dim, n_features]``.

    ``n_params = action_dim * n_features``; output shape ``[action_dim]``.
    """
    nf = features.n_features

    def apply(theta: Array, obs: Array) -> Array:
        W = jnp.reshape(theta, (action_dim, nf))
        return W @ features(obs)

    return DeterministicPolicy(n_params=int(action_dim) * nf, apply=apply)


def abs_linear(features: Features, sign: float = 1.0) -> DeterministicPolicy:
    """Thesis "deterministic control policy": a = sign * |theta| . phi(s) (spec §9.3).

    ``n_params = n_features``; output shape ``[1]``. The T-code uses ``sign = -1``.
    """
    sign = float(sign)

    def apply(theta: Array, obs: Array) -> Array:
        return sign * jnp.dot(jnp.abs(theta), features(obs))[None]

    return DeterministicPolicy(n_params=features.n_features, apply=apply)
