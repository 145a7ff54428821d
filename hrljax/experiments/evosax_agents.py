"""Ship-steering agents whose parameter search is an evosax strategy (optional extra ``hrljax[evosax]``).

Two algorithm families, NAME a key of ``evosax.algorithms.distribution_based_algorithms``
(case-sensitive, e.g. ``SNES``, ``CMA_ES``, ``Open_ES``):

* ``evosax-NAME``: the flat PGPE baseline (thesis §5.2) with the strategy in place of PGPE: the
  same deterministic policy ``a = w . phi`` over the 150 tile features, the strategy's initial
  mean ``w = 0`` and std 0.4 (PGPE's ``N(0, 0.4^2 I)``), one candidate per own episode with a
  population of 20 (PGPE's fit every 20 episodes), 20 evaluation episodes, 200 learning episodes
  per epoch;
* ``h-evosax-NAME``: the two-level H-PGPE agent with the strategy in place of the low level's PGPE:
  the same gain ``a = -|K| dtheta`` (sign flipped in the robotics convention), initial mean
  ``K = 0`` (PGPE's), std 0.05, a population of 10 (the low level's fit every 10 own episodes);
  the high level is H-PGPE's GPOMDP. Not PGPE's std 1e-3: PGPE's adaptive step moves its mean by
  0.022 per fit whatever its std, whereas an evolution strategy's steps scale with its std
  (measured with SNES, 8 experiments, 2 epochs of 60 learning episodes: mean |K| 0.003 from std
  1e-3, 0.33 from 0.05). 0.05 is the std floor docs/learners.md gives CEM on this low level for
  the same reason.

The strategy's other hyper-parameters are evosax's defaults; strategies without an initial std
to set (``params.std_init`` or a ``std_schedule`` argument) start from evosax's default std.
Fitness = -J (evosax minimises).
"""
from __future__ import annotations

from typing import Optional

import numpy as np

from hrljax.experiments.experiment import Experiment
from hrljax.experiments.presets import Preset, get_preset
from hrljax.precision import PrecisionLike, get_precision

FLAT_PREFIX = "evosax-"
HIERARCHICAL_PREFIX = "h-evosax-"
FLAT_STD, FLAT_POPULATION, FLAT_EVAL_EPISODES = 0.4, 20, 20
LOW_STD, LOW_POPULATION = 0.05, 10


def evosax_name(algorithm: str) -> Optional[str]:
    """The strategy NAME of ``evosax-NAME`` / ``h-evosax-NAME``; ``None`` for other algorithms."""
    for prefix in (HIERARCHICAL_PREFIX, FLAT_PREFIX):
        if algorithm.startswith(prefix):
            return algorithm[len(prefix):]
    return None


def check_evosax_algorithm(algorithm: str) -> Optional[str]:
    """``None`` when ``algorithm`` is a runnable ``evosax-NAME`` / ``h-evosax-NAME``, else one line
    saying why not (evosax not installed, or NAME not one of its distribution-based strategies)."""
    from hrljax.learners.evosax_strategy import distribution_based_names

    try:
        names = distribution_based_names()
    except ImportError:
        return (f"--algorithm {algorithm} needs evosax, which is not installed: pip install 'hrljax[evosax]' "
                "(evosax>=0.3,<0.4)")
    if evosax_name(algorithm) not in names:
        return (f"unknown evosax strategy {evosax_name(algorithm)!r} in --algorithm {algorithm}; choose one of "
                f"{', '.join(names)} (case-sensitive)")
    return None


def _learner(name: str, policy, mean, population: int, std: float, gamma: float):
    from evosax.algorithms import distribution_based_algorithms

    from hrljax.learners.evosax_strategy import evosax_strategy, std_settable

    std = std if std_settable(distribution_based_algorithms[name]) else None
    return evosax_strategy(name, policy, mean, population, std=std, gamma=gamma)


def flat_evosax(name: str, domain: str = "small", preset: str | Preset = "thesis",
                learn_episodes: Optional[int] = None, precision: PrecisionLike = None) -> Experiment:
    """``evosax-NAME``: the flat PGPE baseline with the evosax strategy ``name`` (module docstring)."""
    from hrljax.envs import ship_steering
    from hrljax.experiments.flat import FLAT_DOMAINS, GAMMA, LEARN_EPISODES, flat_experiment, flat_features
    from hrljax.policies import deterministic_linear

    if domain not in FLAT_DOMAINS:
        raise ValueError(f"the thesis has flat baselines only on {FLAT_DOMAINS}, got domain {domain!r}")
    p = get_preset(preset) if isinstance(preset, str) else preset
    env = ship_steering(domain, convention=p.convention)
    phi = flat_features()
    learner = _learner(name, deterministic_linear(phi, 1), np.zeros(phi.n_features), FLAT_POPULATION, FLAT_STD, GAMMA)
    return flat_experiment(FLAT_PREFIX + name, learner, FLAT_POPULATION, FLAT_EVAL_EPISODES, env, domain, p.name,
                           learn_episodes or LEARN_EPISODES, get_precision(precision))


def hierarchical_evosax(name: str, domain: str = "small", preset: str | Preset = "thesis",
                        precision: PrecisionLike = None) -> Experiment:
    """``h-evosax-NAME``: H-PGPE with the evosax strategy ``name`` at the low level (module docstring)."""
    from hrljax.experiments.ship_steering import LOW_GAMMA, hierarchical, steering_sign
    from hrljax.features import identity
    from hrljax.policies import abs_linear

    p = get_preset(preset) if isinstance(preset, str) else preset
    low = _learner(name, abs_linear(identity(1), sign=steering_sign(p.convention)), np.zeros(1), LOW_POPULATION,
                   LOW_STD, LOW_GAMMA)
    return hierarchical("h-pgpe", domain, p, precision, low_learner=low)


def evosax_experiment(algorithm: str, domain: str = "small", preset: str | Preset = "thesis",
                      precision: PrecisionLike = None) -> Experiment:
    """``evosax-NAME`` or ``h-evosax-NAME`` on ``domain``; a ValueError (or ImportError without
    evosax) says what is wrong."""
    problem = check_evosax_algorithm(algorithm)
    if problem is not None:
        from hrljax.learners.evosax_strategy import distribution_based_names

        distribution_based_names()  # the ImportError itself, when evosax is missing
        raise ValueError(problem)
    name = evosax_name(algorithm)
    if algorithm.startswith(HIERARCHICAL_PREFIX):
        return hierarchical_evosax(name, domain, preset, precision)
    return flat_evosax(name, domain, preset, precision=precision)
