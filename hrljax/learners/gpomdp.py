"""GPOMDP policy gradient with the per-step, per-component variance-minimising baseline.

Spec §10.1; Baxter & Bartlett (2001). Step-based: reads ``dataset.steps``.
"""
from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import optax
from jax.flatten_util import ravel_pytree

from hrljax.learners.base import (
    Array,
    Dataset,
    Learner,
    PyTree,
    no_episode_info,
    no_episode_start,
    valid_mask,
)
from hrljax.policies import Policy


class GPOMDPState(NamedTuple):
    """Learner state of :func:`gpomdp`: policy parameters and optimiser state."""

    params: PyTree
    opt_state: optax.OptState


def _segmented_cumsum(x: Array, start: Array) -> Array:
    """Inclusive cumulative sum along axis 0 restarting at rows where ``start`` is True."""

    def combine(a, b):
        fa, va = a
        fb, vb = b
        fb_ = fb.reshape(fb.shape + (1,) * (vb.ndim - fb.ndim))
        return fa | fb, jnp.where(fb_, vb, va + vb)

    return jax.lax.associative_scan(combine, (start, x))[1]


def episode_indices(last: Array, n_steps: Array):
    """Episode index, step-in-episode index and completeness of every row of a step buffer.

    Args:
      last: ``[C]`` bool own-episode-end flags.
      n_steps: number of valid rows.

    Returns:
      ``(valid [C] bool, ep [C] int32, t [C] int32, start [C] bool, complete [C] bool,
      n_complete int32)``: ``ep`` = number of episode ends strictly before the row, ``t`` = rows
      since the episode's first row, ``complete`` = the row belongs to an episode that ends
      (``last=True``) within the valid rows.
    """
    capacity = last.shape[0]
    rows = jnp.arange(capacity, dtype=jnp.int32)
    valid = valid_mask(n_steps, capacity)
    last = jnp.asarray(last, bool) & valid
    last_i = last.astype(jnp.int32)
    ep = jnp.cumsum(last_i) - last_i
    start = jnp.concatenate([jnp.ones((1,), bool), last[:-1]])
    first_row = jax.lax.cummax(jnp.where(start, rows, 0))
    t = rows - first_row
    n_complete = jnp.sum(last_i)
    complete = valid & (ep < n_complete)
    return valid, ep, t, start, complete, n_complete


def gpomdp_gradient(scores: Array, r: Array, last: Array, n_steps: Array, gamma: float,
                    aliasing: bool = False) -> Array:
    """GPOMDP ascent direction g from per-row scores (spec §10.1).

    With psi_{i,t} = sum_{k<=t} grad log pi(a_{i,k}|s_{i,k}) and rho_{i,t} = gamma^t r_{i,t}:

      b_t = sum_i rho_{i,t} psi_{i,t}^2 / sum_i psi_{i,t}^2   (per component; non-finite -> 0)
      g   = 1/N sum_i sum_t (rho_{i,t} - b_t) psi_{i,t}             (aliasing=False, textbook)
      g   = 1/N sum_i sum_t (rho_{i,t} - b_t) psi_{i,T_i-1}         (aliasing=True, M-2018)

    N = number of complete episodes (g = 0 when N = 0). As in M-2018, b_t sums over all valid
    rows (a trailing incomplete episode enters the baseline), the gradient only over complete
    episodes.

    Args:
      scores: ``[C, P]`` per-row score vectors (invalid rows arbitrary).
      r: ``[C]`` rewards; last: ``[C]`` own-episode-end flags; n_steps: valid rows.
      gamma: discount; aliasing: use the M-2018 full-episode score for every step.
    """
    capacity = scores.shape[0]
    valid, ep, t, start, complete, n_complete = episode_indices(last, n_steps)
    scores = jnp.where(valid[:, None], scores, 0.0)
    psi = _segmented_cumsum(scores, start)  # [C, P]
    disc = jnp.power(jnp.float32(gamma), t.astype(jnp.float32))
    rho = jnp.where(valid, disc * jnp.asarray(r, jnp.float32), 0.0)  # [C]
    psi2 = jnp.square(psi)
    num = jax.ops.segment_sum(rho[:, None] * psi2, t, num_segments=capacity)
    den = jax.ops.segment_sum(psi2, t, num_segments=capacity)
    b = num / den
    b = jnp.where(jnp.isfinite(b), b, 0.0)  # [C, P] indexed by t
    if aliasing:
        is_end = (jnp.asarray(last, bool) & valid)[:, None]
        psi_end = jax.ops.segment_sum(jnp.where(is_end, psi, 0.0), ep, num_segments=capacity)
        psi_used = psi_end[ep]
    else:
        psi_used = psi
    terms = jnp.where(complete[:, None], (rho[:, None] - b[t]) * psi_used, 0.0)
    return jnp.sum(terms, axis=0) / jnp.maximum(n_complete, 1).astype(jnp.float32)


def gpomdp(policy: Policy, optimizer: optax.GradientTransformation, gamma: float,
           aliasing: bool = False) -> Learner:
    """GPOMDP learner (spec §10.1), step-based (``needs_steps=True``).

    State :class:`GPOMDPState` ``(params, opt_state)``; ``act`` samples ``policy``. ``fit``
    computes the scores grad_params log pi(a|s) of every valid row, the GPOMDP direction g of
    :func:`gpomdp_gradient` over the flattened parameter vector, and applies
    ``updates, opt = optimizer.update(-g, opt, params); params += updates`` (maximising).

    Args:
      policy: a differentiable :class:`~hrljax.policies.Policy`.
      optimizer: any optax transformation, e.g. :func:`~hrljax.learners.adaptive.adaptive_step`.
      gamma: the learner's own discount factor.
      aliasing: M-2018 estimator (full-episode score at every step), as in the thesis runs.
    """
    gamma = float(gamma)

    def init(key: Array) -> GPOMDPState:
        del key
        params = policy.init()
        return GPOMDPState(params, optimizer.init(params))

    def act(state: GPOMDPState, obs: Array, key: Array) -> Array:
        return policy.sample(state.params, obs, key)

    def fit(state: GPOMDPState, dataset: Dataset) -> GPOMDPState:
        steps = dataset.steps
        flat, unravel = ravel_pytree(state.params)

        def flat_score(s, a):
            return jax.grad(lambda p: policy.log_prob(unravel(p), s, a))(flat)

        scores = jax.vmap(flat_score)(steps.s, steps.a)
        g = gpomdp_gradient(scores, steps.r, steps.last, dataset.n_steps, gamma, aliasing)
        neg_g = jax.tree_util.tree_map(lambda x: -x, unravel(g))
        updates, opt_state = optimizer.update(neg_g, state.opt_state, state.params)
        return GPOMDPState(optax.apply_updates(state.params, updates), opt_state)

    return Learner(
        init=init,
        episode_start=no_episode_start,
        act=act,
        fit=fit,
        episode_info=no_episode_info,
        gamma=gamma,
        needs_steps=True,
        name="GPOMDP-M2018" if aliasing else "GPOMDP",
    )
