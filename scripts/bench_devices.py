"""Where a run on two host devices loses against two processes: one device's block alone, both
blocks side by side in threads, the split and join around them, and the whole 2-device ``learn``.

    python scripts/bench_devices.py [--experiments 100] [--episodes 20] [--repeats 15] [--json PATH]

H-PGPE learning (float32) on 2 host devices; each figure is the best (and mean) over ``--repeats``
calls in milliseconds, all measured in this one process.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time

from hrljax.engine.devices import use_host_devices


def _timed(fn, repeats: int) -> dict:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return {"best_ms": 1e3 * min(times), "mean_ms": 1e3 * sum(times) / len(times)}


def measure(n_experiments: int, n_episodes: int, repeats: int) -> dict:
    """The timings, on two host devices (made before JAX starts)."""
    use_host_devices(2)
    import jax

    from hrljax import Runner, compile_diagram
    from hrljax.engine.devices import in_parallel
    from hrljax.experiments import experiment

    exp = experiment("h-pgpe", "small")
    compiled = compile_diagram(exp.diagram, exp.env, precision="float32")
    one, two = Runner(compiled, n_experiments, devices=1), Runner(compiled, n_experiments, devices=2)
    state = two.init()
    one.compile(one.init())
    two.compile(state)
    parts = two._split(state)
    blocks = [lambda g=g, p=p: jax.block_until_ready(g.learn(p, n_episodes)) for g, p in zip(two.groups, parts)]
    runs = in_parallel(blocks)
    single = one.init()
    return {
        "experiments": n_experiments, "episodes": n_episodes,
        "one_device": _timed(lambda: jax.block_until_ready(one.learn(single, n_episodes)), repeats),
        "block_0_alone": _timed(blocks[0], repeats),
        "block_1_alone": _timed(blocks[1], repeats),
        "blocks_in_two_threads": _timed(lambda: in_parallel(blocks), repeats),
        "split": _timed(lambda: jax.block_until_ready(two._split(state)), repeats),
        "join": _timed(lambda: jax.block_until_ready(two._join_runs(runs)), repeats),
        "two_devices": _timed(lambda: jax.block_until_ready(two.learn(state, n_episodes)), repeats),
    }


def main(argv=None) -> int:
    from hrljax.experiments.arguments import OneLineParser

    ap = OneLineParser(description=__doc__.splitlines()[0])
    ap.add_argument("--experiments", type=int, default=100, help="experiments (at least 2), default 100")
    ap.add_argument("--episodes", type=int, default=20, help="learning episodes per call, default 20")
    ap.add_argument("--repeats", type=int, default=15, help="calls timed per figure, default 15")
    ap.add_argument("--json", default=None, metavar="PATH", help="write the timings as JSON to PATH")
    args = ap.parse_args(argv)
    for name, least in (("experiments", 2), ("episodes", 1), ("repeats", 1)):
        if getattr(args, name) < least:
            ap.error(f"--{name} must be >= {least}, got {getattr(args, name)}")
    if args.json and not os.path.isdir(os.path.dirname(os.path.abspath(args.json))):
        ap.error(f"--json: no directory {os.path.dirname(os.path.abspath(args.json))!r}")
    out = measure(args.experiments, args.episodes, args.repeats)
    for key, value in out.items():
        if isinstance(value, dict):
            print(f"{key:22s} best {value['best_ms']:8.1f} ms   mean {value['mean_ms']:8.1f} ms")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(out, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
