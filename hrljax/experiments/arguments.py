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


def check_run_arguments(args, prog: str) -> None:
    """The run-size arguments every campaign command line has: ``--experiments >= 1``,
    ``--epochs >= 0``, ``--first-experiment >= 0``, ``--learn-episodes`` / ``--eval-episodes >= 1``
    when given; a bad one exits with status 2 and one line (:func:`usage_error`)."""
    if args.experiments < 1:
        usage_error(prog, f"--experiments must be >= 1, got {args.experiments}")
    if args.epochs < 0:
        usage_error(prog, f"--epochs must be >= 0, got {args.epochs}")
    if args.first_experiment < 0:
        usage_error(prog, f"--first-experiment must be >= 0, got {args.first_experiment}")
    for flag, value in (("--learn-episodes", args.learn_episodes), ("--eval-episodes", args.eval_episodes)):
        if value is not None and value < 1:
            usage_error(prog, f"{flag} must be >= 1, got {value}")
