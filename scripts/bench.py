#!/usr/bin/env python
"""Benchmark the compiled diagram against a hand-written fused JAX program.

Cases (100 experiments by default, H-PGPE on the small ship-steering domain unless noted):

* ``graph-eval``  — the compiled diagram, evaluation runs (``Runner.evaluate``);
* ``graph-learn`` — the compiled diagram, learning runs (``Runner.learn``, fits included);
* ``graph-learn-f64`` / ``graph-learn-mixed`` — the same learning runs with the ``float64`` and
  ``mixed`` precision policies (every other case is ``float32``);
* ``fused-eval``  — ``scripts/bench_fused.py``: the same evaluation written by hand as one JAX
  function with no framework (the speed limit for this CPU);
* ``reps-eval`` / ``reps-learn`` — flat REPS (the learner with the most expensive fit).

Every case is compiled first (compile time measured separately). Then the cases are run in
*rounds*: each round runs every case once, from freshly initialised experiments with the
round's seed, so that all cases see the same load on a shared machine. Rounds go on until every
case has run for ``--min-time`` seconds and at least ``--rounds`` times. A case's figure is env
steps actually executed (finished lanes excluded) per second: ``lane_steps_per_s`` for its best
round (noise only ever slows a run down) and ``mean_lane_steps_per_s`` over all rounds; the
ratios use the best rounds. ``efficiency`` is the share of lane-cycles in which a lane was still
running: a lock-step run lasts as long as its slowest experiment.

All cases are compiled in this one process, under the XLA options ``import hrljax`` sets
(:mod:`hrljax._xla_flags`: each while loop compiled into one function); ``HRLJAX_XLA_FLAGS=0``
times them all on XLA's default thunk runtime instead. The JSON records which it was, and the
``jax`` / ``jaxlib`` versions. When a 64-bit case is asked, JAX's x64 mode is switched on first,
for every case (a float32 policy computes the same bits either way).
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
import jaxlib  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import hrljax  # noqa: E402
from hrljax import Runner, compile_diagram  # noqa: E402
from hrljax.experiments import experiment  # noqa: E402

CASES = ("graph-eval", "graph-learn", "graph-learn-f64", "graph-learn-mixed", "fused-eval", "reps-eval", "reps-learn")
PRECISION = {"graph-learn-f64": "float64", "graph-learn-mixed": "mixed"}  # every other case: float32


def graph_case(algorithm: str, learn: bool, n_experiments: int, n_episodes: int, precision: str = "float32"):
    """``(compile_s, run(seed) -> (seconds, lane steps [experiments]))`` for a compiled-diagram case."""
    exp = experiment(algorithm, "small")
    runner = Runner(compile_diagram(exp.diagram, exp.env, precision=precision), n_experiments)
    compile_s = runner.compile(runner.init())
    fn = runner.learn if learn else runner.evaluate

    def run(seed: int):
        runner.seed = seed
        state = jax.block_until_ready(runner.init())
        t0 = time.perf_counter()
        _, m = fn(state, n_episodes)
        jax.block_until_ready(m)
        return time.perf_counter() - t0, np.asarray(m.lane_steps).astype(int)

    return compile_s, run


def fused_case(n_experiments: int, n_episodes: int):
    """``(compile_s, run(seed) -> (seconds, lane steps [experiments]))`` for the hand-written program."""
    from bench_fused import make_fused_eval

    t0 = time.perf_counter()
    options = hrljax._xla_flags.compile_options()  # the same XLA options as the compiled diagram's
    fused = jax.jit(make_fused_eval(n_experiments, n_episodes), compiler_options=options)
    compiled = fused.lower(jnp.int32(0)).compile()
    compile_s = time.perf_counter() - t0

    def run(seed: int):
        t0 = time.perf_counter()
        out = jax.block_until_ready(compiled(jnp.int32(seed)))
        return time.perf_counter() - t0, np.asarray(out[2]).astype(int)

    return compile_s, run


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description="Time the compiled diagram against a fused hand-written program.")
    ap.add_argument("--json", metavar="PATH", help="write the results as JSON to PATH")
    ap.add_argument("--experiments", type=int, default=100, help="experiments (lanes), default 100")
    ap.add_argument("--episodes", type=int, default=20, help="episodes per timed run, default 20")
    ap.add_argument("--min-time", type=float, default=2.0, help="seconds each case runs at least, default 2")
    ap.add_argument("--rounds", type=int, default=5, help="rounds (runs of every case) at least, default 5")
    ap.add_argument("--cases", default=",".join(CASES), help="comma-separated subset of the cases")
    args = ap.parse_args(argv)
    if args.experiments < 1 or args.episodes < 1 or args.min_time <= 0 or args.rounds < 1:
        sys.stderr.write("bench.py: error: --experiments, --episodes, --min-time and --rounds must be positive\n")
        return 2
    cases = [c.strip() for c in args.cases.split(",") if c.strip()]
    unknown = [c for c in cases if c not in CASES]
    if unknown:
        sys.stderr.write(f"bench.py: error: unknown case(s) {', '.join(unknown)}; known: {', '.join(CASES)}\n")
        return 2
    if any(c in PRECISION for c in cases):
        jax.config.update("jax_enable_x64", True)
    runs = {}
    for case in cases:
        if case == "fused-eval":
            runs[case] = fused_case(args.experiments, args.episodes)
        else:
            algorithm = "h-pgpe" if case.startswith("graph-") else "reps"
            runs[case] = graph_case(algorithm, "-learn" in case, args.experiments, args.episodes,
                                    PRECISION.get(case, "float32"))
    stats = {c: {"run_s": 0.0, "lane_steps": 0, "best": 0.0, "lane_cycles": 0, "rounds": 0} for c in cases}
    seed = 0
    while seed < args.rounds or any(s["run_s"] < args.min_time for s in stats.values()):
        for case in cases:
            dt, steps = runs[case][1](seed)
            s = stats[case]
            s["run_s"] += dt
            s["lane_steps"] += int(steps.sum())
            s["lane_cycles"] += int(steps.max()) * len(steps)
            s["best"] = max(s["best"], steps.sum() / dt)
            s["rounds"] += 1
        seed += 1
    results = {}
    for case in cases:
        s = stats[case]
        results[case] = {"lane_steps_per_s": s["best"], "mean_lane_steps_per_s": s["lane_steps"] / s["run_s"],
                         "compile_s": runs[case][0], "lane_steps": s["lane_steps"], "run_s": s["run_s"],
                         "repetitions": s["rounds"], "efficiency": s["lane_steps"] / s["lane_cycles"],
                         "precision": PRECISION.get(case, "float32")}
        r = results[case]
        print(f"{case:16s} {r['lane_steps_per_s']:>12,.0f} lane-steps/s (best; mean {r['mean_lane_steps_per_s']:>12,.0f})"
              f"   compile {r['compile_s']:6.2f} s   efficiency {r['efficiency']:.2f}   "
              f"({r['lane_steps']:,} steps in {r['run_s']:.2f} s, {r['repetitions']} runs)", flush=True)
    ratios = {}
    for a, b in (("graph-eval", "fused-eval"), ("graph-learn", "graph-eval"), ("graph-learn-f64", "graph-learn"), ("graph-learn-mixed", "graph-learn"),
                 ("reps-learn", "reps-eval")):
        if a in results and b in results:
            ratios[f"{a} / {b}"] = results[a]["lane_steps_per_s"] / results[b]["lane_steps_per_s"]
    for k, v in ratios.items():
        print(f"{k:30s} {v:.2f}")
    print(f"XLA loops hoisted into single functions: {hrljax._xla_flags.HOISTED_LOOPS}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"cases": results, "ratios": ratios, "experiments": args.experiments,
                       "episodes": args.episodes, "xla_hoisted_loops": hrljax._xla_flags.HOISTED_LOOPS,
                       "x64": bool(jax.config.jax_enable_x64), "jax": jax.__version__,
                       "jaxlib": jaxlib.__version__}, f, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
