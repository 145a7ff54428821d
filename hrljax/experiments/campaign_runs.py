"""Running a campaign into its directory ``DIR/<campaign>/`` and reading it back.

:func:`run_campaign` runs (or, when resuming, keeps or continues) one campaign with a compiled
runner from a :class:`RunnerCache`; :func:`precheck_resume` validates every finished output or
checkpoint before anything is overwritten; :func:`load_campaign` reads a finished campaign
(:class:`Loaded`) for the statistics, figures and report.
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
from typing import NamedTuple, Optional, Sequence

import numpy as np

from hrljax.experiments.thesis_campaigns import Campaign, get_experiment, recording_for


class RunnerCache:
    """Compiled runners by campaign settings, so that each is built and compiled once.

    The compiled programs do not depend on the number of epochs or episodes (those are run-time
    arguments), so a notebook or a test calling :func:`run_campaign` again reuses them. One cache
    lives for the whole process (:data:`RUNNERS`, the default of :func:`run_campaign` and
    :func:`cached_runner`); pass another to keep runners apart, or call :meth:`clear`.
    """

    def __init__(self):
        self._runners: dict = {}

    def __len__(self) -> int:
        return len(self._runners)

    def clear(self) -> None:
        """Forget every runner (the next request builds and compiles it again)."""
        self._runners.clear()

    def get(self, c: Campaign, exp, n_experiments: int, seed: int, learn_episodes: int, devices=None, share=None):
        """The runner of campaign ``c`` (with its recording) on ``devices`` (as :class:`~hrljax.Runner`
        takes them), built on the first request; with ``share`` (a :class:`~hrljax.cluster_run.Share`
        of the ``n_experiments``), for this process's experiments."""
        from hrljax.experiments.protocol import make_runner

        record = recording_for(c, exp, n_experiments, learn_episodes)
        rec_key = None if record is None else (tuple(record.trajectory_experiments), record.trajectory_episodes,
                                               record.trajectory_every, record.trajectory_max_steps,
                                               tuple(sorted(record.fit_params)), record.max_fits)
        lanes = None if share is None else (share.first, share.count)
        key = (c.algorithm, c.domain, c.preset, c.precision, n_experiments, seed, rec_key, devices, lanes)
        if key not in self._runners:
            self._runners[key] = make_runner(exp, n_experiments, seed, 0, record, devices=devices, share=share)
        return self._runners[key]


RUNNERS = RunnerCache()  # the process's runners: the default of run_campaign and cached_runner


def cached_runner(c: Campaign, exp, n_experiments: int, seed: int, learn_episodes: int,
                  cache: Optional[RunnerCache] = None, devices=None, share=None):
    """A runner for campaign ``c`` (with its recording) on ``devices`` from ``cache`` (default
    :data:`RUNNERS`), built and compiled once per cache (see :class:`RunnerCache`); ``share``: as
    :meth:`RunnerCache.get`."""
    return (RUNNERS if cache is None else cache).get(c, exp, n_experiments, seed, learn_episodes, devices, share)


def _settings(c: Campaign, exp, args) -> dict:
    return {"algorithm": c.algorithm, "domain": c.domain, "preset": c.preset, "experiments": args.experiments,
            "first_experiment": 0, "epochs": args.epochs, "seed": args.seed,
            "learn_episodes": args.learn_episodes or exp.learn_episodes,
            "eval_episodes": args.eval_episodes or exp.eval_episodes, "precision": c.precision}


def _finished(target: str, settings: dict) -> Optional[bool]:
    """None: no finished campaign in ``target``; True: finished with ``settings``; False: other settings."""
    path = os.path.join(target, "summary.json")
    if not os.path.exists(path) or not os.path.exists(os.path.join(target, "metrics.npz")):
        return None
    try:
        with open(path) as f:
            s = json.load(f)
    except (OSError, ValueError):
        return False
    return all(s.get(k) == v for k, v in settings.items())


def _summary_precision(target: str) -> Optional[str]:
    """The precision recorded in ``target/summary.json`` (None if absent or unreadable)."""
    try:
        with open(os.path.join(target, "summary.json")) as f:
            return json.load(f).get("precision")
    except (OSError, ValueError, AttributeError):
        return None


def run_campaign(c: Campaign, out: str, args, log=print, on_epoch=None,
                 runners: Optional[RunnerCache] = None, devices=None, progress: Optional[bool] = None,
                 shared: bool = False) -> dict:
    """Run (or, with ``args.resume``, skip / resume) campaign ``c``; returns a status dict.

    ``runners``: where its compiled runner is kept (default :data:`RUNNERS`, the process's);
    ``devices``: the devices its experiments are spread over (as :class:`~hrljax.Runner` takes
    them); ``progress``: its progress bar (default: unless ``args.no_progress``). ``shared``: the
    campaign is shared by the processes of a multi-process run (every process calls this, for the
    campaigns in the same order; each runs its experiments on its ``devices``, process 0 decides
    what is kept, writes the checkpoints and the results, and logs)."""
    from hrljax import cluster
    from hrljax.experiments.cli import save_results
    from hrljax.experiments.protocol import run_protocol

    writes = not shared or cluster.process_id() == 0
    exp = get_experiment(c)
    settings = _settings(c, exp, args)
    target = os.path.join(out, c.name)
    done = bool(args.resume and writes and _finished(target, settings))
    if shared:
        done = cluster.broadcast_json(done)
    if done:
        if writes:
            log(f"{c.name}: already complete, kept")
        return {"name": c.name, "status": "kept"}
    ckpt = os.path.join(out, ".checkpoints", c.name)
    share = None
    if shared:
        from hrljax.cluster_run import Share

        share = Share(args.experiments, 0, None, recording_for(c, exp, args.experiments, settings["learn_episodes"]))
    runner = cached_runner(c, exp, args.experiments, args.seed, settings["learn_episodes"], runners, devices, share)
    progress = (not args.no_progress if progress is None else progress) and writes
    res = run_protocol(exp, args.experiments, args.epochs, args.seed, 0, progress=progress,
                       learn_episodes=args.learn_episodes, eval_episodes=args.eval_episodes, runner=runner,
                       checkpoint=ckpt, resume=args.resume, campaign=c.name, on_epoch=on_epoch,
                       sync_every=getattr(args, "sync_every", 5), share=share)
    n_devices = 1 if devices is None else (devices if isinstance(devices, int) else len(devices))
    extra = {"devices": n_devices}
    if shared:
        from hrljax.experiments.cluster_arguments import cluster_total

        extra = {"devices": cluster_total(n_devices), "processes": cluster.process_count()}
    if not writes:
        return {"name": c.name, "status": "ran", "wall_s": res.wall_s, "resumed_from": res.resumed_from}
    ns = argparse.Namespace(algorithm=c.algorithm, domain=c.domain, experiments=args.experiments,
                            first_experiment=0, epochs=args.epochs, seed=args.seed,
                            learn_episodes=args.learn_episodes, eval_episodes=args.eval_episodes)
    save_results(res, exp, ns, target, extra)
    shutil.rmtree(ckpt, ignore_errors=True)
    ok = ~np.asarray(res.diverged, bool)
    resumed = "" if res.resumed_from is None else f", resumed after point {res.resumed_from}"
    log(f"{c.name}: J {res.J[ok, 0].mean():.1f} -> {res.J[ok, -1].mean():.1f}, wall {res.wall_s:.1f} s "
        f"(compile {res.compile_s:.1f} s){resumed}" if ok.any() else f"{c.name}: every experiment diverged")
    return {"name": c.name, "status": "ran", "wall_s": res.wall_s, "resumed_from": res.resumed_from}


def precheck_resume(selected: Sequence[Campaign], out: str, args, shared: bool = False) -> None:
    """With ``--resume``: validate every selected campaign's finished output or checkpoint first,
    so that a mismatch stops the run before anything is overwritten (raises CheckpointError).
    ``shared``: every process of a multi-process run calls this; process 0 checks, all raise."""
    from hrljax import cluster
    from hrljax.checkpoint import CheckpointError

    if not shared:
        return _precheck(selected, out, args)
    problem = None
    if cluster.process_id() == 0:
        try:
            _precheck(selected, out, args)
        except CheckpointError as err:
            problem = str(err)
    problem = cluster.broadcast_json(problem)
    if problem is not None:
        raise CheckpointError(problem)


def _precheck(selected: Sequence[Campaign], out: str, args) -> None:
    from hrljax.checkpoint import CheckpointError, read_manifest
    from hrljax.experiments.protocol import check_precision, latest_checkpoint

    for c in selected:
        exp = get_experiment(c)
        settings = _settings(c, exp, args)
        target = os.path.join(out, c.name)
        done = _finished(target, settings)
        if done:
            continue
        prefix = latest_checkpoint(os.path.join(out, ".checkpoints", c.name))
        if prefix is not None:  # the protocol checks the full settings (recording included) when it loads
            manifest = read_manifest(prefix)
            if manifest.get("campaign") != c.name:
                raise CheckpointError(f"checkpoint {prefix}.json belongs to campaign {manifest.get('campaign')!r}, "
                                      f"not {c.name!r}; point --out elsewhere or run without --resume")
            check_precision(prefix, manifest, settings)
            found = manifest.get("settings", {})
            diff = [f"{k}: checkpoint {found.get(k)!r}, now {v!r}" for k, v in settings.items() if found.get(k) != v]
            if diff:
                raise CheckpointError(f"checkpoint {prefix}.json of {c.name} was made with other settings ("
                                      + "; ".join(diff) + "); resume with the same settings or run without --resume")
        elif done is False:
            made = _summary_precision(target)
            if made is not None and made != c.precision:
                raise CheckpointError(f"{target} holds a finished {c.name} computed in precision {made!r}, not "
                                      f"{c.precision!r}; resume with --precision {made}, or run without --resume "
                                      "to replace it")
            raise CheckpointError(f"{target} holds a finished {c.name} made with other settings; resume with "
                                  "the same settings, or run without --resume to replace it")


class Loaded(NamedTuple):
    """A finished campaign read back from ``DIR/<campaign>/`` (:func:`load_campaign`)."""

    campaign: Campaign
    J: np.ndarray
    L: np.ndarray
    summary: dict
    records: dict
    ok: np.ndarray  # rows kept in the means (not diverged)


def load_campaign(c: Campaign, out: str) -> Optional[Loaded]:
    """Campaign ``c`` as written in ``out/<c.name>/`` (None if it is missing or unreadable); its
    precision is the one its ``summary.json`` records."""
    d = os.path.join(out, c.name)
    try:
        with open(os.path.join(d, "summary.json")) as f:
            summary = json.load(f)
        with np.load(os.path.join(d, "metrics.npz"), allow_pickle=False) as z:
            J, L = z["J"], z["L"]
    except (OSError, ValueError, KeyError):
        return None
    records = {}
    if os.path.exists(os.path.join(d, "records.npz")):
        with np.load(os.path.join(d, "records.npz"), allow_pickle=False) as z:
            records = {k: z[k] for k in z.files}
    if "precision" in summary:
        c = c._replace(precision=summary["precision"])
    first = int(summary.get("first_experiment", 0))
    bad = {int(i) - first for i in summary.get("diverged", [])}
    ok = np.array([i not in bad for i in range(J.shape[0])], bool)
    ok &= np.all(np.isfinite(J), axis=1) & np.all(np.isfinite(L), axis=1)
    return Loaded(c, J, L, summary, records, ok)
