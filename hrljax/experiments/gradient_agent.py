"""The two-level ship-steering agent whose low-level gains learn by gradient, against the thesis's.

``h-grad``: the thesis's two-level diagram (Fig. 5.3: ``high`` chooses a reference point, ``f1``
the angle error, ``f2 = cos(dtheta)`` rewards ``low``), the high level learning by GPOMDP as in
H-PGPE, the low level a deterministic law ``a = -|K_P| dtheta`` (:func:`hrljax.learners.fixed_policy`)
whose gain moves, between learning runs, up the gradient of the low level's mean discounted own
return through rollouts of the whole diagram (:func:`hrljax.gradient_training.gradient_trainer`).
With ``integral=True`` it is H-PI's law ``a = -(|K_P| dtheta + |K_I| EA)`` with the integral over
each low-level episode.

:func:`compare` runs ``h-grad`` and the thesis's H-PGPE and H-PI on the same experiments and
protocol (lock-step: an evaluation, then per epoch a learning run — plus, for ``h-grad``, its
gradient steps — and an evaluation) and counts the env steps each spends learning (learning runs
and gradient rollouts; evaluation excluded), so that curves can be compared at equal budgets.
"""
from __future__ import annotations

import time
from typing import NamedTuple, Sequence

import numpy as np
import optax

from hrljax import Runner, compile_diagram
from hrljax.experiments.experiment import Experiment
from hrljax.experiments.ship_steering import hierarchical, steering_sign
from hrljax.experiments.presets import get_preset
from hrljax.features import identity
from hrljax.gradient_training import gradient_trainer
from hrljax.learners import fixed_policy
from hrljax.policies import abs_linear

INITIAL_GAIN = 1e-3  # |K| has a kink at 0, where its gradient is 0: start just off it (PGPE's std scale)
AGENTS = ("h-grad", "h-pgpe", "h-pi")


def gradient_agent(domain: str = "small", preset: str = "thesis", precision=None, integral: bool = False,
                   gain: float = INITIAL_GAIN) -> Experiment:
    """The ``h-grad`` experiment (module docstring): the low level is a fixed law whose gains
    start at ``gain`` and are trained from outside."""
    p = get_preset(preset)
    n = 2 if integral else 1
    low = fixed_policy(abs_linear(identity(n), sign=steering_sign(p.convention)), [gain] * n, 0.99,
                       name="gains by gradient")
    if integral:
        ex = hierarchical("h-pi", domain, preset, precision, error_integral="low-episode", low_learner=low)
    else:
        ex = hierarchical("h-pgpe", domain, preset, precision, low_learner=low)
    return ex._replace(algorithm="h-grad")


class Curves(NamedTuple):
    """Per-experiment curves ``[experiments, epochs + 1]`` (point 0 before learning)."""

    J: np.ndarray
    L: np.ndarray
    steps: np.ndarray  # env steps spent learning up to each point
    seconds: float


def run_agent(ex: Experiment, *, n_experiments: int, epochs: int, learn_episodes: int, eval_episodes: int,
              seed: int = 0, grad_steps: int = 0, learning_rate: float = 0.01, grad_cycles: int = 600,
              precision=None, progress=None) -> Curves:
    """Lock-step protocol of ``ex``; with ``grad_steps``, that many Adam steps on the low level's
    gains after each learning run, each on one rollout episode of ``grad_cycles`` cycles at most."""
    t0 = time.perf_counter()
    compiled = compile_diagram(ex.diagram, ex.env, precision=precision)
    runner = Runner(compiled, n_experiments=n_experiments, seed=seed)
    state = runner.init()
    trainer = opt = None
    if grad_steps:
        trainer = gradient_trainer(compiled, ["low"], optax.adam(learning_rate), "low", episodes=1,
                                   cycles=grad_cycles)
        opt = trainer.init(state)
    J, L, steps = [], [], [np.zeros(n_experiments)]
    state, m = runner.evaluate(state, eval_episodes)
    J.append(np.asarray(m.J)), L.append(np.asarray(m.L))
    for epoch in range(epochs):
        state, m = runner.learn(state, learn_episodes)
        spent = np.asarray(m.lane_steps, float)
        for _ in range(grad_steps):
            state, opt, g = trainer.step(state, opt)
            spent = spent + np.asarray(g.env_steps, float)
        steps.append(steps[-1] + spent)
        state, m = runner.evaluate(state, eval_episodes)
        J.append(np.asarray(m.J)), L.append(np.asarray(m.L))
        if progress is not None:
            progress(epoch + 1)
    return Curves(np.stack(J, 1), np.stack(L, 1), np.stack(steps, 1), time.perf_counter() - t0)


def compare(*, n_experiments: int = 100, epochs: int = 25, domain: str = "small", seed: int = 0,
            grad_steps: int = 10, learning_rate: float = 0.01, grad_cycles: int = 600, precision="float32",
            agents: Sequence[str] = AGENTS, progress=None) -> dict:
    """``{agent: Curves}`` for ``agents`` on the same experiments (``seed``) and protocol (the
    thesis's learning / evaluation episodes of ``domain``)."""
    out = {}
    for name in agents:
        ex = gradient_agent(domain, precision=precision) if name == "h-grad" else hierarchical(
            name, domain, precision=precision)
        out[name] = run_agent(ex, n_experiments=n_experiments, epochs=epochs, learn_episodes=ex.learn_episodes,
                              eval_episodes=ex.eval_episodes, seed=seed,
                              grad_steps=grad_steps if name == "h-grad" else 0, learning_rate=learning_rate,
                              grad_cycles=grad_cycles, precision=precision,
                              progress=None if progress is None else (lambda e, n=name: progress(n, e)))
    return out
