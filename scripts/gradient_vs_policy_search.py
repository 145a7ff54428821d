#!/usr/bin/env python
"""Low-level gains by gradient (h-grad) vs the thesis's H-PGPE and H-PI, at equal env-step budgets.

    python scripts/gradient_vs_policy_search.py --out DIR [--experiments 100] [--epochs 25]

Writes DIR/curves.npz (``J_<agent>``, ``L_<agent>``, ``steps_<agent>``: ``[experiments, epochs+1]``),
DIR/summary.json and DIR/J-vs-steps.png; see hrljax.experiments.gradient_agent.
"""
import argparse
import json
import os
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from hrljax.experiments.arguments import OneLineParser, run_command  # noqa: E402


def _positive(text):
    try:
        v = int(text)
    except ValueError:
        v = 0
    if v < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}")
    return v


def summarise(curves: dict) -> dict:
    """Final J (mean, 95 % half-width) per agent, and each agent's mean J once it has spent the
    budget the thriftiest agent spent in all (the last point within it)."""
    from hrljax.plotting import mean_and_ci

    budget = min(float(np.mean(c.steps[:, -1])) for c in curves.values())
    out = {"budget_steps": budget}
    for name, c in curves.items():
        mean, half = mean_and_ci(c.J)
        spent = np.mean(c.steps, 0)
        k = int(np.searchsorted(spent, budget, side="right") - 1)
        out[name] = {"final_J": float(mean[-1]), "final_J_ci95": float(half[-1]), "final_L": float(np.mean(c.L[:, -1])),
                     "steps": float(spent[-1]), "J_at_budget": float(mean[k]), "epoch_at_budget": k,
                     "J_mean": [float(v) for v in mean], "steps_mean": [float(v) for v in spent],
                     "seconds": round(c.seconds, 1)}
    return out


def main(argv):
    p = OneLineParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", required=True, help="output directory (created; must not exist)")
    p.add_argument("--experiments", type=_positive, default=100)
    p.add_argument("--epochs", type=_positive, default=25)
    p.add_argument("--grad-steps", type=_positive, default=10, help="gradient steps after each learning run")
    p.add_argument("--learning-rate", type=float, default=0.01, help="Adam's step size for the gains")
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    if os.path.exists(args.out):
        p.error(f"--out {args.out} exists; give a new directory")
    if not args.learning_rate > 0:
        p.error("--learning-rate must be > 0")
    from hrljax.experiments.gradient_agent import AGENTS, compare
    from hrljax.plotting import plot_curves

    curves = compare(n_experiments=args.experiments, epochs=args.epochs, grad_steps=args.grad_steps,
                     learning_rate=args.learning_rate, seed=args.seed,
                     progress=lambda name, e: print(f"{name}: epoch {e}/{args.epochs}", flush=True))
    tmp = args.out + ".partial"
    os.makedirs(tmp)
    np.savez(os.path.join(tmp, "curves.npz"), **{f"{k}_{n}": getattr(c, k) for n, c in curves.items()
                                                 for k in ("J", "L", "steps")})
    summary = {"settings": vars(args), "agents": list(AGENTS), "precision": "float32", **summarise(curves)}
    with open(os.path.join(tmp, "summary.json"), "w") as f:
        json.dump(summary, f, indent=2)
    plot_curves({n: c.J for n, c in curves.items()}, "J", os.path.join(tmp, "J-vs-steps.png"),
                xlabel="env steps spent learning (mean)", x={n: np.mean(c.steps, 0) for n, c in curves.items()},
                title="ship steering (small): mean J, 95 % band")
    os.rename(tmp, args.out)
    for name in curves:
        s = summary[name]
        print(f"{name:7s} final J {s['final_J']:.1f} +- {s['final_J_ci95']:.1f}  J at {summary['budget_steps']:.3g} "
              f"steps {s['J_at_budget']:.1f}  ({s['seconds']} s)")
    return 0


if __name__ == "__main__":
    sys.exit(run_command(main, sys.argv[1:]))
