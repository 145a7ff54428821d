#!/usr/bin/env python
"""Benchmark the compiled diagram against a hand-written fused JAX program.

Cases (100 experiments by default, H-PGPE on the small ship-steering domain unless noted):

* ``graph-eval``  — the compiled diagram, evaluation runs (``Runner.evaluate``);
* ``graph-learn`` — the compiled diagram, learning runs (``Runner.learn``, fits included);
* ``graph-learn-f64`` / ``graph-learn-mixed`` — the same learning runs with the ``float64`` and
  ``mixed`` precision policies (every other case is ``float32``);
* ``fused-eval``  — ``scripts/bench_fused.py``: the same evaluation written by hand as one JAX
  function with no framework (the speed limit for this CPU);
* ``reps-eval`` / ``reps-learn`` — flat REPS (the learner with the most expensive fit);
* ``graph-learn-2dev`` — the ``graph-learn`` case with its 100 experiments spread over 2 devices
  (:mod:`hrljax.engine.devices`; every other case runs on one);
* ``pgpe-learn`` — flat PGPE learning in float64, lock-step (``Runner.learn``);
* ``pgpe-schedule`` / ``pgpe-schedule-2dev`` — the same learner on the per-lane schedule, the way
  the command lines run experiments (one protocol epoch: ``--episodes`` learning episodes between
  two evaluations of :data:`SCHEDULE_EVAL_EPISODES`), on one and on 2 devices: the like-for-like
  figures against mushroom-rl, the numpy library the thesis's code ran on, whose runs never wait
  for another experiment;
* ``host-loop`` / ``host-loop-2dev`` — no hrljax at all: a compute-bound JAX loop (each lane
  iterates ``x <- sin(x) * 1.0001`` on 8 float32 numbers) on one device, and the same lanes cut in
  two halves run on 2 devices in two threads, the way ``graph-learn-2dev`` runs. Their ratio is
  what this machine gives a second device with no engine in the way: the ceiling for
  ``graph-learn-2dev / graph-learn``.

``--scaling 1,100,1000,10000`` adds a scaling table: ``graph-learn`` on the per-lane schedule
(one protocol epoch: evaluation, learning run, evaluation) at each number of experiments, each
point in a fresh subprocess so that its peak memory (``peak_rss_mb``) is its own, on
``min(--devices, experiments)`` devices; the rate is the best of three runs after two warm-up
runs that compile every program (``mean_lane_steps_per_s`` their mean; ``compile_s`` the seconds
the warm-up waited for compilers, ``warm_up_s`` its wall time). Big batches are noisy on a VM: memory a process frees and takes
again may have to be faulted in again (measured here: 1.7 s per GB the first time, 0.16 s after).

Every case is compiled first (compile time measured separately). Then the cases are run in
*rounds*: each round runs every case once, from freshly initialised experiments with the
round's seed, so that all cases see the same load on a shared machine. Rounds go on until every
case has run for ``--min-time`` seconds and at least ``--rounds`` times. A case's figure is env
steps actually executed (finished lanes excluded) per second: ``lane_steps_per_s`` for its best
round (noise only ever slows a run down) and ``mean_lane_steps_per_s`` over all rounds. A ratio
``a / b`` is given twice: from the two best rounds (``ratios``), and as the median over rounds of
the two cases' rates in the same round (``paired_ratios``: the same seed, seconds apart, so a
lucky or unlucky stretch of the machine touches both; the steadier figure on a shared machine).
``efficiency`` (lock-step cases only) is the share of lane-cycles in which a lane was still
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

CASES = ("graph-eval", "graph-learn", "graph-learn-f64", "graph-learn-mixed", "graph-learn-2dev", "fused-eval",
         "reps-eval", "reps-learn", "pgpe-learn", "pgpe-schedule", "pgpe-schedule-2dev", "host-loop", "host-loop-2dev")
PRECISION = {"graph-learn-f64": "float64", "graph-learn-mixed": "mixed", "pgpe-learn": "float64",
             "pgpe-schedule": "float64", "pgpe-schedule-2dev": "float64"}  # others: float32
ALGORITHM = {"reps-eval": "reps", "reps-learn": "reps", "pgpe-learn": "pgpe", "pgpe-schedule": "pgpe",
             "pgpe-schedule-2dev": "pgpe"}  # others: h-pgpe
DEVICES = {"graph-learn-2dev": 2, "host-loop-2dev": 2, "pgpe-schedule-2dev": 2}  # others: one device
SCHEDULE = ("pgpe-schedule", "pgpe-schedule-2dev")  # the cases on the per-lane schedule
SCHEDULE_EVAL_EPISODES = 5  # evaluation episodes before and after the learning run of a schedule case
HOST_LOOP_STEPS = 200_000  # iterations per lane of the host-loop cases (~0.3 s for 100 lanes on one core)
SCALING_EPISODES = (20, 5)  # learning, evaluation episodes of the scaling table's epoch
SCALING_RUNS = 3  # timed runs of each scaling point after the warm-up


def graph_case(algorithm: str, learn: bool, n_experiments: int, n_episodes: int, precision: str = "float32",
               devices=None):
    """``(compile_s, run(seed) -> (seconds, lane steps [experiments]))`` for a compiled-diagram case."""
    exp = experiment(algorithm, "small")
    runner = Runner(compile_diagram(exp.diagram, exp.env, precision=precision), n_experiments, devices=devices)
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


def schedule_case(algorithm: str, n_experiments: int, n_episodes: int, precision: str, devices=None,
                  eval_episodes: int = SCHEDULE_EVAL_EPISODES):
    """``(compile_s, run(seed) -> (seconds, lane steps [experiments]))`` for one protocol epoch
    (evaluation, ``n_episodes`` learning episodes, evaluation) on the per-lane schedule, after two
    warm-up runs that compile every program a run uses; ``compile_s`` is the seconds the first one
    waited for compilers."""
    from hrljax.protocol import run_protocol

    exp = experiment(algorithm, "small")
    compiled = compile_diagram(exp.diagram, exp.env, precision=precision)
    runner = Runner(compiled, n_experiments, devices=devices)

    def protocol():
        return run_protocol(compiled, n_experiments=n_experiments, epochs=1, learn_episodes=n_episodes,
                            eval_episodes=eval_episodes, seed=runner.seed, runner=runner, progress=False)

    compile_s = protocol().compile_s  # the full batch's program and, in the background, the smaller batches' ...
    for schedule in runner.schedules.values():
        compile_s += schedule.finish_compiling()
    protocol()  # ... and the moves of a tail into them (small programs, compiled on first use)

    def run(seed: int):
        runner.seed = seed
        t0 = time.perf_counter()
        res = protocol()
        return time.perf_counter() - t0, np.asarray(res.steps).astype(int)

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


def host_loop_case(n_experiments: int, devices: int):
    """``(compile_s, run(seed) -> (seconds, steps [lanes]))`` for the engine-free loop on ``devices``
    devices (contiguous halves of the lanes, one thread per device, as :class:`hrljax.Runner`)."""
    from hrljax.engine.devices import in_parallel, lane_blocks

    options = hrljax._xla_flags.compile_options()

    def loop(x):
        return jax.lax.fori_loop(0, HOST_LOOP_STEPS, lambda _, v: jnp.sin(v) * jnp.float32(1.0001), x)

    sizes = [b.stop - b.start for b in lane_blocks(n_experiments, devices)]
    t0 = time.perf_counter()
    parts = []
    for device, size in zip(jax.devices()[:devices], sizes):
        x = jax.device_put(jnp.full((size, 8), 0.5, jnp.float32), device)
        parts.append((jax.jit(loop, compiler_options=options).lower(x).compile(), x))
    compile_s = time.perf_counter() - t0

    def run(seed: int):
        inputs = [jax.block_until_ready(x + jnp.float32(seed) * jnp.float32(1e-3)) for _, x in parts]
        calls = [lambda f=f, x=x: jax.block_until_ready(f(x)) for (f, _), x in zip(parts, inputs)]
        t0 = time.perf_counter()
        in_parallel(calls)
        return time.perf_counter() - t0, np.full(n_experiments, HOST_LOOP_STEPS)

    return compile_s, run


def scaling_point(n_experiments: int, devices: int) -> dict:
    """One point of the scaling table, in this process: H-PGPE (float32) on the per-lane schedule,
    one protocol epoch (:func:`schedule_case`), ``n_experiments`` experiments on ``devices`` devices."""
    import resource

    learn, evaluate = SCALING_EPISODES
    t0 = time.perf_counter()
    compile_s, run = schedule_case("h-pgpe", n_experiments, learn, "float32", devices,
                                   eval_episodes=evaluate)
    warm_up_s = time.perf_counter() - t0
    runs, steps = [], None  # the same run again (seed 0), every program compiled: the rate is the best
    for _ in range(SCALING_RUNS):
        dt, steps = run(0)
        runs.append(dt)
    lane_steps, run_s = int(steps.sum()), min(runs)
    return {"experiments": n_experiments, "devices": devices, "lane_steps": lane_steps,
            "lane_steps_per_s": lane_steps / run_s, "mean_lane_steps_per_s": lane_steps / float(np.mean(runs)),
            "run_s": run_s, "runs_s": runs, "compile_s": compile_s, "warm_up_s": warm_up_s,
            "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0}


def scaling_table(points, devices: int) -> list:
    """The scaling table: :func:`scaling_point` for each number of experiments, each in a fresh
    subprocess (its own peak memory, its own compilations)."""
    import subprocess

    table = []
    for n in points:
        d = min(devices, n)
        out = subprocess.run([sys.executable, os.path.abspath(__file__), "--scaling-point", str(n), "--devices", str(d)],
                             check=True, capture_output=True, text=True)
        row = json.loads(out.stdout.strip().splitlines()[-1])
        table.append(row)
        print(f"scaling {n:>6d} experiments on {d} device(s): {row['lane_steps_per_s']:>12,.0f} lane-steps/s "
              f"(best; mean {row['mean_lane_steps_per_s']:>12,.0f})   "
              f"peak RSS {row['peak_rss_mb']:7.0f} MB   compile {row['compile_s']:5.1f} s", flush=True)
    return table


def _positive_ints(text: str) -> list:
    values = [int(v) for v in text.split(",") if v.strip()]
    if not values or min(values) < 1:
        raise ValueError(text)
    return values


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description="Time the compiled diagram against a fused hand-written program.")
    ap.add_argument("--json", metavar="PATH", help="write the results as JSON to PATH")
    ap.add_argument("--experiments", type=int, default=100, help="experiments (lanes), default 100")
    ap.add_argument("--episodes", type=int, default=20, help="episodes per timed run, default 20")
    ap.add_argument("--min-time", type=float, default=2.0, help="seconds each case runs at least, default 2")
    ap.add_argument("--rounds", type=int, default=5, help="rounds (runs of every case) at least, default 5")
    ap.add_argument("--cases", default=",".join(CASES), help="comma-separated subset of the cases")
    ap.add_argument("--devices", type=int, default=None, metavar="N",
                    help="CPU host devices to make before JAX starts (default: the usable cores, at least 2 when "
                    "a -2dev case is asked); the scaling table runs on min(N, experiments)")
    ap.add_argument("--scaling", default="", metavar="LIST",
                    help="numbers of experiments for the scaling table, e.g. 1,100,1000,10000 (default: none)")
    ap.add_argument("--scaling-point", type=int, default=None, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    from hrljax.engine.devices import usable_cores, use_host_devices

    if args.scaling_point is not None:  # one point of the table, in its own process
        use_host_devices(args.devices or 1)
        print(json.dumps(scaling_point(args.scaling_point, args.devices or 1)))
        return 0
    if args.experiments < 1 or args.episodes < 1 or args.min_time <= 0 or args.rounds < 1:
        return _usage("--experiments, --episodes, --min-time and --rounds must be positive")
    cases = [c.strip() for c in args.cases.split(",") if c.strip()]
    unknown = [c for c in cases if c not in CASES]
    if unknown:
        return _usage(f"unknown case(s) {', '.join(unknown)}; known: {', '.join(CASES)}")
    try:
        points = _positive_ints(args.scaling) if args.scaling.strip() else []
    except ValueError:
        return _usage(f"--scaling wants positive numbers of experiments separated by commas, got {args.scaling!r}")
    needed = max([DEVICES.get(c, 1) for c in cases] + [1])
    devices = args.devices if args.devices is not None else max(usable_cores(), needed)
    if devices < needed:
        wants = ", ".join(c for c in cases if DEVICES.get(c, 1) > devices)
        return _usage(f"--devices {devices}: the case(s) {wants} need {needed} devices")
    if devices > args.experiments and any(c in DEVICES for c in cases):
        return _usage(f"--devices {devices} is more than --experiments {args.experiments}")
    use_host_devices(devices)
    if any(c in PRECISION for c in cases):
        jax.config.update("jax_enable_x64", True)
    runs = {}
    for case in cases:
        if case == "fused-eval":
            runs[case] = fused_case(args.experiments, args.episodes)
        elif case.startswith("host-loop"):
            runs[case] = host_loop_case(args.experiments, DEVICES.get(case, 1))
        elif case in SCHEDULE:
            runs[case] = schedule_case(ALGORITHM[case], args.experiments, args.episodes, PRECISION[case], DEVICES.get(case))
        else:
            runs[case] = graph_case(ALGORITHM.get(case, "h-pgpe"), "-learn" in case, args.experiments, args.episodes,
                                    PRECISION.get(case, "float32"), DEVICES.get(case))
    stats = {c: {"run_s": 0.0, "lane_steps": 0, "best": 0.0, "lane_cycles": 0, "rounds": 0, "rates": []} for c in cases}
    seed = 0
    while seed < args.rounds or any(s["run_s"] < args.min_time for s in stats.values()):
        for case in cases:
            dt, steps = runs[case][1](seed)
            s = stats[case]
            s["run_s"] += dt
            s["lane_steps"] += int(steps.sum())
            s["lane_cycles"] += int(steps.max()) * len(steps)
            s["best"] = max(s["best"], steps.sum() / dt)
            s["rates"].append(steps.sum() / dt)
            s["rounds"] += 1
        seed += 1
    results = {}
    for case in cases:
        s = stats[case]
        results[case] = {"lane_steps_per_s": s["best"], "mean_lane_steps_per_s": s["lane_steps"] / s["run_s"],
                         "compile_s": runs[case][0], "lane_steps": s["lane_steps"], "run_s": s["run_s"],
                         "repetitions": s["rounds"],
                         "efficiency": None if case in SCHEDULE else s["lane_steps"] / s["lane_cycles"],
                         "precision": PRECISION.get(case, "float32"), "devices": DEVICES.get(case, 1),
                         "algorithm": ALGORITHM.get(case, "fused" if case == "fused-eval" else
                                                    "none" if case.startswith("host-loop") else "h-pgpe")}
        r = results[case]
        print(f"{case:16s} {r['lane_steps_per_s']:>12,.0f} lane-steps/s (best; mean {r['mean_lane_steps_per_s']:>12,.0f})"
              f"   compile {r['compile_s']:6.2f} s   "
              f"{'per-lane schedule' if r['efficiency'] is None else 'efficiency %.2f' % r['efficiency']}   "
              f"({r['lane_steps']:,} steps in {r['run_s']:.2f} s, {r['repetitions']} runs)", flush=True)
    ratios, paired = {}, {}
    for a, b in (("graph-eval", "fused-eval"), ("graph-learn", "graph-eval"), ("graph-learn-f64", "graph-learn"), ("graph-learn-mixed", "graph-learn"),
                 ("reps-learn", "reps-eval"), ("graph-learn-2dev", "graph-learn"), ("host-loop-2dev", "host-loop"),
                 ("pgpe-schedule", "pgpe-learn"), ("pgpe-schedule-2dev", "pgpe-schedule")):
        if a in results and b in results:
            ratios[f"{a} / {b}"] = results[a]["lane_steps_per_s"] / results[b]["lane_steps_per_s"]
            paired[f"{a} / {b}"] = float(np.median(np.divide(stats[a]["rates"], stats[b]["rates"])))
    for k, v in ratios.items():
        print(f"{k:30s} {v:.2f} (best rounds)   {paired[k]:.2f} (median of same-round ratios)")
    print(f"XLA loops hoisted into single functions: {hrljax._xla_flags.HOISTED_LOOPS}")
    scaling = scaling_table(points, devices)
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"cases": results, "ratios": ratios, "paired_ratios": paired, "scaling": scaling, "devices": devices,
                       "experiments": args.experiments,
                       "episodes": args.episodes, "xla_hoisted_loops": hrljax._xla_flags.HOISTED_LOOPS,
                       "x64": bool(jax.config.jax_enable_x64), "jax": jax.__version__,
                       "jaxlib": jaxlib.__version__}, f, indent=2)
    return 0


def _usage(message: str) -> int:
    sys.stderr.write(f"bench.py: error: {message}\n")
    return 2


if __name__ == "__main__":
    sys.exit(main())
