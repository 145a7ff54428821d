"""Command lines the project's way: a bad argument exits with status 2 and one line on stderr; a
closed standard output (``... | head``) ends the script quietly, as it ends ``cat``."""
from __future__ import annotations

import argparse
import os
import sys
from typing import Callable, Optional, Sequence

BROKEN_PIPE_STATUS = 141  # 128 + SIGPIPE: what a shell reports for a program killed by a closed pipe


def run_command(main: Callable[[Optional[Sequence[str]]], int], argv: Optional[Sequence[str]] = None) -> int:
    """``main(argv)``'s exit status; if its standard output is closed by the reader (``| head``),
    :data:`BROKEN_PIPE_STATUS` and no traceback. The script stops at its next write, like a
    program killed by ``SIGPIPE``: a campaign left unfinished resumes with ``--resume``."""
    try:
        status = main(argv)
        sys.stdout.flush()
        return status
    except BrokenPipeError:
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())  # the interpreter's own flush at exit
        return BROKEN_PIPE_STATUS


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


def add_devices_argument(p: argparse.ArgumentParser) -> None:
    """``--devices N``: the devices a run's experiments are spread over (see :func:`request_devices`)."""
    p.add_argument("--devices", type=int, default=None, metavar="N",
                   help="devices to spread the experiments over, each running its own block of experiments; the "
                   "numbers are the same on any number, bit for bit. Default: on CPU, one host device per usable "
                   "core (at most one per experiment), made before JAX starts; on a GPU/TPU machine, every local "
                   "accelerator")


def request_devices(args, prog: str, experiments: int) -> None:
    """Check ``--devices`` against ``experiments`` (exit 2) and, before JAX starts, ask for that many
    CPU host devices (default: the usable cores, at most ``experiments``). Call before any JAX
    computation; :func:`run_devices` then gives the count the run uses."""
    from hrljax.engine.devices import usable_cores, use_host_devices

    n = args.devices
    if n is not None and n < 1:
        usage_error(prog, f"--devices must be >= 1, got {n}")
    if n is not None and n > experiments:
        usage_error(prog, f"--devices {n} is more than the {experiments} experiment(s): at most one device per "
                    "experiment")
    try:
        use_host_devices(n if n is not None else min(usable_cores(), experiments))
    except RuntimeError:  # JAX has started (e.g. called in-process twice): the devices it has are the ones
        pass


def run_devices(args, prog: str, experiments: int) -> int:
    """The number of local devices the run uses: ``--devices`` or, by default, every local device
    (the host devices :func:`request_devices` made on CPU), at most one per experiment; exit 2 if
    ``--devices`` asks for more than there are."""
    import jax

    local = jax.local_devices()
    if args.devices is not None and args.devices > len(local):
        usage_error(prog, f"--devices {args.devices}: this process has {len(local)} {local[0].platform} device(s)")
    return args.devices if args.devices is not None else min(len(local), experiments)
