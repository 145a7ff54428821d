#!/usr/bin/env python
"""Gradient of a two-level rollout vs central finite differences (hrljax.experiments.gradient_check).

    python scripts/gradient_check.py --json PATH

prints and writes ``{"grad", "finite_difference", "max_rel_err", "params", ...}``; exits 1 if
``max_rel_err`` is above ``--tolerance`` (default 1e-4) or an event moved under a perturbation.
"""
import argparse
import json
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from hrljax.experiments.arguments import OneLineParser, run_command  # noqa: E402


def main(argv):
    p = OneLineParser(description=__doc__.splitlines()[0])
    p.add_argument("--json", metavar="PATH", help="write the result here (JSON)")
    p.add_argument("--episodes", type=int, default=1, help="evaluation episodes of the rollout (default 1)")
    p.add_argument("--cycles", type=int, default=400, help="cycles of the rollout (default 400)")
    p.add_argument("--tolerance", type=float, default=1e-4, help="goal for max_rel_err (default 1e-4)")
    args = p.parse_args(argv)
    if args.episodes < 1 or args.cycles < 1:
        p.error("--episodes and --cycles must be positive integers")
    if args.json and not os.path.isdir(os.path.dirname(os.path.abspath(args.json))):
        p.error(f"--json {args.json}: its directory does not exist")
    import jax

    jax.config.update("jax_enable_x64", True)
    from hrljax.experiments.gradient_check import gradient_check

    result = gradient_check(episodes=args.episodes, cycles=args.cycles)
    for name, g, fd in zip(result.params, result.grad, result.finite_difference):
        print(f"{name:14s} grad {g: .10e}   finite difference {fd: .10e}")
    print(f"objective {result.objective:.10f}  max_rel_err {result.max_rel_err:.3e}  "
          f"events unchanged: {result.same_events}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(result.as_json(), f, indent=2)
    return 0 if result.max_rel_err <= args.tolerance and result.same_events else 1


if __name__ == "__main__":
    sys.exit(run_command(main, sys.argv[1:]))
