"""Command line of ``scripts/ship_steering.py``: one campaign of the thesis, results as data.

Writes ``OUT/<algorithm>-<domain>/``: ``metrics.npz`` (``J``, ``L``: ``[experiments, epochs+1]``,
in the run's real dtype), ``summary.json`` (settings, timings, mean curves, the precision policy and
the ``jax`` / ``jaxlib`` versions), ``J.png``, ``L.png`` and ``diagram.png``. Bad arguments exit
with status 2 and one line on stderr, before anything is written; the output directory appears
only when complete.

``--precision`` chooses the precision policy (:mod:`hrljax.precision`; default
:data:`hrljax.experiments.presets.DEFAULT_PRECISION`). When it needs 64-bit dtypes the command
line switches JAX's x64 mode on right after reading its arguments, before any array exists.

JAX's persistent compilation cache is on (:mod:`hrljax.compile_cache`; ``--no-compile-cache`` or
``HRLJAX_COMPILE_CACHE=0`` switch it off): a second launch of the same command loads its programs
instead of compiling them. ``summary.json`` records the cache directory (``compile_cache``, ``null``
when off).
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
from typing import Optional, Sequence

import numpy as np

from hrljax.checkpoint import write_npz
from hrljax.compile_cache import enable_compile_cache
from hrljax.errors import ConfigError
from hrljax.grid import grid_lanes, parse_assignment, parse_grid, value_lanes
from hrljax.hyper import check_hyper_values, set_hyper
from hrljax.experiments.arguments import (OneLineParser, add_devices_argument, add_run_arguments, check_run_arguments,
                                          request_devices, run_devices, usage_error)
from hrljax.experiments.cluster_arguments import (add_cluster_arguments, check_cluster_arguments, cluster_total,
                                                  start_cluster)
from hrljax.experiments.evosax_agents import check_evosax_algorithm, evosax_name
from hrljax.experiments.result_dirs import (commit_results, finite_experiments, run_summary, staging, writable_parent,
                                            write_metrics)
from hrljax.experiments.presets import CLI_PRECISIONS, DEFAULT_PRECISION, PRESETS
from hrljax.experiments.catalog import experiment
from hrljax.experiments.ship_steering import ALGORITHMS, DOMAINS
from hrljax.precision import get_precision


def add_precision_argument(p: argparse.ArgumentParser) -> None:
    p.add_argument("--precision", default=DEFAULT_PRECISION, metavar="NAME",
                   help=f"precision policy, one of {', '.join(CLI_PRECISIONS)}: float32 = everything 32-bit; "
                   "float64 = everything 64-bit, as the thesis's numpy code; mixed = the env and the datasets' rows "
                   "32-bit, the learners and their policies 64-bit "
                   f"(default {DEFAULT_PRECISION}). A 64-bit choice switches JAX's x64 mode on")


def check_precision_argument(name: str, prog: str) -> None:
    if name not in CLI_PRECISIONS:
        usage_error(prog, f"unknown --precision {name!r}; choose one of {', '.join(CLI_PRECISIONS)}")


def enable_precision(name: str) -> None:
    """Switch JAX's x64 mode on when the policy ``name`` needs it (call before creating any array)."""
    if get_precision(name).needs_x64:
        import jax

        jax.config.update("jax_enable_x64", True)


def add_compile_cache_argument(p: argparse.ArgumentParser) -> None:
    p.add_argument("--no-compile-cache", action="store_true",
                   help="do not use JAX's persistent compilation cache (default: on, in $XDG_CACHE_HOME/hrljax/jax "
                   "or ~/.cache/hrljax/jax; $JAX_COMPILATION_CACHE_DIR if set; HRLJAX_COMPILE_CACHE=0 also switches "
                   "it off)")


def build_parser(prog: str = "ship_steering.py") -> argparse.ArgumentParser:
    p = OneLineParser(prog=prog, description="Run one ship-steering campaign of the thesis (default: H-PGPE on the "
                "small domain, 100 experiments x 25 epochs, the thesis protocol) and save its curves.")
    p.add_argument("--algorithm", default="h-pgpe", metavar="NAME",
                   help=f"agent: one of {', '.join(ALGORITHMS)} (default h-pgpe); or evosax-NAME (the flat PGPE "
                   "baseline with an evosax strategy in place of PGPE) or h-evosax-NAME (H-PGPE with it at the low "
                   "level), NAME a key of evosax.algorithms.distribution_based_algorithms, e.g. SNES, CMA_ES, Open_ES "
                   "(needs the extra hrljax[evosax])")
    p.add_argument("--domain", default="small", metavar="NAME",
                   help=f"ship-steering domain: one of {', '.join(DOMAINS)} (default small)")
    add_run_arguments(p, epochs=25, results="<algorithm>-<domain>")
    p.add_argument("--preset", default="thesis", metavar="NAME",
                   help=f"options: {', '.join(PRESETS)} — thesis-era maths or the corrected one (default thesis)")
    p.add_argument("--learn-episodes", type=int, default=None,
                   help="env episodes per learning run (default: the thesis protocol for the algorithm)")
    p.add_argument("--eval-episodes", type=int, default=None,
                   help="env episodes per evaluation run (default: the thesis protocol for the algorithm)")
    add_precision_argument(p)
    p.add_argument("--set", action="append", default=[], metavar="BLOCK.PARAM=V", dest="overrides",
                   help="override a hyper-parameter (may repeat), e.g. --set high.eps=20; the thesis agents have "
                   "high.eps and low.eps, the flat ones agent.eps (agent.beta for rwr)")
    p.add_argument("--grid", action="append", default=[], metavar="BLOCK.PARAM=V1,V2,...",
                   help="run several values of one hyper-parameter in one compiled program, --experiments each "
                   "(the same experiment keys for every value); writes OUT/<algorithm>-<domain>-<BLOCK.PARAM>=<V>/ "
                   "per value and OUT/<algorithm>-<domain>-grid.png")
    p.add_argument("--deterministic-evaluation", action="store_true",
                   help="evaluate the policies at their means (the thesis evaluates sampling them)")
    add_compile_cache_argument(p)
    add_devices_argument(p)
    p.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")
    add_cluster_arguments(p)
    return p


def _check(args, prog):
    if evosax_name(args.algorithm) is None and args.algorithm not in ALGORITHMS:
        usage_error(prog, f"unknown --algorithm {args.algorithm!r}; choose one of {', '.join(ALGORITHMS)}, "
                    "evosax-NAME or h-evosax-NAME")
    if args.domain not in DOMAINS:
        usage_error(prog, f"unknown --domain {args.domain!r}; choose one of {', '.join(DOMAINS)}")
    if args.preset not in PRESETS:
        usage_error(prog, f"unknown --preset {args.preset!r}; choose one of {', '.join(PRESETS)}")
    check_precision_argument(args.precision, prog)
    check_run_arguments(args, prog)
    if len(args.grid) > 1:
        usage_error(prog, "--grid may be given once (one hyper-parameter per grid)")
    try:
        args.overrides = {name: (text, value) for name, text, value in map(parse_assignment, args.overrides)}
    except ConfigError as err:
        usage_error(prog, f"--set {err}")
    try:
        args.grid = parse_grid(args.grid[0]) if args.grid else None
    except ConfigError as err:
        usage_error(prog, f"--grid {err}")
    if args.grid and args.grid[0] in args.overrides:
        usage_error(prog, f"--grid {args.grid[0]} and --set {args.grid[0]}: give the hyper-parameter once")


def save_results(res, exp, args, target: str, extra: Optional[dict] = None) -> None:
    """Write the results into a temporary directory next to ``target``, then move it in place."""
    commit_results(stage_results(res, exp, args, target, extra), target)


def stage_results(res, exp, args, target: str, extra: Optional[dict] = None) -> str:
    """Write the results into a new temporary directory next to ``target``; returns its path.
    ``extra``: more ``summary.json`` entries (the overrides, the grid value)."""
    from hrljax.plotting import plot_run

    with staging(target) as tmp:
        precision = get_precision(getattr(res, "precision", None) or exp.precision)
        write_metrics(tmp, res, precision.real)
        finite = finite_experiments(res)
        if getattr(res, "records", None):
            write_npz(os.path.join(tmp, "records.npz"), res.records)
        summary = {
            "algorithm": args.algorithm, "domain": args.domain, "preset": exp.preset,
            "experiments": args.experiments, "first_experiment": args.first_experiment,
            "epochs": args.epochs, "seed": args.seed,
            "learn_episodes": args.learn_episodes or exp.learn_episodes,
            "eval_episodes": args.eval_episodes or exp.eval_episodes,
            # a grid value shares its program: the rate is the program's (all values' steps)
            **run_summary(res, precision, args.first_experiment, finite, (extra or {}).get("grid_lane_steps")),
            **(extra or {}),
        }
        with open(os.path.join(tmp, "summary.json"), "w") as f:
            json.dump(summary, f, indent=2)
        label = f"{args.algorithm} ({args.domain}, {exp.preset})"
        plot_run(res.J[finite], res.L[finite], label, tmp)
        draw = getattr(exp.diagram, "draw", None)
        if draw is not None:
            draw(os.path.join(tmp, "diagram.png"))
    return tmp


def main(argv: Optional[Sequence[str]] = None, prog: str = "ship_steering.py") -> int:
    args = build_parser(prog).parse_args(argv)
    _check(args, prog)
    plan = check_cluster_arguments(args, prog)
    lanes = args.experiments * (len(args.grid[1]) if args.grid else 1)
    mine = lanes if plan is None else plan.lanes(lanes)  # the lanes this process runs
    request_devices(args, prog, mine)  # first: before JAX starts
    enable_precision(args.precision)  # before any array is created
    if plan is not None:  # the others never write; process 0 checks --out before they all meet, keeps nothing
        if plan.process_id == 0 and writable_parent(args.out, prog):
            shutil.rmtree(args.out, ignore_errors=True)
        start_cluster(plan, args, prog)  # before any array is created
    if evosax_name(args.algorithm) is not None:  # importing evosax creates arrays: after the x64 switch
        problem = check_evosax_algorithm(args.algorithm)
        if problem is not None:
            usage_error(prog, problem)
    enable_compile_cache(not args.no_compile_cache)
    try:  # building the diagram checks the combination (no compilation yet)
        exp = experiment(args.algorithm, args.domain, args.preset, args.precision)
    except ValueError as err:
        usage_error(prog, str(err).splitlines()[0])
    from hrljax.experiments.protocol import make_runner, run_protocol

    devices = run_devices(args, prog, mine)
    lanes, ids, lane_values = args.experiments, None, {}
    if args.grid:
        name, _, grid_values = args.grid
        ids, per_lane = grid_lanes(grid_values, args.experiments, args.first_experiment)
        lanes, lane_values = len(ids), {name: per_lane}
    first = args.first_experiment if ids is None else 0  # a grid's lanes name their experiments
    share = None
    if plan is not None:
        from hrljax.cluster_run import Share

        share = Share(lanes, first, ids)
        lane_values = {k: v[share.first:share.first + share.count] for k, v in lane_values.items()}
    values = {**{k: v for k, (_, v) in args.overrides.items()}, **lane_values}
    runner = make_runner(exp, lanes, args.seed, first, experiment_ids=ids,
                         deterministic_evaluation=args.deterministic_evaluation, devices=devices, share=share)
    try:
        check_hyper_values(runner.compiled, values)
    except ConfigError as err:
        usage_error(prog, f"--{'grid' if args.grid and args.grid[0] in str(err) else 'set'} {err}")
    created = (plan is None or plan.process_id == 0) and writable_parent(args.out, prog)
    base = f"{args.algorithm}-{args.domain}"
    try:
        res = run_protocol(exp, lanes, args.epochs, args.seed, first,
                           progress=not args.no_progress and (plan is None or plan.process_id == 0),
                           learn_episodes=args.learn_episodes,
                           eval_episodes=args.eval_episodes, runner=runner, experiment_ids=ids,
                           transform_state=(lambda st: set_hyper(st, exp.diagram, values)) if values else None,
                           share=share)
        if plan is not None:
            total_devices = cluster_total(devices)
            if plan.process_id != 0:
                what = "lanes" if ids is not None else "experiments"
                a = share.first if ids is not None else first + share.first
                print(f"process {plan.process_id} of {plan.num_processes}: ran {what} {a}..{a + share.count - 1} "
                      f"on {devices} device(s); process 0 writes the results")
                return 0
        overrides = {"overrides": {k: v for k, (_, v) in args.overrides.items()}} if args.overrides else {}
        overrides["devices"] = devices if plan is None else total_devices
        if plan is not None:
            overrides["processes"] = plan.num_processes
        if args.deterministic_evaluation:
            overrides["deterministic_evaluation"] = True
        if args.grid is None:
            written = [(os.path.join(args.out, base), res, overrides)]
        else:
            written = [(os.path.join(args.out, f"{base}-{name}={text}"), _value_results(res, g, args.experiments),
                        {**overrides, "grid": {name: value}, "grid_lane_steps": int(res.lane_steps)})
                       for g, (text, value) in enumerate(zip(args.grid[1], args.grid[2]))]
        staged = [(stage_results(r, exp, args, target, extra), target) for target, r, extra in written]
        if args.grid is not None:
            plot_grid([(f"{name}={text}", r) for (_, r, _), text in zip(written, args.grid[1])],
                      f"{args.algorithm} ({args.domain}, {exp.preset})", os.path.join(args.out, f"{base}-grid.png"))
        for tmp, target in staged:
            commit_results(tmp, target)
    except BaseException:
        if created:
            shutil.rmtree(args.out, ignore_errors=True)
        raise
    for target, r, _ in written:
        _report(target, r, args.experiments)
    return 0


def _value_results(res, g: int, n: int):
    """The results of the grid's ``g``-th value (its lanes and their env steps); the timings stay the
    whole program's."""
    part = value_lanes(g, n)
    diverged = None if res.diverged is None else np.asarray(res.diverged)[part]
    steps = None if res.steps is None else res.steps[part]
    return res._replace(J=res.J[part], L=res.L[part], diverged=diverged, records=None, steps=steps,
                        lane_steps=res.lane_steps if steps is None else int(steps.sum()))


def plot_grid(results, label: str, path: str) -> None:
    """``path``: the J curves of a grid's values in one figure (means, 95 % bands)."""
    from hrljax.plotting import plot_curves

    curves = {}
    for name, r in results:
        ok = np.all(np.isfinite(r.J), axis=1) & ~np.asarray(r.diverged if r.diverged is not None else False, bool)
        curves[name] = r.J[ok]
    plot_curves(curves, "J (discounted return, γ = 0.99)", path, title=f"{label}: mean J per grid value, 95 % band")


def _report(target: str, res, n: int) -> None:
    with open(os.path.join(target, "summary.json")) as f:
        summary = json.load(f)
    means = summary["J_mean"]
    print(f"wrote {target}: J {means[0]:.1f} -> {means[-1]:.1f} (mean over the "
          f"{n - len(summary['diverged'])} experiments that did not diverge), "
          f"wall {res.wall_s:.1f} s (compile {res.compile_s:.1f} s), {res.lane_steps} lane-steps"
          if means else f"wrote {target}: every experiment diverged (see summary.json)")
