"""The thesis's adaptive learning rate (thesis eq. 5.2) as an optax transformation."""
from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import optax

from hrljax.hyper import Hyper, hyper


class AdaptiveStepState(NamedTuple):
    """State of :func:`adaptive_step`: its hyper-parameter ``eps`` as data (``hyper["eps"]``)."""

    hyper: Hyper


def adaptive_step(eps: float) -> optax.GradientTransformation:
    """Normalised gradient step of Euclidean length sqrt(eps) (thesis eq. 5.2 with M = I).

    The step solves  max_d d^T g  s.t.  d^T d <= eps:

      lambda = sqrt(g^T g / (4 eps)),  lambda <- max(lambda, 1e-8),  alpha = 1 / (2 lambda),
      d = alpha g = sqrt(eps) g / ||g||,

    with g^T g taken over the whole parameter pytree (all leaves together). Like every optax
    transformation it receives the gradient of a loss to *minimise*; learners pass ``-g`` (the
    negated ascent direction), so the returned update is ``-alpha * updates`` and
    ``optax.apply_updates(params, tx.update(-g, state)[0]) = params + sqrt(eps) g / ||g||``.
    A zero gradient gives a zero update (lambda is floored at 1e-8).

    ``eps`` is data: the state holds it (``state.hyper["eps"]``, hyper-parameter ``BLOCK.eps`` of
    the control block, :mod:`hrljax.hyper`), so it can differ between experiment lanes.

    Args:
      eps: the bound on the squared step length (the "learning rate value" of the configs).
    """
    eps = float(eps)
    if not eps > 0.0:
        raise ValueError(f"adaptive_step: eps must be > 0, got {eps}")

    def init_fn(params):
        del params
        return AdaptiveStepState(hyper(eps=eps, positive=("eps",)))

    def update_fn(updates, state, params=None):
        del params
        sq = sum(jnp.sum(jnp.square(u)) for u in jax.tree_util.tree_leaves(updates))
        # g^T g * (1 / (4 eps)), not g^T g / (4 eps): XLA turns a division by a constant into this
        # product, so a data eps gives the bits of a constant one
        x = sq * (1.0 / (4.0 * state.hyper["eps"]))
        # sqrt of 1 where x = 0: the same lambda (the floor), and a finite derivative (sqrt'(0) = inf)
        lam = jnp.where(x == 0.0, 1e-8, jnp.maximum(jnp.sqrt(jnp.where(x == 0.0, 1.0, x)), 1e-8))
        alpha = 1.0 / (2.0 * lam)
        updates = jax.tree_util.tree_map(lambda u: (-alpha * u).astype(u.dtype), updates)
        return updates, state

    return optax.GradientTransformation(init_fn, update_fn)
