"""Episodic relative entropy policy search, REPS (Peters et al. 2010).

Episode-based: reads only ``dataset.episodes``. The dual is minimised inside JAX with a fixed
number of iterations (no scipy, no host round trip), so a fit is jit/vmap safe. Everything (the
dual, eta, the weights) is computed in the compute dtype of the precision policy.
"""
from __future__ import annotations

import functools

import jax
import jax.numpy as jnp

from hrljax.distributions import Distribution
from hrljax.hyper import hyper
from hrljax.learners.base import Array, Learner
from hrljax.learners.rwr import masked_max, weighted_mle_learner
from hrljax.policies import DeterministicPolicy
from hrljax.precision import compute_dtype, index_dtype

#: Lower bound of eta, 2^-23 (the machine epsilon of single precision), as in M-2018's L-BFGS-B
#: bounds. It is a bound of the original algorithm, not a rounding artefact, so it is the same in
#: every precision policy (it is representable exactly in all of them).
ETA_MIN = 2.0 ** -23


def _moments(J: Array, mask: Array, eta: Array):
    cd = compute_dtype()
    m = jnp.asarray(mask, bool)
    n = jnp.maximum(jnp.sum(m, dtype=index_dtype()), 1).astype(cd)
    jmax = masked_max(J, m)
    delta = jnp.where(m, jnp.asarray(J, cd) - jmax, 0.0)
    e = jnp.where(m, jnp.exp(delta / eta), 0.0)
    m0 = jnp.sum(e) / n
    m1 = jnp.sum(e * delta) / n
    return m0, m1, jmax


def reps_dual(eta: Array, J: Array, mask: Array, eps: float) -> Array:
    """g(eta) = eta eps + eta log((1/N) sum_i exp((J_i - J_max)/eta)) + J_max (valid rows)."""
    m0, _, jmax = _moments(J, mask, eta)
    return eta * eps + eta * jnp.log(m0) + jmax


def reps_dual_grad(eta: Array, J: Array, mask: Array, eps: float) -> Array:
    """g'(eta) = eps + log m0 - m1/(eta m0), m_k = mean_i e_i (J_i - J_max)^k,
    e_i = exp((J_i - J_max)/eta). Equals eps - KL(p_eta || uniform) for the weights
    p_i = e_i / sum_j e_j, so g' is increasing in eta and g'(eta*) = 0 is the KL bound."""
    m0, m1, _ = _moments(J, mask, eta)
    return eps + jnp.log(m0) - m1 / (eta * m0)


def _reps_eta_bisection(J: Array, mask: Array, eps, n_bracket: int, n_bisect: int) -> Array:
    """eta* by bracketing and bisection on g'(eta) in log(eta) (the value of :func:`reps_eta`)."""
    cd = compute_dtype()

    def gprime(log_eta):
        return reps_dual_grad(jnp.exp(log_eta), J, mask, eps)

    lo0 = jnp.log(jnp.asarray(ETA_MIN, cd))
    log8 = jnp.log(jnp.asarray(8.0, cd))

    def expand(_, hi):
        return jnp.where(gprime(hi) < 0.0, hi + log8, hi)

    hi = jax.lax.fori_loop(0, n_bracket, expand, jnp.zeros((), cd))

    def bisect(_, lohi):
        lo, hi = lohi
        mid = 0.5 * (lo + hi)
        pos = gprime(mid) >= 0.0
        return jnp.where(pos, lo, mid), jnp.where(pos, mid, hi)

    _, hi = jax.lax.fori_loop(0, n_bisect, bisect, (lo0, hi))
    at_bound = gprime(lo0) >= 0.0
    return jnp.where(at_bound, jnp.asarray(ETA_MIN, cd), jnp.exp(hi))


@functools.partial(jax.custom_jvp, nondiff_argnums=(3, 4))
def _reps_eta(J: Array, mask: Array, eps, n_bracket: int, n_bisect: int) -> Array:
    return _reps_eta_bisection(J, mask, eps, n_bracket, n_bisect)


@_reps_eta.defjvp
def _reps_eta_jvp(n_bracket, n_bisect, primals, tangents):
    """The implicit-function derivative of eta* (see :func:`reps_eta_tangent`)."""
    J, mask, eps = primals
    dJ, _, deps = tangents
    eta = _reps_eta_bisection(J, mask, eps, n_bracket, n_bisect)
    return eta, reps_eta_tangent(eta, J, mask, eps, dJ, deps)


def reps_eta_tangent(eta: Array, J: Array, mask: Array, eps, dJ, deps) -> Array:
    """d eta* along (dJ, deps), by the implicit function theorem on g'(eta*; J, eps) = 0.

    At an interior minimum the dual's derivative vanishes, F(eta, J, eps) = g'(eta) = 0, so

      d eta* = -(dF/dJ . dJ + dF/deps deps) / (dF/deta),   dF/deps = 1,
      dF/deta = g''(eta*) = Var_p[(J - J_max)] / eta*^3 > 0   (p_i proportional to e_i),

    the partial derivatives taken by forward-mode autodiff of :func:`reps_dual_grad` at eta*.
    When eta* sits on its bound ETA_MIN (g'(ETA_MIN) >= 0: the constraint eta >= ETA_MIN is
    active), a small change of J or eps leaves it there: d eta* = 0. So too when there is no
    valid row or g'' is not positive and finite (no root to follow). The zero is chosen with
    ``jnp.where`` on a primal condition and the division is by a safe denominator, so the
    derivative is finite in forward and reverse mode. Linear in (dJ, deps), as a JVP must be.
    """
    cd = compute_dtype()
    m = jnp.asarray(mask, bool)
    eta_min = jnp.asarray(ETA_MIN, cd)
    at_bound = reps_dual_grad(eta_min, J, m, eps) >= 0.0
    eta_lin = jnp.where(at_bound, jnp.ones((), cd), eta)  # a point where g'' is finite and > 0
    d2 = jax.jvp(lambda e: reps_dual_grad(e, J, m, eps), (eta_lin,), (jnp.ones((), cd),))[1]
    cut = at_bound | ~jnp.any(m) | ~(jnp.isfinite(d2) & (d2 > 0.0))
    dJ = jnp.zeros(jnp.shape(J), cd) if _no_tangent(dJ) else jnp.where(m, jnp.asarray(dJ, cd), 0.0)
    deps = jnp.zeros((), cd) if _no_tangent(deps) else jnp.asarray(deps, cd)
    dF = jax.jvp(lambda J_, e_: reps_dual_grad(eta_lin, J_, m, e_),
                 (jnp.where(m, jnp.asarray(J, cd), 0.0), jnp.asarray(eps, cd)), (dJ, deps))[1]
    return jnp.where(cut, 0.0, -dF / jnp.where(cut, 1.0, d2))


def _no_tangent(t) -> bool:
    """Whether ``t`` is the tangent of a non-floating input (float0): zero, not an array to use."""
    return not jnp.issubdtype(jnp.result_type(t), jnp.inexact)


def reps_eta(J: Array, mask: Array, eps: float, n_bracket: int = 32, n_bisect: int = 64) -> Array:
    """eta* = argmin_{eta >= ETA_MIN} g(eta), by bisection on g'(eta) in log(eta).

    g is convex in eta and g' increasing, from eps - log(N / #argmax J) at eta -> 0 to eps at
    eta -> infinity; so eta* = ETA_MIN when g'(ETA_MIN) >= 0 and otherwise the root of g'. The
    upper bracket starts at eta = 1 (M-2018's starting point) and is multiplied by 8 while
    g' < 0 (``n_bracket`` times at most, i.e. up to 8^32); then ``n_bisect`` bisection steps
    on [log ETA_MIN, log hi] return the upper end (g' >= 0 there). Fixed trip counts: fine
    under jit and vmap. Each bisection step halves the bracket of log(eta) (at least
    log(1 / ETA_MIN) = 15.9 and at most 15.9 + 32 log 8 = 82.4 wide), so 64 steps pin it to
    below 5e-18, finer than double precision resolves: the default counts solve the dual to
    machine precision in every precision policy.

    Differentiable in ``J`` and ``eps`` (``jax.grad``, ``jax.jvp``, ``jax.jacfwd``): the
    bisection itself has derivative zero, so a custom JVP rule gives the implicit derivative
    d eta* = -(dg'/dJ . dJ + deps) / g''(eta*), and 0 when eta* = ETA_MIN
    (:func:`reps_eta_tangent`). The value is the bisection's, unchanged.
    """
    return _reps_eta(J, mask, eps, int(n_bracket), int(n_bisect))


def reps_weights(J: Array, mask: Array, eps: float, **solver) -> Array:
    """REPS sample weights d_i = exp((J_i - J_max)/eta*) over the valid rows (0 elsewhere)."""
    m = jnp.asarray(mask, bool)
    eta = reps_eta(J, m, eps, **solver)
    jmax = masked_max(J, m)
    delta = jnp.where(m, jnp.asarray(J, compute_dtype()) - jmax, 0.0)
    return jnp.where(m, jnp.exp(delta / eta), 0.0)


def reps(policy: DeterministicPolicy, distribution: Distribution, eps: float, gamma: float,
         n_bracket: int = 32, n_bisect: int = 64) -> Learner:
    """REPS learner, episode-based (``needs_steps=False``).

    Fit: eta* of the dual (:func:`reps_eta`), d_i = exp((J_i - J_max)/eta*), then the weighted
    MLE of the distribution (its ``mle``, :mod:`hrljax.distributions`). State :class:`~hrljax.learners.pgpe.PGPEState`
    ``(rho, theta, opt_state=())``; the other functions as
    :func:`~hrljax.learners.rwr.weighted_mle_learner` (theta drawn at each own episode start,
    ``episode_info = theta``).

    Args:
      policy: a :class:`~hrljax.policies.DeterministicPolicy` over flat theta.
      distribution: a :class:`~hrljax.distributions.Distribution` with ``mle``.
      eps: the KL bound (thesis: 1.0); data, ``state.hyper["eps"]`` (hyper-parameter
        ``BLOCK.eps``, :mod:`hrljax.hyper`).
      gamma: the learner's own discount factor (the control block uses it for J_i).
      n_bracket, n_bisect: the dual solver's fixed iteration counts.
    """
    eps = float(eps)
    if not eps > 0.0:
        raise ValueError(f"reps: the KL bound eps must be > 0, got {eps}")
    solver = dict(n_bracket=int(n_bracket), n_bisect=int(n_bisect))
    return weighted_mle_learner(policy, distribution, gamma,
                                lambda J, m, h: reps_weights(J, m, h["eps"], **solver), "REPS",
                                lambda: hyper(eps=eps, positive=("eps",)))
