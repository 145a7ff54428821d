"""The gradient of a two-level rollout against finite differences (``scripts/gradient_check.py``).

The H-PI agent on the small ship-steering domain, in float64, evaluated deterministically (the
high level at its distribution's mean, the low level at its mean gains), with the error
accumulator integrating ``dtheta`` over each low-level episode (``error_integral="low-episode"``;
with the thesis's accumulator the integral input is always 0, and so is its gain's gradient).
The objective is the low level's mean discounted own return ``mean sum_k gamma^k cos(dtheta_k)``
(:func:`hrljax.rollout.rollout`), differentiated with respect to the low level's gains ``K_P``,
``K_I`` and the high level's mean reference point ``(x_ref, y_ref)``, by ``jax.grad`` and by
central differences ``(f(x + h e_i) - f(x - h e_i)) / 2h``, at a pinned point away from the kink
of ``|K|`` at 0. Both perturbed rollouts must have the same events as the unperturbed one (episode
lengths, own-episode counts), else the difference quotient measures a jump the gradient does not
see and the check says so.

``max_rel_err = max_i |g_i - fd_i| / max(|fd_i|, 1e-8 max_j |fd_j|)``.
"""
from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

PARAMS = ("low.K_P", "low.K_I", "high.mean[0]", "high.mean[1]")
POINT = (0.3, 0.002, 90.0, 110.0)  # K_P, K_I (|K| has a kink at 0), the reference point (x_ref, y_ref)


class GradientCheck(NamedTuple):
    params: tuple
    point: tuple
    grad: list
    finite_difference: list
    max_rel_err: float
    objective: float
    steps: list  # the finite-difference step of each parameter
    same_events: bool  # every perturbed rollout had the unperturbed one's events

    def as_json(self) -> dict:
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in self._asdict().items()}


def max_rel_err(grad, fd) -> float:
    """``max_i |g_i - fd_i| / max(|fd_i|, 1e-8 max_j |fd_j|)``."""
    g, f = np.asarray(grad, float), np.asarray(fd, float)
    floor = 1e-8 * np.max(np.abs(f))
    return float(np.max(np.abs(g - f) / np.maximum(np.abs(f), floor)))


def gradient_check(point=POINT, episodes: int = 1, cycles: int = 400, rel_step: float = 1e-6,
                   seed: int = 0) -> GradientCheck:
    """Run the check (see the module docstring); JAX's x64 mode must be on."""
    from hrljax import compile_diagram, learned_params
    from hrljax.experiments.ship_steering import hierarchical
    from hrljax.rollout import rollout

    ex = hierarchical("h-pi", "small", precision="float64", error_integral="low-episode")
    compiled = compile_diagram(ex.diagram, ex.env, precision="float64", deterministic_evaluation=True)
    state = compiled.init(jax.random.PRNGKey(seed))
    low, high = learned_params(state, ex.diagram, "low"), learned_params(state, ex.diagram, "high")
    key = jax.random.PRNGKey(seed + 1)

    def run(x):
        params = {"low": low._replace(mu=x[:2]), "high": high._replace(W=x[2:, None])}
        r = rollout(compiled, state, key, episodes=episodes, cycles=cycles, params=params)
        return jnp.mean(r.block_return["low"]), (r.length, r.block_episodes["low"], r.block_episodes["high"])

    x0 = jnp.asarray(point, compiled.precision.compute)
    value_and_grad = jax.jit(jax.value_and_grad(run, has_aux=True))
    (f0, events0), g = value_and_grad(x0)
    forward = jax.jit(run)
    steps = rel_step * np.maximum(np.abs(np.asarray(point, float)), 1.0)
    fd, same = [], True
    for i, h in enumerate(steps):
        e = jnp.zeros_like(x0).at[i].set(h)
        (fp, ev_p), (fm, ev_m) = forward(x0 + e), forward(x0 - e)
        same &= all(np.array_equal(a, b) and np.array_equal(a, c) for a, b, c in zip(events0, ev_p, ev_m))
        fd.append(float((fp - fm) / (2 * h)))
    grad = [float(v) for v in np.asarray(g)]
    return GradientCheck(PARAMS, tuple(float(p) for p in point), grad, fd, max_rel_err(grad, fd), float(f0),
                         [float(h) for h in steps], bool(same))
