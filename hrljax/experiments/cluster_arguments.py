"""The command lines' multi-machine arguments: ``--coordinator HOST:PORT --num-processes P --process-id K``.

Every process of the run is started with the same arguments but ``--process-id``; process 0
hosts the coordinator on ``HOST:PORT`` (``HOST`` names its machine) and writes the results, the
others write nothing (:mod:`hrljax.cluster`, :mod:`hrljax.cluster_run`). A bad combination exits
with status 2 and one line before anything is written, as does a coordinator (or a process) that
does not come within ``--coordinator-timeout`` seconds.
"""
from __future__ import annotations

import argparse
import math
from typing import NamedTuple, Optional

from hrljax.experiments.arguments import usage_error

# arguments that may differ between the processes of one run (everything else must agree)
PER_PROCESS = ("process_id", "out", "no_progress", "no_compile_cache", "coordinator_timeout", "devices")


class ClusterPlan(NamedTuple):
    """This process's place in a multi-process run, from the command line."""

    address: object  # hrljax.cluster.Address
    num_processes: int
    process_id: int
    timeout: float

    def lanes(self, n: int) -> int:
        """How many of a run's ``n`` lanes this process runs."""
        from hrljax.cluster import experiment_range

        return experiment_range(n, self.process_id, self.num_processes)[1]


def add_cluster_arguments(p: argparse.ArgumentParser) -> None:
    """``--coordinator``, ``--num-processes``, ``--process-id`` and ``--coordinator-timeout``."""
    g = p.add_argument_group("several machines", "run the experiments on several processes (machines): each runs "
                             "a contiguous range of them on its own devices, process 0 writes the results")
    g.add_argument("--coordinator", default=None, metavar="HOST:PORT",
                   help="the address of process 0, which hosts the coordinator on PORT (a free port on its machine)")
    g.add_argument("--num-processes", type=int, default=None, metavar="P", help="the number of processes of the run")
    g.add_argument("--process-id", type=int, default=None, metavar="K", help="this process's index, 0 .. P-1")
    g.add_argument("--coordinator-timeout", type=float, default=60.0, metavar="S",
                   help="seconds to wait for the coordinator and the other processes before giving up (default 60)")


def check_cluster_arguments(args, prog: str) -> Optional[ClusterPlan]:
    """The run's :class:`ClusterPlan` (``None`` for a single process); a bad combination exits with
    status 2 and one line (:func:`~hrljax.experiments.arguments.usage_error`)."""
    from hrljax.cluster import parse_address

    given = [name for name, value in (("--coordinator", args.coordinator), ("--num-processes", args.num_processes),
                                      ("--process-id", args.process_id)) if value is not None]
    if not given:
        return None
    if len(given) < 3:
        missing = [n for n in ("--coordinator", "--num-processes", "--process-id") if n not in given]
        usage_error(prog, f"{' and '.join(given)} without {' and '.join(missing)}: a run on several processes needs "
                    "all three")
    try:
        address = parse_address(args.coordinator)
    except ValueError as err:
        usage_error(prog, f"--coordinator {err}")
    if args.num_processes < 1:
        usage_error(prog, f"--num-processes must be >= 1, got {args.num_processes}")
    if args.process_id < 0:
        usage_error(prog, f"--process-id must be >= 0, got {args.process_id}")
    if args.process_id >= args.num_processes:
        usage_error(prog, f"--process-id {args.process_id} is not one of the {args.num_processes} processes "
                    f"(0 .. {args.num_processes - 1})")
    if not (math.isfinite(args.coordinator_timeout) and args.coordinator_timeout > 0):
        usage_error(prog, f"--coordinator-timeout must be a number of seconds > 0, got {args.coordinator_timeout}")
    if args.num_processes > args.experiments:
        usage_error(prog, f"--num-processes {args.num_processes} is more than the {args.experiments} experiments "
                    "(each process runs at least one)")
    return ClusterPlan(address, args.num_processes, args.process_id, args.coordinator_timeout)


def run_settings(args) -> dict:
    """The arguments every process of one run must share (all but :data:`PER_PROCESS`)."""
    return {k: v for k, v in sorted(vars(args).items()) if k not in PER_PROCESS}


def cluster_total(count: int) -> int:
    """The sum of every process's ``count`` (e.g. of devices; a collective call)."""
    from hrljax import cluster
    from hrljax.precision import HOST_INT

    return int(sum(int(part["n"]) for part in cluster.gather({"n": HOST_INT.type(count)})))


def start_cluster(plan: Optional[ClusterPlan], args, prog: str) -> None:
    """Meet the other processes and start JAX's distributed runtime (nothing for a single process);
    a coordinator or a process that does not come, or processes started with other arguments,
    exit with status 2 and one line. Call before any JAX computation."""
    if plan is None:
        return
    from hrljax.cluster import ClusterError, initialize

    try:
        initialize(plan.address, plan.process_id, plan.num_processes, plan.timeout, run_settings(args))
    except ClusterError as err:
        usage_error(prog, str(err))
