"""The thesis protocol on a ship-steering :class:`~hrljax.experiments.ship_steering.Experiment`:
evaluate, then ``epochs`` x (learn, evaluate), with the thesis's trajectory points.

A thin layer over the generic driver :func:`hrljax.protocol.run_protocol` (checkpoints, resume,
divergence, progress bar: see there), which runs any compiled diagram; this module fills in the
experiment's diagram, precision, epochs and episodes, and its campaign name and settings.
"""
from __future__ import annotations

from typing import Callable, Optional, Sequence

from hrljax import protocol
from hrljax.cluster_run import Share
from hrljax.compile import compile_diagram
from hrljax.engine.advance import Recording
from hrljax.engine.runner import Runner
from hrljax.experiments.experiment import Experiment
from hrljax.protocol import (Results, Stopped, check_precision, compact_fits, diverged_lanes, latest_checkpoint,
                             load_checkpoint_manifest)

THESIS_TRAJECTORY_POINTS = (0, 3, 12, 24)

__all__ = ["THESIS_TRAJECTORY_POINTS", "Results", "Stopped", "check_precision", "compact_fits", "diverged_lanes",
           "latest_checkpoint", "load_checkpoint_manifest", "make_runner", "run_protocol"]


def make_runner(exp: Experiment, n_experiments: int, seed: int = 0, first_experiment: int = 0,
                record: Optional[Recording] = None, experiment_ids=None, deterministic_evaluation: bool = False,
                devices=None, share: Optional[Share] = None) -> Runner:
    """A runner for ``exp`` in its precision, recording what ``record`` asks for (nothing when ``None``);
    ``experiment_ids``, ``devices`` and ``deterministic_evaluation`` as :class:`~hrljax.Runner` and
    :func:`~hrljax.compile_diagram` take them. With ``share`` (a :class:`~hrljax.cluster_run.Share`
    of a run shared by several processes) the arguments describe the whole run and the runner
    runs this process's lanes (on its ``devices``)."""
    if share is not None:
        n_experiments, first_experiment, experiment_ids, record = share.local(
            n_experiments, first_experiment, experiment_ids, Recording() if record is None else record)
    compiled = compile_diagram(exp.diagram, exp.env, precision=exp.precision,
                               deterministic_evaluation=deterministic_evaluation)
    return Runner(compiled, n_experiments, seed=seed, first_experiment=first_experiment,
                  record=Recording() if record is None else record, experiment_ids=experiment_ids, devices=devices)


def run_protocol(exp: Experiment, n_experiments: int = 100, epochs: Optional[int] = None, seed: int = 0,
                 first_experiment: int = 0, progress: bool = True, learn_episodes: Optional[int] = None,
                 eval_episodes: Optional[int] = None, *, runner: Optional[Runner] = None, record=None,
                 trajectory_points: Sequence[int] = THESIS_TRAJECTORY_POINTS, checkpoint: Optional[str] = None,
                 resume: bool = False, campaign: Optional[str] = None,
                 on_epoch: Optional[Callable[[int], None]] = None,
                 transform_state: Optional[Callable] = None, sync_every: int = 5, experiment_ids=None,
                 settings: Optional[dict] = None, share: Optional[Share] = None) -> Results:
    """Run ``exp`` for ``n_experiments`` experiments and return its evaluation curves.

    ``epochs``, ``learn_episodes``, ``eval_episodes`` default to the experiment's; ``runner``: a
    runner built by :func:`make_runner` for the same experiment and settings (reused, and compiled
    only if it has not been yet; checked against ``n_experiments``, ``seed`` and
    ``first_experiment``), built here when ``None``; ``record``: a
    :class:`~hrljax.Recording` for the runner built here (ignored with ``runner``); the
    trajectories are kept at ``trajectory_points`` (thesis: 0, 3, 12, 24); ``campaign`` defaults
    to ``"<algorithm>-<domain>"``; ``settings``: more settings a checkpoint records and checks (e.g.
    hyper-parameter overrides); ``share``: this process's part of a run shared by several processes
    (the other arguments then describe the whole run). The other arguments are
    :func:`hrljax.protocol.run_protocol`'s.
    """
    if runner is None:
        runner = make_runner(exp, n_experiments, seed, first_experiment, record, experiment_ids, share=share)
    return protocol.run_protocol(
        runner.compiled, runner=runner, n_experiments=n_experiments,
        epochs=exp.epochs if epochs is None else epochs,
        learn_episodes=exp.learn_episodes if learn_episodes is None else learn_episodes,
        eval_episodes=exp.eval_episodes if eval_episodes is None else eval_episodes,
        seed=seed, first_experiment=first_experiment, trajectory_points=trajectory_points, progress=progress,
        checkpoint=checkpoint, resume=resume, campaign=campaign or f"{exp.algorithm}-{exp.domain}",
        settings={"algorithm": exp.algorithm, "domain": exp.domain, "preset": exp.preset, **(settings or {})},
        experiment_ids=experiment_ids,
        description=f"{exp.algorithm}/{exp.domain}", on_epoch=on_epoch, transform_state=transform_state,
        sync_every=sync_every, share=share)
