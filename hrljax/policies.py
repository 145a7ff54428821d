"""Parametric policies as records of pure functions: those of M-2018 and of the thesis's code
(docs/semantics.md#glossary).

* :class:`Policy` — stochastic, differentiable in its parameter pytree (for policy gradients):
  ``init() -> params``, ``sample(params, obs, key) -> action``,
  ``log_prob(params, obs, action) -> scalar``, ``mean(params, obs) -> action``.
* :class:`DeterministicPolicy` — ``apply(theta, obs) -> action`` with theta a flat floating
  vector of static length ``n_params`` (what the BBO parameter distributions sample).
* :class:`QPolicy` — a policy over discrete actions from action values ``q``:
  ``sample(q, key, count) -> action index``, ``probs(q, count)`` (epsilon-greedy, Boltzmann),
  with schedules of the learner's update counter ``count``.

Policies apply their own feature map to the 1-D observation.

Dtypes (see :mod:`hrljax.precision`): the initial parameters given to a factory are kept as numpy
arrays and ``init()`` returns them in the policy's compute dtype (they are learned parameters);
everything else follows the arrays it is given — a policy evaluated with parameters and
observations of one dtype computes, samples (its random draws take the dtype of the parameters
they perturb) and returns actions in that dtype. Discrete actions are in the index dtype.
"""
from __future__ import annotations

import math
from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from hrljax.features import Features, float_dtype, linear
from hrljax.precision import as_compute, compute_dtype, index_dtype

Array = jax.Array


class Policy(NamedTuple):
    """A stochastic policy pi_params(a | s)."""

    init: Callable[[], object]
    sample: Callable[[object, Array, Array], Array]
    log_prob: Callable[[object, Array, Array], Array]
    mean: Callable[[object, Array], Array]


class DeterministicPolicy(NamedTuple):
    """A deterministic policy a = f_theta(s), theta a flat floating vector ``[n_params]``."""

    n_params: int
    apply: Callable[[Array, Array], Array]


class GaussianParams(NamedTuple):
    """Parameters of :func:`diag_gaussian`: mean weights and (signed) standard deviations."""

    W: Array  # [action_dim, n_features]
    std: Array  # [action_dim]


def diag_gaussian(features: Features, mean_weights, std) -> Policy:
    """Diagonal Gaussian policy a ~ N(W phi(s), diag(std^2)).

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
    W0 = np.asarray(mean_weights, dtype=float)
    if W0.ndim != 2 or W0.shape[1] != features.n_features:
        raise ValueError(
            f"mean_weights must be [action_dim, {features.n_features}], got {W0.shape}")
    std0 = np.broadcast_to(np.asarray(std, dtype=float), (W0.shape[0],))
    action_dim = W0.shape[0]

    def init() -> GaussianParams:
        return GaussianParams(as_compute(W0), as_compute(std0))

    def mean(params: GaussianParams, obs: Array) -> Array:
        return linear(params.W, features, obs)

    def sample(params: GaussianParams, obs: Array, key: Array) -> Array:
        eps = jax.random.normal(key, (action_dim,), params.std.dtype)
        return mean(params, obs) + params.std * eps

    def log_prob(params: GaussianParams, obs: Array, action: Array) -> Array:
        var = jnp.square(params.std)
        mu = mean(params, obs)
        diff = _floating(action, mu.dtype) - mu
        return -0.5 * jnp.sum(jnp.square(diff) / var + jnp.log(var) + math.log(2.0 * math.pi))

    return Policy(init=init, sample=sample, log_prob=log_prob, mean=mean)


def _floating(x, dtype) -> Array:
    """``x`` as an array, cast to ``dtype`` unless it is floating already."""
    x = jnp.asarray(x)
    return x if jnp.issubdtype(x.dtype, jnp.floating) else x.astype(dtype)


def deterministic_linear(features: Features, action_dim: int) -> DeterministicPolicy:
    """a = W phi(s), W = theta reshaped row-major to ``[action_dim, n_features]``.

    ``n_params = action_dim * n_features``; output shape ``[action_dim]``.
    """
    nf = features.n_features

    def apply(theta: Array, obs: Array) -> Array:
        return linear(jnp.reshape(theta, (action_dim, nf)), features, obs)

    return DeterministicPolicy(n_params=int(action_dim) * nf, apply=apply)


def abs_linear(features: Features, sign: float = 1.0) -> DeterministicPolicy:
    """Thesis "deterministic control policy": a = sign * |theta| . phi(s).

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
    std0 = np.broadcast_to(np.asarray(std, dtype=float), (np.shape(mean_weights)[0],))

    def params(W: Array) -> GaussianParams:  # the fixed std in the dtype of W
        return GaussianParams(W, jnp.asarray(std0, W.dtype))

    def init() -> Array:
        return inner.init().W

    def mean(W: Array, obs: Array) -> Array:
        return inner.mean(params(W), obs)

    def sample(W: Array, obs: Array, key: Array) -> Array:
        return inner.sample(params(W), obs, key)

    def log_prob(W: Array, obs: Array, action: Array) -> Array:
        return inner.log_prob(params(W), obs, action)

    return Policy(init=init, sample=sample, log_prob=log_prob, mean=mean)


def gaussian(features: Features, mean_weights, sigma) -> Policy:
    """Gaussian policy a ~ N(W phi(s), Sigma) with a fixed full covariance.

    Parameters: the array ``W [da, nf]``. With Sigma = L L^T (Cholesky, computed once):

      log pi(a|s) = -1/2 (a - mu)^T Sigma^{-1} (a - mu) - 1/2 log det(2 pi Sigma),  mu = W phi(s)
      d/dW log pi = Sigma^{-1} (a - mu) phi(s)^T

    Args:
      features: the feature map phi.
      mean_weights: initial W, shape ``[action_dim, n_features]``.
      sigma: the fixed covariance ``[action_dim, action_dim]`` (positive definite).
    """
    W0 = np.asarray(mean_weights, dtype=float)
    if W0.ndim != 2 or W0.shape[1] != features.n_features:
        raise ValueError(
            f"mean_weights must be [action_dim, {features.n_features}], got {W0.shape}")
    da = W0.shape[0]
    sig = np.asarray(sigma, dtype=float).reshape(da, da)
    L = np.linalg.cholesky(sig)  # raises for a non-positive-definite Sigma, at build time
    half_logdet = float(np.sum(np.log(np.diag(L))) + 0.5 * da * math.log(2.0 * math.pi))

    def init() -> Array:
        return as_compute(W0)

    def mean(W: Array, obs: Array) -> Array:
        return W @ features(obs)

    def sample(W: Array, obs: Array, key: Array) -> Array:
        return mean(W, obs) + jnp.asarray(L, W.dtype) @ jax.random.normal(key, (da,), W.dtype)

    def log_prob(W: Array, obs: Array, action: Array) -> Array:
        mu = mean(W, obs)
        diff = _floating(action, mu.dtype) - mu
        z = jax.scipy.linalg.solve_triangular(jnp.asarray(L, diff.dtype), diff, lower=True)
        return -0.5 * jnp.sum(jnp.square(z)) - half_logdet

    return Policy(init=init, sample=sample, log_prob=log_prob, mean=mean)


# -- policies over discrete actions, from action values Q(s, .) -----------------------------

Schedule = Callable[[Array], Array]


def as_schedule(value) -> Schedule:
    """A float becomes a constant schedule (its value in the compute dtype of the precision
    policy); a callable ``count -> value`` (e.g. any optax schedule) is returned unchanged. Users
    of a schedule cast its value to the dtype of what it multiplies."""
    if callable(value):
        return value
    v = float(value)
    return lambda count: jnp.full((), v, compute_dtype())


class QPolicy(NamedTuple):
    """A policy over ``n`` discrete actions from action values ``q [n]``.

    ``sample(q, key, count) -> action`` (a scalar of the index dtype of the precision policy) and
    ``probs(q, count) -> [n]``; ``count`` is the learner's update counter, the step of the
    policy's schedules (epsilon, temperature). Random draws and probabilities are in the dtype of
    ``q`` (the real dtype when it is not floating).
    """

    sample: Callable[[Array, Array, Array], Array]
    probs: Callable[[Array, Array], Array]


def _argmax_random_ties(q: Array, u: Array) -> Array:
    return jnp.argmax(jnp.where(q >= jnp.max(q), u, -1.0)).astype(index_dtype())


def _value(schedule: Schedule, count: Array, q: Array) -> Array:
    """The schedule's value at ``count`` in the dtype of the action values."""
    return jnp.asarray(schedule(count), float_dtype(q))


def greedy_action(q: Array, key: Array) -> Array:
    """argmax_a q[a] with a uniformly random choice among ties (an index-dtype scalar)."""
    return _argmax_random_ties(q, jax.random.uniform(key, q.shape, float_dtype(q)))


def epsilon_greedy(epsilon) -> QPolicy:
    """epsilon-greedy: with probability eps(count) a uniform action, otherwise the
    greedy one with a random tie break:

      pi(a|s) = eps/n + (1 - eps) [a in argmax q] / |argmax q|

    Args:
      epsilon: a float or a schedule ``count -> eps`` (e.g. ``optax.linear_schedule``).
    """
    eps_fn = as_schedule(epsilon)

    def sample(q: Array, key: Array, count: Array) -> Array:
        n = q.shape[0]
        u = jax.random.uniform(key, (n + 2,), float_dtype(q))  # explore?, uniform action, tie breaks
        rand = jnp.minimum(jnp.floor(u[1] * n), n - 1).astype(index_dtype())
        return jnp.where(u[0] < _value(eps_fn, count, q), rand, _argmax_random_ties(q, u[2:]))

    def probs(q: Array, count: Array) -> Array:
        eps = _value(eps_fn, count, q)
        best = (q >= jnp.max(q)).astype(eps.dtype)
        return eps / q.shape[0] + (1.0 - eps) * best / jnp.sum(best)

    return QPolicy(sample=sample, probs=probs)


def boltzmann(temperature) -> QPolicy:
    """Boltzmann (softmax) policy pi(a|s) = exp(q_a / tau) / sum_b exp(q_b / tau).

    Args:
      temperature: tau > 0, a float or a schedule ``count -> tau``.
    """
    tau_fn = as_schedule(temperature)

    def logits(q: Array, count: Array) -> Array:
        q = _floating(q, float_dtype(q))
        return q / _value(tau_fn, count, q)

    def probs(q: Array, count: Array) -> Array:
        return jax.nn.softmax(logits(q, count))

    def sample(q: Array, key: Array, count: Array) -> Array:
        return jax.random.categorical(key, logits(q, count)).astype(index_dtype())

    return QPolicy(sample=sample, probs=probs)
