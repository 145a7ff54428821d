"""Parametric policies as records of pure functions (spec §9.3).

* :class:`Policy` — stochastic, differentiable in its parameter pytree (for policy gradients):
  ``init() -> params``, ``sample(params, obs, key) -> action``,
  ``log_prob(params, obs, action) -> scalar``, ``mean(params, obs) -> action``.
* :class:`DeterministicPolicy` — ``apply(theta, obs) -> action`` with theta a flat float32
  vector of static length ``n_params`` (what the BBO parameter distributions sample).
* :class:`QPolicy` — a policy over discrete actions from action values ``q``:
  ``sample(q, key, count) -> int32``, ``probs(q, count)`` (epsilon-greedy, Boltzmann), with
  schedules of the learner's update counter ``count``.

Policies apply their own feature map to the 1-D observation.
"""
from __future__ import annotations

import math
from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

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


def diag_gaussian_fixed_std(features: Features, mean_weights, std) -> Policy:
    """Diagonal Gaussian a ~ N(W phi(s), diag(std^2)) with a *fixed* std: only W is learned.

    Parameters: the array ``W [da, nf]`` itself (std is a closed-over constant), so a policy
    gradient moves only the mean:

      d/dW log pi = diag(1/std^2) (a - mu) phi(s)^T,  mu = W phi(s)

    Args:
      features: the feature map phi.
      mean_weights: initial W, shape ``[action_dim, n_features]``.
      std: the fixed std, ``[action_dim]`` (a scalar is broadcast).
    """
    inner = diag_gaussian(features, mean_weights, std)
    std0 = inner.init().std

    def init() -> Array:
        return inner.init().W

    def mean(W: Array, obs: Array) -> Array:
        return inner.mean(GaussianParams(W, std0), obs)

    def sample(W: Array, obs: Array, key: Array) -> Array:
        return inner.sample(GaussianParams(W, std0), obs, key)

    def log_prob(W: Array, obs: Array, action: Array) -> Array:
        return inner.log_prob(GaussianParams(W, std0), obs, action)

    return Policy(init=init, sample=sample, log_prob=log_prob, mean=mean)


def gaussian(features: Features, mean_weights, sigma) -> Policy:
    """Gaussian policy a ~ N(W phi(s), Sigma) with a fixed full covariance (spec §9.3).

    Parameters: the array ``W [da, nf]``. With Sigma = L L^T (Cholesky, computed once):

      log pi(a|s) = -1/2 (a - mu)^T Sigma^{-1} (a - mu) - 1/2 log det(2 pi Sigma),  mu = W phi(s)
      d/dW log pi = Sigma^{-1} (a - mu) phi(s)^T

    Args:
      features: the feature map phi.
      mean_weights: initial W, shape ``[action_dim, n_features]``.
      sigma: the fixed covariance ``[action_dim, action_dim]`` (positive definite).
    """
    W0 = jnp.asarray(mean_weights, jnp.float32)
    if W0.ndim != 2 or W0.shape[1] != features.n_features:
        raise ValueError(
            f"mean_weights must be [action_dim, {features.n_features}], got {W0.shape}")
    da = W0.shape[0]
    sig = np.asarray(sigma, np.float64).reshape(da, da)
    L64 = np.linalg.cholesky(sig)  # raises for a non-positive-definite Sigma, at build time
    L = jnp.asarray(L64, jnp.float32)
    half_logdet = float(np.sum(np.log(np.diag(L64))) + 0.5 * da * math.log(2.0 * math.pi))

    def init() -> Array:
        return W0

    def mean(W: Array, obs: Array) -> Array:
        return W @ features(obs)

    def sample(W: Array, obs: Array, key: Array) -> Array:
        return mean(W, obs) + L @ jax.random.normal(key, (da,), jnp.float32)

    def log_prob(W: Array, obs: Array, action: Array) -> Array:
        diff = jnp.asarray(action, jnp.float32) - mean(W, obs)
        z = jax.scipy.linalg.solve_triangular(L, diff, lower=True)
        return -0.5 * jnp.sum(jnp.square(z)) - half_logdet

    return Policy(init=init, sample=sample, log_prob=log_prob, mean=mean)


# -- policies over discrete actions, from action values Q(s, .) -----------------------------

Schedule = Callable[[Array], Array]


def as_schedule(value) -> Schedule:
    """A float becomes a constant schedule; a callable ``count -> value`` (e.g. any optax
    schedule) is returned unchanged."""
    if callable(value):
        return value
    v = float(value)
    return lambda count: jnp.full((), v, jnp.float32)


class QPolicy(NamedTuple):
    """A policy over ``n`` discrete actions from action values ``q [n]``.

    ``sample(q, key, count) -> int32 scalar`` and ``probs(q, count) -> [n]``; ``count`` is the
    learner's update counter, the step of the policy's schedules (epsilon, temperature).
    """

    sample: Callable[[Array, Array, Array], Array]
    probs: Callable[[Array, Array], Array]


def _argmax_random_ties(q: Array, u: Array) -> Array:
    return jnp.argmax(jnp.where(q >= jnp.max(q), u, -1.0)).astype(jnp.int32)


def greedy_action(q: Array, key: Array) -> Array:
    """argmax_a q[a] with a uniformly random choice among ties (int32 scalar)."""
    return _argmax_random_ties(q, jax.random.uniform(key, q.shape))


def epsilon_greedy(epsilon) -> QPolicy:
    """epsilon-greedy (spec §9.3): with probability eps(count) a uniform action, otherwise the
    greedy one with a random tie break:

      pi(a|s) = eps/n + (1 - eps) [a in argmax q] / |argmax q|

    Args:
      epsilon: a float or a schedule ``count -> eps`` (e.g. ``optax.linear_schedule``).
    """
    eps_fn = as_schedule(epsilon)

    def sample(q: Array, key: Array, count: Array) -> Array:
        n = q.shape[0]
        u = jax.random.uniform(key, (n + 2,))  # explore?, uniform action, tie breaks
        rand = jnp.minimum(jnp.floor(u[1] * n), n - 1).astype(jnp.int32)
        return jnp.where(u[0] < eps_fn(count), rand, _argmax_random_ties(q, u[2:]))

    def probs(q: Array, count: Array) -> Array:
        eps = eps_fn(count)
        best = (q >= jnp.max(q)).astype(jnp.float32)
        return eps / q.shape[0] + (1.0 - eps) * best / jnp.sum(best)

    return QPolicy(sample=sample, probs=probs)


def boltzmann(temperature) -> QPolicy:
    """Boltzmann (softmax) policy pi(a|s) = exp(q_a / tau) / sum_b exp(q_b / tau).

    Args:
      temperature: tau > 0, a float or a schedule ``count -> tau``.
    """
    tau_fn = as_schedule(temperature)

    def probs(q: Array, count: Array) -> Array:
        return jax.nn.softmax(q / tau_fn(count))

    def sample(q: Array, key: Array, count: Array) -> Array:
        return jax.random.categorical(key, q / tau_fn(count)).astype(jnp.int32)

    return QPolicy(sample=sample, probs=probs)
