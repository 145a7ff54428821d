"""Gradient training of blocks' parameters by any optax optimiser on a differentiable return.

Why an outer loop and not a learner: a learner's ``fit`` sees only its own dataset (states,
actions, returns), never the dynamics that produced them, so it can only estimate a gradient
from samples (score functions, parameter perturbations). The gradient of a return with respect
to a block's parameters needs the whole diagram between the parameters and the reward — the
environment's dynamics and every block on the way — which only a rollout of the compiled diagram
has (:func:`hrljax.rollout.rollout`). So gradient training is a step *between* the engine's runs:
the engine runs the diagram as usual (other blocks keep learning by their own learners), and
:func:`gradient_trainer` moves the chosen blocks' learned parameters up the gradient of a
differentiable objective of rollouts from the current state, one experiment per lane, vmapped.

Each step, for every lane ``i``: ``theta_i <- theta_i + optax step on -grad J_i(theta_i)``, with
``J_i`` the objective averaged over ``episodes`` rollout episodes drawn with the lane's own key.
"""
from __future__ import annotations

from typing import Callable, NamedTuple, Sequence, Union

import jax
import jax.numpy as jnp
import optax

from hrljax.compile import CompiledDiagram
from hrljax.errors import ConfigError
from hrljax.learners.base import ascent_step
from hrljax.parameters import learned_params, with_learned
from hrljax.precision import within
from hrljax.rollout import Rollout, control_blocks, rollout


class GradientStep(NamedTuple):
    """What one gradient step measured, per lane ``[lanes]``: the objective before the step, the
    gradient's Euclidean norm and the env steps the rollout ran."""

    objective: jax.Array
    grad_norm: jax.Array
    env_steps: jax.Array


class GradientTrainer(NamedTuple):
    """``init(state) -> opt_state`` and ``step(state, opt_state) -> (state, opt_state,
    GradientStep)`` over a batched state (every leaf ``[lanes, ...]``), both jitted."""

    init: Callable
    step: Callable
    blocks: tuple


def _objective_fn(compiled: CompiledDiagram, objective) -> Callable[[Rollout], jax.Array]:
    if callable(objective):
        return objective
    if objective == "env":
        return lambda r: jnp.mean(r.env_return)
    if objective in control_blocks(compiled):
        return lambda r: jnp.mean(r.block_return[objective])
    raise ConfigError(f"gradient_trainer: objective {objective!r} is neither 'env', a control block "
                      f"({', '.join(control_blocks(compiled))}) nor a function of a Rollout")


def gradient_trainer(compiled: CompiledDiagram, blocks: Sequence[str], optimizer: optax.GradientTransformation,
                     objective: Union[str, Callable] = "env", *, episodes: int = 1, cycles: int = None,
                     chunk: int = 100) -> GradientTrainer:
    """Train the learned parameters of ``blocks`` by ``optimizer`` *up* the gradient of ``objective``.

    ``objective``: ``"env"`` (the env's mean discounted return), the name of a control block
    (its mean discounted own return, :class:`~hrljax.rollout.Rollout`), or ``f(rollout) ->
    scalar``; it is maximised. ``episodes``, ``cycles``, ``chunk``: of each step's rollout
    (:func:`hrljax.rollout.rollout`). The rollout's key is split off the lane's own key, so a
    lane's steps draw only from its experiment's randomness.
    """
    dg = compiled.diagram
    blocks = tuple(blocks)
    if not blocks:
        raise ConfigError("gradient_trainer: name at least one block to train")
    known = dg.all_blocks()
    for name in blocks:
        if name not in known or known[name].learned is None:
            raise ConfigError(f"gradient_trainer: {name!r} is not a block with learned parameters (those are "
                              f"{[n for n, b in known.items() if b.learned is not None]})")
    score = _objective_fn(compiled, objective)
    episodes = int(episodes)

    def params_of(lane):
        return {name: learned_params(lane, dg, name) for name in blocks}

    def lane_step(lane, opt_state):
        key, sub = jax.random.split(lane.key)
        lane = lane._replace(key=key)

        def value(params):
            r = rollout(compiled, lane, sub, episodes=episodes, cycles=cycles, params=params, chunk=chunk)
            return score(r), jnp.sum(r.length)

        params = params_of(lane)
        (j, steps), g = jax.value_and_grad(value, has_aux=True)(params)
        params, opt_state = ascent_step(optimizer, params, opt_state, g)
        for name in blocks:
            lane = with_learned(lane, dg, name, params[name])
        norm = jnp.sqrt(sum(jnp.sum(jnp.square(x)) for x in jax.tree_util.tree_leaves(g)))
        return lane, opt_state, GradientStep(j, norm, steps)

    init = jax.jit(within(compiled.precision, jax.vmap(lambda lane: optimizer.init(params_of(lane)))))
    step = jax.jit(within(compiled.precision, jax.vmap(lane_step)))
    return GradientTrainer(init, step, blocks)
