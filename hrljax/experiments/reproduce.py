"""The thesis's chapter 5 at full scale: every campaign of thesis §5.4–5.5, its figures and a report.

``python scripts/reproduce_thesis.py --out DIR`` runs, with the thesis settings (100 experiments,
25 epochs, the protocol of docs/semantics.md#the-evaluate-learn-protocol):

* small domain: flat GPOMDP, PGPE, REPS, RWR; H-GPOMDP, H-PGPE, H-PI;
* regular domain: H-PGPE, H-PI;
* the preset comparison: H-PGPE (small) and flat GPOMDP under the other preset (``corrected``
  when ``--preset thesis``, and vice versa).

Each campaign writes ``DIR/<campaign>/`` exactly like ``scripts/ship_steering.py``
(``metrics.npz``, ``summary.json``, ``J.png``, ``L.png``, ``diagram.png``) plus ``records.npz``
(trajectories of the recorded evaluation episodes, parameters after every fit); then
``DIR/figures/*.png`` (thesis Fig. 5.5–5.25) and ``DIR/REPORT.md`` are written from what is in
``DIR``. While a campaign runs it checkpoints after every epoch into ``DIR/.checkpoints/<campaign>/``;
``--resume`` skips finished campaigns and continues interrupted ones from their last completed
epoch (same final arrays as an uninterrupted run).

``--precision`` chooses the precision policy of every campaign (:mod:`hrljax.precision`; default
:data:`hrljax.experiments.presets.DEFAULT_PRECISION`); it is one of the settings a finished
campaign or a checkpoint must match to be kept or resumed.

This module is the command line; the work is done by :mod:`~hrljax.experiments.thesis_campaigns`
(the campaign list), :mod:`~hrljax.experiments.campaign_runs` (running, resuming and loading a
campaign; the compiled-runner cache), :mod:`~hrljax.experiments.statistics`,
:mod:`~hrljax.experiments.thesis_figures` and :mod:`~hrljax.experiments.report`.
"""
from __future__ import annotations

import argparse
import os
import shutil
import tempfile
import time
from typing import List, Optional, Sequence

from hrljax.experiments.campaign_runs import precheck_resume, run_campaign
from hrljax.experiments.presets import DEFAULT_PRECISION, PRESETS
from hrljax.experiments.report import build_report
from hrljax.experiments.arguments import (OneLineParser, add_devices_argument, check_run_arguments, request_devices,
                                          run_devices, usage_error)
from hrljax.experiments.cluster_arguments import add_cluster_arguments, check_cluster_arguments, start_cluster
from hrljax.experiments.thesis_campaigns import Campaign, campaigns


def build_parser(prog: str = "reproduce_thesis.py") -> argparse.ArgumentParser:
    names = [c.name for c in campaigns("thesis")]
    p = OneLineParser(prog=prog, description="Reproduce the thesis's chapter 5: every ship-steering campaign of "
                "thesis §5.4-5.5 (100 experiments x 25 epochs each), the thesis's figures and DIR/REPORT.md.")
    p.add_argument("--out", default="reproduction", help="output directory (default reproduction)")
    p.add_argument("--campaigns", default="all", metavar="LIST",
                   help="comma-separated subset of: " + ", ".join(names) + " (the last two are the preset "
                   "comparison; with --preset corrected their suffix is -thesis). Default all")
    p.add_argument("--experiments", type=int, default=100, help="experiments per campaign (default 100)")
    p.add_argument("--epochs", type=int, default=25, help="epochs per campaign (default 25)")
    p.add_argument("--seed", type=int, default=0, help="experiment i uses fold_in(PRNGKey(seed), i) (default 0)")
    p.add_argument("--learn-episodes", type=int, default=None,
                   help="env episodes per learning run, for a quick look (default: the thesis protocol)")
    p.add_argument("--eval-episodes", type=int, default=None,
                   help="env episodes per evaluation run, for a quick look (default: the thesis protocol)")
    p.add_argument("--preset", default="thesis", metavar="NAME",
                   help=f"preset of the main campaigns: one of {', '.join(PRESETS)}; the comparison campaigns use "
                   "the other one (default thesis)")
    from hrljax.experiments.cli import add_compile_cache_argument, add_precision_argument

    add_precision_argument(p)
    add_compile_cache_argument(p)
    add_devices_argument(p)
    p.add_argument("--side-by-side", type=int, default=None, metavar="K",
                   help="campaigns run at the same time, each on its share of the --devices (default: one campaign "
                   "per device, longest first; the numbers are the same either way)")
    p.add_argument("--sync-every", type=int, default=5, metavar="N",
                   help="epochs between sync points (checkpoint, progress bar); in between every experiment runs "
                   "at its own pace (default 5)")
    p.add_argument("--resume", action="store_true",
                   help="keep finished campaigns and continue interrupted ones from their last sync point")
    p.add_argument("--report-only", action="store_true", help="only rebuild figures and REPORT.md from DIR")
    p.add_argument("--no-progress", action="store_true", help="no progress bars on stderr")
    add_cluster_arguments(p)
    return p


def select(arg: str, preset: str, prog: str, precision: str = DEFAULT_PRECISION) -> List[Campaign]:
    allc = campaigns(preset, precision)
    if arg.strip() in ("", "all"):
        return allc
    by_name = {c.name: c for c in allc}
    out = []
    for name in [s.strip() for s in arg.split(",") if s.strip()]:
        if name not in by_name:
            usage_error(prog, f"unknown campaign {name!r} in --campaigns; choose from {', '.join(by_name)}")
        if by_name[name] not in out:
            out.append(by_name[name])
    return out


def main(argv: Optional[Sequence[str]] = None, prog: str = "reproduce_thesis.py") -> int:
    from hrljax.compile_cache import enable_compile_cache
    from hrljax.experiments.cli import check_precision_argument, enable_precision

    args = build_parser(prog).parse_args(argv)
    if args.preset not in PRESETS:
        usage_error(prog, f"unknown --preset {args.preset!r}; choose one of {', '.join(PRESETS)}")
    check_precision_argument(args.precision, prog)
    selected = select(args.campaigns, args.preset, prog, args.precision)
    check_run_arguments(args, prog)
    if args.sync_every < 1:
        usage_error(prog, f"--sync-every must be >= 1, got {args.sync_every}")
    if args.side_by_side is not None and args.side_by_side < 1:
        usage_error(prog, f"--side-by-side must be >= 1, got {args.side_by_side}")
    plan = check_cluster_arguments(args, prog)
    if plan is not None and args.report_only:
        usage_error(prog, "--report-only runs no campaign: run it as one process, without --coordinator")
    if plan is not None and (args.side_by_side or 1) > 1:
        usage_error(prog, f"--side-by-side {args.side_by_side} with --coordinator: the processes of a shared run "
                    "take the campaigns one at a time, each on all its devices")
    writes = plan is None or plan.process_id == 0  # the other processes of a shared run write nothing
    created = writes and not os.path.exists(args.out)
    if writes:
        try:
            os.makedirs(args.out, exist_ok=True)
            fd, probe = tempfile.mkstemp(prefix=".probe-", dir=args.out)  # unique: several runs may share DIR
            os.close(fd)
            os.unlink(probe)
        except OSError as err:
            usage_error(prog, f"--out {args.out!r} cannot be written: {err.strerror or err}")
    if not args.report_only:
        mine = args.experiments if plan is None else plan.lanes(args.experiments)  # the experiments it runs
        request_devices(args, prog, mine)  # before JAX starts
        enable_precision(args.precision)  # before any array is created
        enable_compile_cache(not args.no_compile_cache)
        try:
            start_cluster(plan, args, prog)  # before any array is created
        except SystemExit:
            if created:
                shutil.rmtree(args.out, ignore_errors=True)
            raise
        n_devices = run_devices(args, prog, mine)
        at_once = 1 if plan is not None else min(n_devices, len(selected)) if args.side_by_side is None else \
            args.side_by_side
        if at_once > n_devices:
            usage_error(prog, f"--side-by-side {at_once} is more than the {n_devices} device(s): each campaign needs "
                        "at least one")

    from hrljax.checkpoint import CheckpointError

    t0 = time.perf_counter()
    if not args.report_only:
        if args.resume:
            try:
                precheck_resume(selected, args.out, args, shared=plan is not None)
            except CheckpointError as err:
                usage_error(prog, str(err))
        import jax

        from hrljax.experiments.campaign_slots import device_slots, run_side_by_side

        slots = device_slots(jax.local_devices()[:n_devices], at_once)
        alone = len(slots) == 1  # side by side: one log line per finished campaign, no progress bars

        def run(c, devices):
            return run_campaign(c, args.out, args, log=lambda m: print(m, flush=True),
                                devices=devices if len(devices) > 1 or not alone else None,
                                progress=(not args.no_progress) and alone, shared=plan is not None)

        try:
            run_side_by_side(selected, slots, run)
        except CheckpointError as err:
            usage_error(prog, str(err))
    if not writes:
        print(f"process {plan.process_id} of {plan.num_processes}: ran its experiments of {len(selected)} "
              "campaign(s); process 0 writes the results and the report")
        return 0
    notes = []
    if not args.report_only:
        notes.append(f"This invocation ran {len(selected)} campaign(s) in {time.perf_counter() - t0:.0f} s "
                     f"(wall, including compilation and figures of each campaign).")
    path = build_report(args.out, args.preset, notes)
    print(f"wrote {path}")
    return 0
