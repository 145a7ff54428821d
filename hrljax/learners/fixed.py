"""A learner that does not learn: a deterministic policy whose parameters change only from outside.

The low level of a gradient-trained agent (:mod:`hrljax.gradient_training`): inside the diagram
it acts ``a = f_theta(s)`` and its ``fit`` changes nothing, so the control block keeps its own
episodes, alarms and dataset of returns as any other, while an outer loop sets ``theta`` between
runs (:func:`hrljax.parameters.with_learned`).
"""
from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
import numpy as np

from hrljax.learners.base import Array, Dataset, Learner, no_episode_info, no_episode_start, policy_obs, policy_params
from hrljax.policies import DeterministicPolicy
from hrljax.precision import compute_dtype, real_dtype


class FixedPolicyState(NamedTuple):
    """Learner state of :func:`fixed_policy`: the policy parameters ``theta`` ``[n_params]``."""

    theta: Array


def fixed_policy(policy: DeterministicPolicy, theta, gamma: float, name: str = "fixed") -> Learner:
    """The deterministic policy ``a = policy.apply(theta, s)``, never fitted (``fit`` returns its
    state unchanged); ``theta`` (initial, ``[n_params]``) is its learned parameter, in the compute
    dtype. ``gamma``: the discount of the returns its control block records."""
    theta0 = np.asarray(theta, dtype=float)
    if theta0.shape != (policy.n_params,):
        raise ValueError(f"fixed_policy: theta must have shape ({policy.n_params},), got {theta0.shape}")

    def init(key: Array) -> FixedPolicyState:
        del key
        return FixedPolicyState(jnp.asarray(theta0, compute_dtype()))

    def act(state: FixedPolicyState, obs: Array, key: Array) -> Array:
        del key
        return act_mean(state, obs)

    def act_mean(state: FixedPolicyState, obs: Array) -> Array:
        return policy.apply(policy_params(state.theta), policy_obs(obs)).astype(real_dtype())

    def fit(state: FixedPolicyState, dataset: Dataset) -> FixedPolicyState:
        del dataset
        return state

    return Learner(init=init, episode_start=no_episode_start, act=act, fit=fit, episode_info=no_episode_info,
                   gamma=float(gamma), needs_steps=False, name=name, act_mean=act_mean, learned=lambda s: s.theta)

