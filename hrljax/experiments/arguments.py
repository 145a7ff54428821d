"""Command-line arguments the project's way: a bad one exits with status 2 and one line on stderr."""
from __future__ import annotations

import argparse
import sys


class OneLineParser(argparse.ArgumentParser):
    """An ``argparse.ArgumentParser`` whose errors are one line ``PROG: error: MESSAGE`` on stderr and
    exit status 2, without the usage dump."""

    def error(self, message):
        usage_error(self.prog, message)


def usage_error(prog: str, message: str):
    """Write ``PROG: error: MESSAGE`` to stderr and exit with status 2."""
    sys.stderr.write(f"{prog}: error: {message}\n")
    raise SystemExit(2)


def add_run_arguments(p: argparse.ArgumentParser, *, epochs: int, results: str) -> None:
    """The run-size arguments of a campaign command line: ``--experiments`` (default 100),
    ``--epochs`` (default ``epochs``), ``--seed``, ``--first-experiment`` and ``--out`` (results go to
    ``OUT/<results>/``)."""
    p.add_argument("--experiments", type=int, default=100, help="independent experiments, vmapped (default 100)")
    p.add_argument("--epochs", type=int, default=epochs,
                   help=f"epochs of learning; evaluations = epochs + 1 (default {epochs})")
    p.add_argument("--seed", type=int, default=0, help="experiment i uses fold_in(PRNGKey(seed), i) (default 0)")
    p.add_argument("--first-experiment", type=int, default=0,
                   help="index of the first experiment, to split a sweep (default 0)")
    p.add_argument("--out", default="results", help=f"output directory; results go to OUT/{results}/ (default results)")


def check_run_arguments(args, prog: str) -> None:
    """The run-size arguments every campaign command line has: ``--experiments >= 1``,
    ``--epochs >= 0``, ``--first-experiment >= 0`` (if it has one), ``--learn-episodes`` /
    ``--eval-episodes >= 1`` when given; a bad one exits with status 2 and one line (:func:`usage_error`)."""
    if args.experiments < 1:
        usage_error(prog, f"--experiments must be >= 1, got {args.experiments}")
    if args.epochs < 0:
        usage_error(prog, f"--epochs must be >= 0, got {args.epochs}")
    if getattr(args, "first_experiment", 0) < 0:
        usage_error(prog, f"--first-experiment must be >= 0, got {args.first_experiment}")
    for flag, value in (("--learn-episodes", args.learn_episodes), ("--eval-episodes", args.eval_episodes)):
        if value is not None and value < 1:
            usage_error(prog, f"{flag} must be >= 1, got {value}")
