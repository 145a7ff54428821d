#!/usr/bin/env python
"""Time the gymnax adapter: gymnax's Pendulum-v1 inside a compiled diagram against gymnax's own loop.

Both cases run the same episodes — ``--experiments`` lanes (default 100), ``--episodes`` episodes
of 200 steps each, the linear law ``u = -0.5 theta_dot`` — in float32:

* ``diagram`` — :func:`hrljax.envs.from_gymnax` env driven by a one-function-block diagram,
  ``Runner.evaluate`` (the runner's episode bookkeeping, resets, returns);
* ``gymnax`` — a hand-written ``jax.jit`` of ``lax.scan`` over episodes of ``lax.scan`` over
  steps of ``jax.vmap(step_env)`` (and ``vmap(reset_env)`` per episode), discounted returns summed
  alongside, compiled with the same XLA options as the diagram (:mod:`hrljax._xla_flags`).

Each case is compiled first, then both are run in alternating rounds until each has run
``--min-time`` seconds and ``--rounds`` times; the figure is lane-steps per second of the best
round. ``--json PATH`` writes the results.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import jaxlib  # noqa: E402
import numpy as np  # noqa: E402

import hrljax  # noqa: E402
from hrljax import Diagram, Runner, compile_diagram  # noqa: E402
from hrljax.blocks import function_block  # noqa: E402
from hrljax.envs import from_gymnax  # noqa: E402

GAIN = -0.5


def diagram_case(n: int, episodes: int):
    env = from_gymnax("Pendulum-v1")
    dg = Diagram("damping")
    dg.add(function_block("u", lambda s: GAIN * s[2:3]), inputs=["state"])
    runner = Runner(compile_diagram(dg, env), n)
    compile_s = runner.compile(runner.init())

    def run(seed):
        runner.seed = seed
        state = jax.block_until_ready(runner.init())
        t0 = time.perf_counter()
        _, m = runner.evaluate(state, episodes)
        jax.block_until_ready(m)
        return time.perf_counter() - t0, int(np.asarray(m.lane_steps).sum()), float(np.mean(m.J))

    return compile_s, run


def gymnax_case(n: int, episodes: int):
    import gymnax

    gx_env, params = gymnax.make("Pendulum-v1")
    steps, gamma = params.max_steps_in_episode, 0.99

    def program(seed):
        keys = jax.random.split(jax.random.PRNGKey(seed), n)

        def episode(carry, e):
            total = carry
            ks = jax.vmap(lambda k: jax.random.fold_in(k, e))(keys)
            obs, state = jax.vmap(gx_env.reset_env, (0, None))(ks, params)

            def step(c, t):
                obs, state, ret = c
                u = GAIN * obs[:, 2:3]
                obs, state, r, _, _ = jax.vmap(gx_env.step_env, (0, 0, 0, None))(ks, state, u, params)
                return (obs, state, ret + gamma ** t * r), None

            (_, _, ret), _ = jax.lax.scan(step, (obs, state, jnp.zeros(n)), jnp.arange(steps, dtype=jnp.float32))
            return total + ret, None

        total, _ = jax.lax.scan(episode, jnp.zeros(n), jnp.arange(episodes))
        return total / episodes

    t0 = time.perf_counter()
    compiled = jax.jit(program, compiler_options=hrljax._xla_flags.compile_options()).lower(jnp.int32(0)).compile()
    compile_s = time.perf_counter() - t0

    def run(seed):
        t0 = time.perf_counter()
        J = jax.block_until_ready(compiled(jnp.int32(seed)))
        return time.perf_counter() - t0, n * episodes * steps, float(np.mean(J))

    return compile_s, run


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description="Time gymnax's Pendulum-v1 in a diagram against gymnax's own loop.")
    ap.add_argument("--experiments", type=int, default=100, help="lanes, default 100")
    ap.add_argument("--episodes", type=int, default=20, help="episodes per timed run, default 20")
    ap.add_argument("--min-time", type=float, default=2.0, help="seconds each case runs at least, default 2")
    ap.add_argument("--rounds", type=int, default=5, help="rounds at least, default 5")
    ap.add_argument("--json", metavar="PATH", help="write the results as JSON to PATH")
    args = ap.parse_args(argv)
    if args.experiments < 1 or args.episodes < 1 or args.min_time <= 0 or args.rounds < 1:
        sys.stderr.write("bench_gymnax.py: error: --experiments, --episodes, --min-time and --rounds must be "
                         "positive\n")
        return 2
    cases = {"diagram": diagram_case(args.experiments, args.episodes),
             "gymnax": gymnax_case(args.experiments, args.episodes)}
    stats = {c: {"run_s": 0.0, "lane_steps": 0, "best": 0.0, "rounds": 0, "J": None} for c in cases}
    seed = 0
    while seed < args.rounds or any(s["run_s"] < args.min_time for s in stats.values()):
        for name, (_, run) in cases.items():
            dt, steps, J = run(seed)
            s = stats[name]
            s["run_s"] += dt
            s["lane_steps"] += steps
            s["best"] = max(s["best"], steps / dt)
            s["rounds"] += 1
            s["J"] = J
        seed += 1
    results = {}
    for name, s in stats.items():
        results[name] = {"lane_steps_per_s": s["best"], "mean_lane_steps_per_s": s["lane_steps"] / s["run_s"],
                         "compile_s": cases[name][0], "rounds": s["rounds"], "last_mean_J": s["J"]}
        print(f"{name:8s} {s['best']:>12,.0f} lane-steps/s (best; mean {s['lane_steps'] / s['run_s']:>12,.0f})   "
              f"compile {cases[name][0]:6.2f} s   {s['rounds']} runs", flush=True)
    ratio = results["diagram"]["lane_steps_per_s"] / results["gymnax"]["lane_steps_per_s"]
    print(f"diagram / gymnax {ratio:.2f}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"cases": results, "ratio_diagram_over_gymnax": ratio, "experiments": args.experiments,
                       "episodes": args.episodes, "xla_hoisted_loops": hrljax._xla_flags.HOISTED_LOOPS,
                       "jax": jax.__version__, "jaxlib": jaxlib.__version__}, f, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
