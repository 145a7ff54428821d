"""The thesis protocol (spec §11.1): evaluate, then ``epochs`` x (learn, evaluate).

Every experiment runs inside one jitted ``learn`` and one jitted ``evaluate`` program (compiled
once, reused every epoch); the Python loop only walks the epochs for the progress bar.
"""
from __future__ import annotations

import time
from typing import NamedTuple, Optional

import jax
import numpy as np

from hrljax.compile import compile_diagram
from hrljax.experiments.ship_steering import Experiment
from hrljax.run import Runner


class Results(NamedTuple):
    """``J``, ``L``: float arrays ``[experiments, epochs + 1]`` (point 0 before any learning)."""

    J: np.ndarray
    L: np.ndarray
    wall_s: float
    compile_s: float
    lane_steps: int
    state: object


def run_protocol(exp: Experiment, n_experiments: int = 100, epochs: Optional[int] = None, seed: int = 0,
                 first_experiment: int = 0, progress: bool = True, learn_episodes: Optional[int] = None,
                 eval_episodes: Optional[int] = None) -> Results:
    """Run ``exp`` for ``n_experiments`` experiments and return its evaluation curves."""
    epochs = exp.epochs if epochs is None else epochs
    learn_episodes = exp.learn_episodes if learn_episodes is None else learn_episodes
    eval_episodes = exp.eval_episodes if eval_episodes is None else eval_episodes
    t_start = time.perf_counter()
    runner = Runner(compile_diagram(exp.diagram, exp.env), n_experiments, seed=seed,
                    first_experiment=first_experiment)
    state = runner.init()
    compile_s = runner.compile(state)
    J = np.zeros((n_experiments, epochs + 1), np.float32)
    L = np.zeros((n_experiments, epochs + 1), np.float32)
    lane_steps = 0

    state, m = runner.evaluate(state, eval_episodes)
    J[:, 0], L[:, 0] = np.asarray(m.J), np.asarray(m.L)
    lane_steps += int(np.asarray(m.lane_steps, np.int64).sum())
    bar = _progress(epochs, progress, f"{exp.algorithm}/{exp.domain}")
    for epoch in range(1, epochs + 1):
        state, ml = runner.learn(state, learn_episodes)
        state, m = runner.evaluate(state, eval_episodes)
        J[:, epoch], L[:, epoch] = np.asarray(m.J), np.asarray(m.L)
        lane_steps += int(np.asarray(ml.lane_steps, np.int64).sum() + np.asarray(m.lane_steps, np.int64).sum())
        if bar is not None:
            bar.set_postfix(J=f"{J[:, epoch].mean():.1f}", L=f"{L[:, epoch].mean():.0f}")
            bar.update(1)
    if bar is not None:
        bar.close()
    jax.block_until_ready(state)
    return Results(J, L, time.perf_counter() - t_start, compile_s, lane_steps, state)


def _progress(total: int, enabled: bool, desc: str):
    if not enabled or total == 0:
        return None
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, unit="epoch", leave=True)
