#!/usr/bin/env python
"""Benchmark the compiled diagram against a hand-written fused JAX program.

Cases (100 experiments by default, H-PGPE on the small ship-steering domain unless noted):

* ``graph-eval``  — the compiled diagram, evaluation runs (``Runner.evaluate``);
* ``graph-learn`` — the compiled diagram, learning runs (``Runner.learn``, fits included);
* ``fused-eval``  — ``scripts/bench_fused.py``: the same evaluation written by hand as one JAX
  function with no framework (the speed limit for this CPU);
* ``reps-eval`` / ``reps-learn`` — flat REPS (the learner with the most expensive fit).

Every case starts from freshly initialised experiments (new seed per repetition) and repeats
until it has run for at least ``--min-time`` seconds; the figure is env steps actually executed
(finished lanes excluded) per second of wall time, compile time measured separately.
Ratios are taken within one run of this script, as the machine is shared and noisy.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import jax  # noqa: E402
import numpy as np  # noqa: E402

import hrljax  # noqa: E402,F401
from hrljax import Runner, compile_diagram  # noqa: E402
from hrljax.experiments import experiment  # noqa: E402


def time_graph(exp, learn: bool, n_experiments: int, n_episodes: int, min_time: float, seed: int = 0) -> dict:
    runner = Runner(compile_diagram(exp.diagram, exp.env), n_experiments, seed=seed)
    state = runner.init()
    compile_s = runner.compile(state)
    fn = runner.learn if learn else runner.evaluate
    run_s, steps, reps = 0.0, 0, 0
    while run_s < min_time or reps == 0:
        runner.seed = seed + reps
        state = jax.block_until_ready(runner.init())
        t0 = time.perf_counter()
        _, m = fn(state, n_episodes)
        jax.block_until_ready(m)
        run_s += time.perf_counter() - t0
        steps += int(np.asarray(m.lane_steps, np.int64).sum())
        reps += 1
    return {"lane_steps_per_s": steps / run_s, "compile_s": compile_s, "lane_steps": steps, "run_s": run_s,
            "repetitions": reps}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description="Time the compiled diagram against a fused hand-written program.")
    ap.add_argument("--json", metavar="PATH", help="write the results as JSON to PATH")
    ap.add_argument("--experiments", type=int, default=100, help="experiments (lanes), default 100")
    ap.add_argument("--episodes", type=int, default=20, help="episodes per timed run, default 20")
    ap.add_argument("--min-time", type=float, default=2.0, help="seconds each case runs at least, default 2")
    ap.add_argument("--cases", default="graph-eval,graph-learn,fused-eval,reps-eval,reps-learn",
                    help="comma-separated subset of the cases")
    args = ap.parse_args(argv)
    if args.experiments < 1 or args.episodes < 1 or args.min_time <= 0:
        sys.stderr.write("bench.py: error: --experiments, --episodes and --min-time must be positive\n")
        return 2
    cases = [c.strip() for c in args.cases.split(",") if c.strip()]
    known = {"graph-eval", "graph-learn", "fused-eval", "reps-eval", "reps-learn"}
    unknown = [c for c in cases if c not in known]
    if unknown:
        sys.stderr.write(f"bench.py: error: unknown case(s) {', '.join(unknown)}; known: {', '.join(sorted(known))}\n")
        return 2
    results = {}
    hpgpe = experiment("h-pgpe", "small")
    for case in cases:
        if case == "fused-eval":
            from bench_fused import run_fused_eval

            r = run_fused_eval(args.experiments, args.episodes, min_time=args.min_time)
            results[case] = {"lane_steps_per_s": r["lane_steps"] / r["run_s"], "compile_s": r["compile_s"],
                             "lane_steps": r["lane_steps"], "run_s": r["run_s"], "repetitions": r["n_runs"]}
        elif case.startswith("graph-"):
            results[case] = time_graph(hpgpe, case == "graph-learn", args.experiments, args.episodes, args.min_time)
        else:
            reps = experiment("reps", "small")
            results[case] = time_graph(reps, case == "reps-learn", args.experiments, args.episodes, args.min_time)
        r = results[case]
        print(f"{case:12s} {r['lane_steps_per_s']:>14,.0f} lane-steps/s   compile {r['compile_s']:6.2f} s   "
              f"({r['lane_steps']:,} steps in {r['run_s']:.2f} s)", flush=True)
    ratios = {}
    if "graph-eval" in results and "fused-eval" in results:
        ratios["graph-eval / fused-eval"] = results["graph-eval"]["lane_steps_per_s"] / results["fused-eval"]["lane_steps_per_s"]
    if "graph-learn" in results and "graph-eval" in results:
        ratios["graph-learn / graph-eval"] = results["graph-learn"]["lane_steps_per_s"] / results["graph-eval"]["lane_steps_per_s"]
    if "reps-learn" in results and "reps-eval" in results:
        ratios["reps-learn / reps-eval"] = results["reps-learn"]["lane_steps_per_s"] / results["reps-eval"]["lane_steps_per_s"]
    for k, v in ratios.items():
        print(f"{k:26s} {v:.2f}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"cases": results, "ratios": ratios, "experiments": args.experiments,
                       "episodes": args.episodes}, f, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
