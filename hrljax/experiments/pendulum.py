r"""Pendulum swing-up and balance (gymnax ``Pendulum-v1``) as a hybrid controller, and a flat baseline.

The env is gymnax's pendulum through :func:`hrljax.envs.from_gymnax`: angle ``theta`` (0 upright),
observation ``[cos theta, sin theta, theta_dot]``, torque ``u`` clipped to ``[-2, 2]``, reward
``-(theta^2 + 0.1 theta_dot^2 + 0.001 u^2)``, 200 steps, never absorbing; its dynamics
``theta'' = a sin theta + b u`` with ``a = 3 g / (2 l) = 15`` and ``b = 3 / (m l^2) = 3``. The
torque is too weak to lift the pendulum directly (``b u_max < a``): it has to be swung up. The
energy

.. math::  E = \tfrac12 \dot\theta^2 + a (\cos\theta - 1), \qquad \dot E = b\, u\, \dot\theta,

is 0 upright at rest and ``-2a`` hanging at rest, so ``u = w \dot\theta (-E) / (2a)`` with ``w > 0``
pumps energy in until ``E`` reaches the upright's.

* ``hierarchical``: a selector between two PGPE controllers, the mode chosen by an event on the
  angle (a hybrid automaton with a known guard)::

      state ──> mode ──(index)──> sel ┌ list 0: swing   (PGPE, u = w f_swing) ┐ ──> action
        └──> feats ───────(data)────> └ list 1: balance (PGPE, u = k . f_bal) ┘
      reward ··(reward)··> swing, balance

  ``mode`` is 1 (balance) while ``|theta| < balance_angle``, else 0 (swing up); ``feats`` computes
  ``[f_swing, theta, theta_dot]`` with ``f_swing = theta_dot (-E) / (2a)``; the swing-up
  controller reads ``f_swing`` (one gain ``w``), the balancing controller ``[theta, theta_dot]``
  (state feedback, two gains ``k``). Both start at zero gains and learn from the env reward of
  the steps in their own mode only (a controller whose list is not selected neither acts,
  records nor fits).
* ``flat``: one PGPE controller ``u = v . [f_swing, theta, theta_dot]`` (three gains, the same
  features, one law everywhere): the same information without the switch.

What the decomposition leaves out: a controller is credited only with the rewards of the steps in
its own mode, so the balancing controller is not charged for a fall that follows once it has
lost the pendulum (the swing-up controller pays for it). A short own horizon for the balancer
(20 steps), a long one for the swing-up (100: pumping pays off late) and a narrow guard keep that
small; a hand-tuned law of this form (``w = 2``, ``k = (-10, -3)``) reaches ``J`` of about -130.

:func:`pendulum_experiment` builds either; ``scripts/pendulum.py`` runs one with the protocol.
"""
from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from hrljax.blocks import control_block, function_block, selector_block
from hrljax.diagram import Diagram
from hrljax.distributions import diag_gaussian_distribution
from hrljax.envs.gymnax_env import from_gymnax
from hrljax.experiments.experiment import Experiment
from hrljax.features import identity, select
from hrljax.learners import adaptive_step, pgpe
from hrljax.policies import deterministic_linear
from hrljax.precision import PrecisionLike, get_precision, index_dtype, real_dtype

AGENTS = ("hierarchical", "flat")
GAMMA = 0.99


def pendulum_env(gamma: float = GAMMA):
    """gymnax's ``Pendulum-v1`` as an hrljax env (horizon 200, never absorbing)."""
    return from_gymnax("Pendulum-v1", gamma=gamma)


def gravity_gain(env) -> float:
    """``a = 3 g / (2 l)`` of the pendulum's params: ``theta'' = a sin theta + b u``."""
    p = env.default_params
    return 1.5 * float(p.g) / float(p.l)


def pendulum_features(a: float):
    """``obs -> [f_swing, theta, theta_dot]``: the energy-pumping feature ``theta_dot (-E) / (2a)``
    (``E = theta_dot^2 / 2 + a (cos theta - 1)``), the angle in ``(-pi, pi]`` and its rate."""
    a = float(a)

    def features(obs):
        cos, sin, rate = obs[0], obs[1], obs[2]
        energy = 0.5 * rate * rate + a * (cos - 1.0)
        return jnp.stack([rate * (-energy) / (2.0 * a), jnp.arctan2(sin, cos), rate]).astype(real_dtype())

    return features


def balance_mode(balance_angle: float):
    """``obs -> [mode]``: 1 (balance) while ``|theta| < balance_angle`` (``cos theta > cos
    balance_angle``), else 0 (swing up), in the index dtype."""
    threshold = float(np.cos(balance_angle))

    def mode(obs):
        return (obs[0] > threshold).astype(index_dtype())[None]

    return mode


def controller(name: str, features, n_features: int, std: float, eps: float, horizon: int, n_episodes_per_fit: int,
               gamma: float = GAMMA):
    """A PGPE control block over the linear law ``u = w . phi``, ``w ~ N(mu, std^2)``, ``mu_0 = 0``,
    adaptive step ``eps``."""
    learner = pgpe(deterministic_linear(features, 1), diag_gaussian_distribution(np.zeros(n_features), std),
                   adaptive_step(eps), gamma)
    return control_block(name, learner, horizon=horizon, n_episodes_per_fit=n_episodes_per_fit)


def pendulum_experiment(agent: str = "hierarchical", balance_angle: float = 0.5, swing_horizon: int = 100,
                        balance_horizon: int = 20,
                        n_episodes_per_fit: int = 10, swing_std: float = 1.0, balance_std: float = 4.0,
                        flat_std: float = 2.0, eps: float = 0.1, learn_episodes: int = 50, eval_episodes: int = 10,
                        epochs: int = 20, gamma: float = GAMMA, precision: PrecisionLike = None) -> Experiment:
    """The ``agent`` in :data:`AGENTS` on gymnax's pendulum (see the module docstring).

    ``balance_angle``: the guard ``|theta| < balance_angle`` of the balancing mode (radians);
    ``swing_horizon`` / ``balance_horizon``: the own horizons of the hierarchical agent's
    controllers (the flat one's is the env's, 200); each controller fits every
    ``n_episodes_per_fit`` own episodes with the adaptive step ``eps``; ``*_std``: the initial
    exploration std of the gains. ``learn_episodes`` / ``eval_episodes``: env episodes per
    learning / evaluation run, ``epochs`` the protocol's default.
    """
    if agent not in AGENTS:
        raise ValueError(f"unknown pendulum agent {agent!r}; choose one of {AGENTS}")
    if not 0.0 < balance_angle < np.pi:
        raise ValueError(f"balance_angle must lie in (0, pi) radians, got {balance_angle!r}")
    precision = get_precision(precision)
    env = pendulum_env(gamma)
    feats = pendulum_features(gravity_gain(env))
    dg = Diagram(f"pendulum-{agent}")
    dg.add(function_block("feats", feats, params="[f_swing, theta, theta_dot]"), inputs=[Diagram.STATE])
    if agent == "hierarchical":
        swing = controller("swing", select([0]), 1, swing_std, eps, swing_horizon, n_episodes_per_fit, gamma)
        balance = controller("balance", select([1, 2]), 2, balance_std, eps, balance_horizon, n_episodes_per_fit, gamma)
        dg.add(function_block("mode", balance_mode(balance_angle), params=f"|theta| < {balance_angle:g}"),
               inputs=[Diagram.STATE])
        dg.add(selector_block("sel", [[swing], [balance]]), inputs=["mode", "feats"])
        dg.connect_reward(Diagram.REWARD, "swing")
        dg.connect_reward(Diagram.REWARD, "balance")
    else:
        flat = controller("agent", identity(3), 3, flat_std, eps, env.horizon, n_episodes_per_fit, gamma)
        dg.add(flat, inputs=["feats"], reward=Diagram.REWARD)
    return Experiment(agent, "pendulum", "-", dg, env, learn_episodes, eval_episodes, epochs, precision)
