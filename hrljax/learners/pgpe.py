"""PGPE: policy gradients with parameter-based exploration (Sehnke et al. 2010).

Episode-based: reads only ``dataset.episodes`` (J_i and the theta_i drawn at episode start).
"""
from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import optax
from jax.flatten_util import ravel_pytree

from hrljax.distributions import Distribution
from hrljax.learners.base import (Array, Dataset, Learner, PyTree, ascent_step, compute_dataset, finite_ratio,
                                  policy_obs, policy_params, valid_mask)
from hrljax.policies import DeterministicPolicy
from hrljax.precision import compute_dtype, index_dtype, real_dtype


def parameter_exploring(policy: DeterministicPolicy, distribution: Distribution, fit, gamma: float, name: str,
                        opt_init=lambda rho: (), hyper_init=lambda: ()) -> Learner:
    """The shell shared by parameter-exploring learners (PGPE, REPS, RWR), state :class:`PGPEState`.

    ``init`` draws theta ~ p(.|rho_0); ``episode_start`` draws a fresh theta ~ p(.|rho) at each
    own episode start; ``act(state, obs, key) = policy.apply(theta, obs)`` (key unused; theta and
    obs in the compute dtype, the action in the real dtype); ``act_mean`` applies the mean theta
    of p(.|rho) instead; the learned parameters are rho; ``episode_info = theta``, so the fit
    sees the theta of every episode; ``fit`` is the learner's (the shell casts the dataset to the
    compute dtype first). rho and theta are in the compute dtype; ``hyper_init()`` gives the
    learner's own hyper-parameters (a :class:`~hrljax.hyper.Hyper`, or ``()``).
    """

    def init(key: Array) -> PGPEState:
        rho = distribution.init()
        return PGPEState(rho, distribution.sample(rho, key), opt_init(rho), hyper_init())

    def episode_start(state: PGPEState, key: Array) -> PGPEState:
        return state._replace(theta=distribution.sample(state.rho, key))

    def act(state: PGPEState, obs: Array, key: Array) -> Array:
        del key
        return policy.apply(policy_params(state.theta), policy_obs(obs)).astype(real_dtype())

    def act_mean(state: PGPEState, obs: Array) -> Array:
        theta = distribution.mean(state.rho)
        return policy.apply(policy_params(theta), policy_obs(obs)).astype(real_dtype())

    def episode_info(state: PGPEState) -> Array:
        return state.theta

    def fit_compute(state: PGPEState, dataset: Dataset) -> PGPEState:
        return fit(state, compute_dataset(dataset))

    return Learner(init=init, episode_start=episode_start, act=act, fit=fit_compute, episode_info=episode_info,
                   gamma=float(gamma), needs_steps=False, name=name, act_mean=act_mean, learned=lambda s: s.rho)


class PGPEState(NamedTuple):
    """Learner state of :func:`pgpe`.

    Attributes:
      rho: distribution parameters (e.g. ``DiagGaussianRho(mu, std)``).
      theta: flat ``[n_params]`` policy parameters of the current own episode.
      opt_state: optimiser state (over ``rho``).
      hyper: the learner's own hyper-parameters as data (REPS ``eps``, RWR ``beta``), a
        :class:`~hrljax.hyper.Hyper`; ``()`` for PGPE, whose step size lives in its optimiser.
    """

    rho: PyTree
    theta: Array
    opt_state: optax.OptState
    hyper: Any = ()


def pgpe_gradient(scores: Array, J: Array, mask: Array) -> Array:
    """PGPE ascent direction over the valid episodes.

    With nabla_i = grad_rho log p(theta_i | rho) (``scores [E, P]``):

      b = mean_i(J_i nabla_i^2) / mean_i(nabla_i^2)   (per component, non-finite -> 0)
      g = mean_i nabla_i (J_i - b)

    Means are over rows with ``mask = True`` (g = 0 if there are none). Computed in the compute
    dtype of the precision policy.
    """
    cd = compute_dtype()
    m = jnp.asarray(mask, bool)
    scores = jnp.where(m[:, None], jnp.asarray(scores, cd), 0.0)
    J = jnp.where(m, jnp.asarray(J, cd), 0.0)
    n = jnp.maximum(jnp.sum(m, dtype=index_dtype()), 1).astype(cd)
    s2 = jnp.square(scores)
    b = finite_ratio(jnp.sum(J[:, None] * s2, axis=0) / n, jnp.sum(s2, axis=0) / n)
    terms = jnp.where(m[:, None], scores * (J[:, None] - b), 0.0)
    return jnp.sum(terms, axis=0) / n


def pgpe(policy: DeterministicPolicy, distribution: Distribution,
         optimizer: optax.GradientTransformation, gamma: float) -> Learner:
    """PGPE learner, episode-based (``needs_steps=False``).

    State :class:`PGPEState` ``(rho, theta, opt_state)``. ``init`` draws theta ~ p(.|rho_0);
    ``episode_start`` draws a fresh theta ~ p(.|rho); ``act(state, obs, key) =
    policy.apply(theta, obs)`` (key unused); ``episode_info = theta``. ``fit`` reads
    ``dataset.episodes`` (J ``[E]``, info = theta ``[E, n]``, first ``n_episodes`` rows valid),
    forms g of :func:`pgpe_gradient` over the flattened rho and applies
    ``updates, opt = optimizer.update(-g, opt, rho); rho += updates`` (maximising).

    Args:
      policy: a :class:`~hrljax.policies.DeterministicPolicy` over flat theta.
      distribution: a :class:`~hrljax.distributions.Distribution` over theta.
      optimizer: any optax transformation, e.g. :func:`~hrljax.learners.adaptive.adaptive_step`.
      gamma: the learner's own discount factor (the control block uses it for J_i).
    """
    gamma = float(gamma)

    def fit(state: PGPEState, dataset: Dataset) -> PGPEState:
        table = dataset.episodes
        capacity = table.J.shape[0]
        mask = valid_mask(dataset.n_episodes, capacity)
        flat, unravel = ravel_pytree(state.rho)

        def flat_score(theta):
            return jax.grad(lambda p: distribution.log_prob(unravel(p), theta))(flat)

        # invalid rows' thetas replaced by 0 first: their scores are discarded, but reverse mode
        # would multiply the zero cotangent by NaN partials of garbage (NaN) there
        thetas = jnp.where(mask[:, None], table.info, jnp.zeros((), table.info.dtype))
        scores = jax.vmap(flat_score)(thetas)
        g = pgpe_gradient(scores, table.J, mask)
        rho, opt_state = ascent_step(optimizer, state.rho, state.opt_state, unravel(g))
        return state._replace(rho=rho, opt_state=opt_state)

    return parameter_exploring(policy, distribution, fit, gamma, "PGPE", optimizer.init)
