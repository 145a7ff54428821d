"""The thesis's flat (non-hierarchical) ship-steering baselines as diagrams (thesis §5.2).

One control block ``agent`` reads the env state (``Diagram.STATE``), is rewarded by the env
reward (``Diagram.REWARD``) and steers the ship directly; its own horizon is the env's (5000),
its gamma 0.99. Features: one tiling of 5 x 5 x 6 tiles over x in [0, 150], y in [0, 150],
theta in [-pi, pi] (theta_dot ignored) -> 150 one-hot features.

* ``gpomdp``: diagonal Gaussian a ~ N(w . phi, sigma^2), w = 0, sigma = 0.03 learned (std in
  the parameter vector), GPOMDP with the adaptive step eps = 1e-5, fit every 40 episodes,
  evaluation 40 episodes; the M-2018 score aliasing when the preset says so. Its step buffer
  holds 40 x 5000 rows (19.2 MB per experiment in float64) of which ~4 000 are valid; the fit
  walks only the valid rows, one at a time (``row_walk``), with a baseline table bounded by the
  horizon (``max_episode_steps``).
* ``pgpe`` / ``reps`` / ``rwr``: deterministic a = w . phi, theta = w ~ N(mu, diag sigma^2)
  (150-D), mu = 0, sigma = 0.4; PGPE with the adaptive step eps = 1.5, REPS with KL bound 1.0,
  RWR with beta = 0.7; fit every 20 episodes, evaluation 20 episodes.

Every learning run is 200 env episodes (one epoch), 25 epochs.
"""
from __future__ import annotations

import math

import numpy as np

from hrljax.blocks.control import control_block
from hrljax.diagram import Diagram
from hrljax.distributions import diag_gaussian_distribution
from hrljax.envs import ship_steering
from hrljax.experiments.experiment import Experiment
from hrljax.experiments.presets import Preset, get_preset
from hrljax.features import Features, tiles
from hrljax.learners import Learner, adaptive_step, gpomdp, pgpe, reps, rwr
from hrljax.policies import deterministic_linear, diag_gaussian
from hrljax.precision import PrecisionLike, get_precision

FLAT = ("gpomdp", "pgpe", "reps", "rwr")
FLAT_DOMAINS = ("small",)
GAMMA = 0.99
LEARN_EPISODES = 200


def flat_features() -> Features:
    """The thesis's flat tiling: 5 x 5 x 6 tiles over [0, 150] x [0, 150] x [-pi, pi]."""
    return tiles([0.0, 0.0, -math.pi], [150.0, 150.0, math.pi], [5, 5, 6])


def flat(algorithm: str = "gpomdp", domain: str = "small", preset: str | Preset = "thesis",
         n_episodes_per_fit: int | None = None, eval_episodes: int | None = None,
         learn_episodes: int = LEARN_EPISODES, precision: PrecisionLike = None) -> Experiment:
    """The thesis's flat baseline ``algorithm`` in ``FLAT`` on ``domain`` (thesis §5.2).

    ``n_episodes_per_fit``, ``eval_episodes`` and ``learn_episodes`` override the thesis values
    (40/40 for GPOMDP, 20/20 otherwise; 200) — for quick tests only. ``precision``: the policy
    the diagram is compiled with (see :func:`hrljax.experiments.ship_steering.hierarchical`).
    """
    if algorithm not in FLAT:
        raise ValueError(f"unknown flat algorithm {algorithm!r}; choose one of {FLAT}")
    if domain not in FLAT_DOMAINS:
        raise ValueError(f"the thesis has flat baselines only on {FLAT_DOMAINS}, got domain {domain!r}")
    p = get_preset(preset) if isinstance(preset, str) else preset
    precision = get_precision(precision)
    env = ship_steering(domain, convention=p.convention)
    phi = flat_features()
    if algorithm == "gpomdp":
        policy = diag_gaussian(phi, np.zeros((1, phi.n_features)), 0.03)
        learner = gpomdp(policy, adaptive_step(1e-5), GAMMA, aliasing=p.gpomdp_aliasing,
                         max_episode_steps=env.horizon, row_walk=True)
        fit_every, n_eval = 40, 40
    else:
        policy = deterministic_linear(phi, 1)
        dist = diag_gaussian_distribution(np.zeros(phi.n_features), 0.4)
        if algorithm == "pgpe":
            learner = pgpe(policy, dist, adaptive_step(1.5), GAMMA)
        elif algorithm == "reps":
            learner = reps(policy, dist, 1.0, GAMMA)
        else:
            learner = rwr(policy, dist, 0.7, GAMMA)
        fit_every, n_eval = 20, 20
    if n_episodes_per_fit is not None:
        fit_every = n_episodes_per_fit
    if eval_episodes is not None:
        n_eval = eval_episodes
    return flat_experiment(algorithm, learner, fit_every, n_eval, env, domain, p.name, learn_episodes, precision)


def flat_experiment(algorithm: str, learner: Learner, n_episodes_per_fit: int, eval_episodes: int, env, domain: str,
                    preset_name: str, learn_episodes: int, precision) -> Experiment:
    """The flat diagram around ``learner``: one control block ``agent`` on the env state and reward
    (horizon the env's, a fit every ``n_episodes_per_fit`` own episodes), named ``flat-<algorithm>-<domain>``."""
    agent = control_block("agent", learner, horizon=env.horizon, n_episodes_per_fit=n_episodes_per_fit)
    dg = Diagram(f"flat-{algorithm}-{domain}")
    dg.add(agent, inputs=[Diagram.STATE], reward=Diagram.REWARD)
    return Experiment(algorithm, domain, preset_name, dg, env, learn_episodes, eval_episodes, precision=precision)
