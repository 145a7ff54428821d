"""The thesis's ship-steering agents as diagrams (thesis §5.2–5.5).

Hierarchical agents (thesis Fig. 5.3 / 5.4): a high-level control block ``high`` chooses a
reference point ``p = (x_ref, y_ref)`` from the state; ``f1`` turns it into the angle error
``dtheta``; ``f2 = cos(dtheta)`` rewards the low-level control block ``low``, which steers with
``a = -|K_P| dtheta`` (H-PGPE), ``a = -(|K_P| dtheta + |K_I| EA)`` (H-PI, with the error
accumulator ``ea``) or a Gaussian ``a ~ N(w dtheta, sigma^2)`` (H-GPOMDP). The reward accumulator
``acc`` sums the env reward while the high level sleeps; both it and ``high`` wake on ``low``'s
alarm (the end of a low-level episode).
"""
from __future__ import annotations

from typing import NamedTuple, Optional

import jax.numpy as jnp
import numpy as np

from hrljax.blocks.accumulators import error_accumulator, reward_accumulator
from hrljax.blocks.control import control_block
from hrljax.blocks.function import function_block
from hrljax.diagram import Diagram
from hrljax.distributions import diag_gaussian_distribution
from hrljax.envs import ship_steering
from hrljax.envs.ship_steering import wrap_angle
from hrljax.experiments.experiment import Experiment
from hrljax.experiments.presets import Preset, get_preset
from hrljax.features import constant, identity
from hrljax.learners import Learner, adaptive_step, gpomdp, pgpe
from hrljax.policies import abs_linear, diag_gaussian
from hrljax import trig
from hrljax.precision import PrecisionLike, get_precision

HIERARCHICAL = ("h-pgpe", "h-pi", "h-gpomdp")
DOMAINS = ("small", "regular")
LOW_GAMMA = 0.99
HORIZON = 100


class _Domain(NamedTuple):
    high_mean: tuple
    high_std: tuple
    high_eps: float
    high_fit: int
    learn_episodes: int
    eval_episodes: int


_DOMAIN = {
    "small": _Domain((75.0, 75.0), (40.0, 40.0), 10.0, 20, 200, 20),
    "regular": _Domain((500.0, 500.0), (255.0, 255.0), 50.0, 40, 800, 50),
}


def angle_error(convention: str):
    """f1: ``dtheta = wrap(beta - theta_m)``, ``beta = atan2(y_ref - y, x_ref - x)``;
    ``theta_m = wrap(pi/2 - theta)`` in the nautical convention, ``theta`` in the robotics one."""
    nautical = convention == "nautical"

    def f1(reference, state):
        beta = wrap_angle(trig.atan2(reference[1] - state[1], reference[0] - state[0]))
        theta = wrap_angle(jnp.pi / 2 - state[2]) if nautical else state[2]
        return jnp.reshape(wrap_angle(beta - theta), (1,))

    return f1


def cos_reward(dtheta):
    """f2: the low level's reward ``cos(dtheta)``."""
    return trig.cos(dtheta)


ERROR_INTEGRALS = ("none", "low-episode", "episode")


def steering_sign(convention: str) -> float:
    """The sign of the low level's law ``a = sign |K| . (dtheta, EA)``: ``-1`` in the nautical
    convention (theta grows clockwise), ``+1`` in the robotics one."""
    return -1.0 if convention == "nautical" else 1.0


def thesis_low_learner(algorithm: str, preset: Preset) -> Learner:
    """The thesis's low-level learner of ``algorithm`` in ``HIERARCHICAL``: PGPE over the gain(s)
    of ``a = -|K| . s`` (sign flipped in the robotics convention, :func:`steering_sign`),
    ``theta ~ N(0, (1e-3)^2 I)``, adaptive step 5e-4 (H-PGPE, H-PI), or GPOMDP over
    ``a ~ N(w dtheta, (5e-3)^2)`` (H-GPOMDP)."""
    if algorithm == "h-gpomdp":
        low_policy = diag_gaussian(identity(1), np.zeros((1, 1)), 5e-3)
        return gpomdp(low_policy, adaptive_step(1e-3), LOW_GAMMA, aliasing=preset.gpomdp_aliasing)
    n = 2 if algorithm == "h-pi" else 1
    return pgpe(abs_linear(identity(n), sign=steering_sign(preset.convention)),
                diag_gaussian_distribution(np.zeros(n), np.full(n, 1e-3)), adaptive_step(5e-4), LOW_GAMMA)


def hierarchical(algorithm: str = "h-pgpe", domain: str = "small", preset: str | Preset = "thesis",
                 precision: PrecisionLike = None, low_learner: Optional[Learner] = None,
                 error_integral: str = "none") -> Experiment:
    """The thesis's two-level agent ``algorithm`` in ``HIERARCHICAL`` on ``domain``, compiled with
    ``precision`` (a name of :data:`hrljax.precision.PRECISIONS` or a
    :class:`~hrljax.precision.Precision`; ``None``: :func:`hrljax.compile_diagram`'s default).

    ``error_integral`` (H-PI only): what H-PI's error accumulator ``ea`` integrates. ``"none"``
    (the thesis runs): it has no alarm, so it is cleared every cycle and ``EA = 0``;
    ``"low-episode"``: it wakes on ``low``'s alarm, so ``EA`` is the sum of ``dtheta`` over the
    current low-level episode; ``"episode"``: over the whole env episode.

    ``low_learner``: a :class:`~hrljax.learners.Learner` replacing the low level's (same control
    block: horizon 100, a fit every 10 own episodes; its input is ``dtheta``, and ``(dtheta, EA)``
    for ``"h-pi"``); the experiment's algorithm is then ``"<algorithm>[low=<learner name>]"``.
    ``None``: the thesis's learner.
    """
    if low_learner is not None and not isinstance(low_learner, Learner):
        raise ValueError(f"hierarchical: low_learner must be an hrljax Learner, got {type(low_learner).__name__}")
    if algorithm not in HIERARCHICAL:
        raise ValueError(f"unknown hierarchical algorithm {algorithm!r}; choose one of {HIERARCHICAL}")
    if error_integral not in ERROR_INTEGRALS:
        raise ValueError(f"unknown error_integral {error_integral!r}; choose one of {ERROR_INTEGRALS}")
    if error_integral != "none" and algorithm != "h-pi":
        raise ValueError(f"error_integral={error_integral!r} needs the H-PI agent (it has the error accumulator), "
                         f"not {algorithm!r}")
    if domain not in DOMAINS:
        raise ValueError(f"unknown domain {domain!r}; choose one of {DOMAINS}")
    p = get_preset(preset) if isinstance(preset, str) else preset
    precision = get_precision(precision)
    d = _DOMAIN[domain]
    env = ship_steering(domain, convention=p.convention)

    high_policy = diag_gaussian(constant(), np.asarray(d.high_mean, dtype=float)[:, None], d.high_std)
    high = control_block(
        "high", gpomdp(high_policy, adaptive_step(d.high_eps), p.high_gamma, aliasing=p.gpomdp_aliasing),
        horizon=HORIZON, n_episodes_per_fit=d.high_fit)

    name = algorithm if low_learner is None else f"{algorithm}[low={low_learner.name}]"
    if low_learner is None:
        low_learner = thesis_low_learner(algorithm, p)
    low = control_block("low", low_learner, horizon=HORIZON, n_episodes_per_fit=10)

    dg = Diagram(f"{name}-{domain}")
    dg.add(reward_accumulator("acc", gamma=p.high_gamma, formula=p.reward_formula),
           inputs=[Diagram.REWARD], alarms=["low"])
    dg.add(high, inputs=[Diagram.STATE], reward="acc", alarms=["low"])
    dg.add(function_block("f1", angle_error(p.convention), params="angle error"), inputs=["high", Diagram.STATE])
    dg.add(function_block("f2", cos_reward, params="cos(dtheta)"), inputs=["f1"])
    low_inputs = ["f1"]
    if algorithm == "h-pi":
        if error_integral == "none":
            dg.add(error_accumulator("ea"), inputs=["f1"])  # no alarm: EA = 0, as in the thesis runs
        elif error_integral == "low-episode":
            dg.add(error_accumulator("ea"), inputs=["f1"], alarms=["low"])
        else:
            dg.add(error_accumulator("ea", window="episode"), inputs=["f1"])
        low_inputs.append("ea")
    dg.add(low, inputs=low_inputs, reward="f2")
    return Experiment(name, domain, p.name, dg, env, d.learn_episodes, d.eval_episodes, precision=precision)


FLAT = ("gpomdp", "pgpe", "reps", "rwr")
ALGORITHMS = HIERARCHICAL + FLAT
