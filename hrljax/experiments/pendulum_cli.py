"""Command line of ``scripts/pendulum.py``: one pendulum agent (:mod:`hrljax.experiments.pendulum`) run
with the evaluate / learn protocol, results as data.

Writes ``OUT/pendulum-<agent>/``: ``metrics.npz`` (``J``, ``L``: ``[experiments, epochs + 1]``, in
the run's real dtype), ``summary.json`` (settings, timings, mean curves, the learned gains' means,
the precision policy, the ``jax`` / ``jaxlib`` versions) and ``J.png``; then
``OUT/pendulum-J.png``, the J curves of every agent whose directory is in ``OUT`` (so a
hierarchical and a flat run into the same ``OUT`` are drawn side by side). Bad arguments exit with
status 2 and one line on stderr, before anything is written; the directory appears only when
complete. gymnax must be installed (``pip install 'hrljax[gymnax]'``).
"""
from __future__ import annotations

import os
import shutil
from typing import Optional, Sequence

import numpy as np

from hrljax.checkpoint import write_json
from hrljax.compile_cache import enable_compile_cache
from hrljax.experiments.arguments import OneLineParser, add_run_arguments, check_run_arguments, usage_error
from hrljax.experiments.cli import (add_compile_cache_argument, add_precision_argument, check_precision_argument,
                                    enable_precision)
from hrljax.experiments.result_dirs import commit_results, finite_experiments, run_summary, staging, writable_parent, write_metrics
from hrljax.experiments.pendulum import AGENTS, pendulum_experiment
from hrljax.precision import get_precision

DEFAULT_PRECISION = "float32"  # gymnax's own dtype
LEARNED = {"hierarchical": ("swing", "balance"), "flat": ("agent",)}


def build_parser(prog: str = "pendulum.py") -> OneLineParser:
    p = OneLineParser(prog=prog, description="Run the pendulum swing-up agents on gymnax's Pendulum-v1 (hybrid "
                      "swing-up/balance selector, or one flat PGPE controller) and save their curves.")
    p.add_argument("--agent", default="hierarchical", metavar="NAME",
                   help=f"agent: one of {', '.join(AGENTS)} (default hierarchical)")
    add_run_arguments(p, epochs=20, results="pendulum-<agent>")
    p.add_argument("--learn-episodes", type=int, default=None, help="env episodes per learning run (default 50)")
    p.add_argument("--eval-episodes", type=int, default=None, help="env episodes per evaluation run (default 10)")
    add_precision_argument(p)
    p.set_defaults(precision=DEFAULT_PRECISION)
    p.add_argument("--deterministic-evaluation", action="store_true",
                   help="evaluate the policies at their means (default: sampling them, as during learning)")
    add_compile_cache_argument(p)
    p.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")
    return p


def _check(args, prog: str) -> None:
    if args.agent not in AGENTS:
        usage_error(prog, f"unknown --agent {args.agent!r}; choose one of {', '.join(AGENTS)}")
    check_precision_argument(args.precision, prog)
    check_run_arguments(args, prog)


def learned_means(res, exp) -> dict:
    """``{block: {"mu": [...], "std": [...]}}``: each PGPE controller's distribution, mean over the
    experiments that did not diverge."""
    from hrljax.parameters import learned_params

    keep = ~np.asarray(res.diverged if res.diverged is not None else np.zeros(res.J.shape[0], bool), bool)
    out = {}
    for name in LEARNED[exp.algorithm]:
        rho = learned_params(res.state, exp.diagram, name)
        out[name] = {field: [round(float(v), 4) for v in np.asarray(getattr(rho, field))[keep].mean(axis=0)]
                     for field in ("mu", "std")} if keep.any() else {}
    return out


def stage(res, exp, args, target: str) -> str:
    """Write ``metrics.npz``, ``summary.json`` and ``J.png`` into a new temporary directory next to
    ``target``; returns its path."""
    from hrljax.plotting import plot_curves

    with staging(target) as tmp:
        precision = get_precision(res.precision or exp.precision)
        write_metrics(tmp, res, precision.real)
        finite = finite_experiments(res)
        summary = {
            "agent": args.agent, "env": exp.env.name, "gamma": exp.env.gamma, "horizon": exp.env.horizon,
            "experiments": args.experiments, "first_experiment": args.first_experiment, "epochs": args.epochs,
            "seed": args.seed, "learn_episodes": args.learn_episodes or exp.learn_episodes,
            "eval_episodes": args.eval_episodes or exp.eval_episodes,
            "deterministic_evaluation": bool(args.deterministic_evaluation),
            **run_summary(res, precision, args.first_experiment, finite),
            "learned_mean": learned_means(res, exp),
        }
        write_json(os.path.join(tmp, "summary.json"), summary)
        plot_curves({args.agent: res.J[finite]}, f"J (discounted return, γ = {exp.env.gamma:g})",
                    os.path.join(tmp, "J.png"), title=f"pendulum, {args.agent}: mean J, 95 % Student-t band")
    return tmp


def plot_agents(out: str) -> Optional[str]:
    """``OUT/pendulum-J.png``: the J curves of every ``OUT/pendulum-<agent>/metrics.npz``; its path,
    or ``None`` when there is none."""
    from hrljax.plotting import plot_curves

    curves = {}
    for agent in AGENTS:
        path = os.path.join(out, f"pendulum-{agent}", "metrics.npz")
        if os.path.exists(path):
            with np.load(path) as m:
                J = np.asarray(m["J"], float)
            curves[agent] = J[np.all(np.isfinite(J), axis=1)]
    if not curves:
        return None
    target = os.path.join(out, "pendulum-J.png")
    plot_curves(curves, "J (discounted return)", target, title="gymnax Pendulum-v1: mean J, 95 % Student-t band")
    return target


def main(argv: Optional[Sequence[str]] = None, prog: str = "pendulum.py") -> int:
    args = build_parser(prog).parse_args(argv)
    _check(args, prog)
    enable_precision(args.precision)  # first, before any array is created
    enable_compile_cache(not args.no_compile_cache)
    try:
        exp = pendulum_experiment(args.agent, precision=args.precision)
    except ImportError as err:
        usage_error(prog, str(err).splitlines()[0])
    from hrljax.experiments.protocol import make_runner, run_protocol

    runner = make_runner(exp, args.experiments, args.seed, args.first_experiment,
                         deterministic_evaluation=args.deterministic_evaluation)
    created = writable_parent(args.out, prog)
    target = os.path.join(args.out, f"pendulum-{args.agent}")
    try:
        res = run_protocol(exp, args.experiments, args.epochs, args.seed, args.first_experiment,
                           progress=not args.no_progress, learn_episodes=args.learn_episodes,
                           eval_episodes=args.eval_episodes, runner=runner, campaign=f"pendulum-{args.agent}")
        commit_results(stage(res, exp, args, target), target)
        figure = plot_agents(args.out)
    except BaseException:
        if created:
            shutil.rmtree(args.out, ignore_errors=True)
        raise
    finite = np.all(np.isfinite(res.J), axis=1)
    if finite.any():
        J = res.J[finite].mean(axis=0)
        print(f"wrote {target}: J {J[0]:.1f} -> {J[-1]:.1f} (mean over {int(finite.sum())} experiments), wall "
              f"{res.wall_s:.1f} s (compile {res.compile_s:.1f} s), {res.lane_steps} lane-steps; {figure}")
    else:
        print(f"wrote {target}: every experiment diverged (see summary.json)")
    return 0
