"""The evaluate / learn protocol for any compiled diagram: evaluate, then ``epochs`` x (learn, evaluate).

:func:`run_protocol` drives the engine's per-lane schedule (:class:`~hrljax.engine.runner.ScheduleRunner`:
every experiment at its own pace inside one jitted program, the batch shrinking for long tails,
smaller programs compiled in the background); the Python loop only walks the *sync points*
(every ``sync_every`` epochs), where the progress bar moves, a checkpoint is written when asked,
divergence is checked, and the trajectories and fitted parameters recorded through the runner's
:class:`~hrljax.engine.advance.Recording` are collected. Any diagram with any environment runs it;
:mod:`hrljax.experiments.protocol` is the thesis's use of it.

**Checkpoints and resume.** With ``checkpoint=DIR`` the state at each sync point (every lane has
completed the same evaluation point) goes to ``DIR/epoch-XXXX.{npz,json}``
(:mod:`hrljax.checkpoint`): the runner state without its dataset buffers (``data`` fields; a
learning run starts by emptying them, and a flat GPOMDP's buffer is 960 MB for 100 experiments),
the curves and recordings so far, the lane-step count and a divergence mask. With ``resume=True``
the run continues after the newest checkpoint, whose campaign and settings must match; the rest
of the run is the same computation on the same state, so it ends with the same arrays as an
uninterrupted run.

**Divergence.** At every sync point the learner parameters (every floating leaf under a control
block's ``learner``) and the run's ``J``/``L`` of every experiment are checked; an experiment with
a NaN/inf anywhere (or a NaN/inf return in a learning episode) is marked in ``Results.diverged``
from then on. The lanes are independent under ``vmap``, so the others carry on unchanged; a
diverged experiment still runs (masked lanes would change nothing for the others) and callers
exclude its rows from the means.

**Precision.** The host-side results follow the compiled diagram's precision policy
(:mod:`hrljax.precision`): ``J``, ``L``, the trajectories and the recorded fits are numpy arrays
of the policy's real dtype, recorded indices of its index dtype; the lane-step count is a Python
int and the wall time a Python float. The policy's name is part of the checkpoint settings, so a
run never resumes from a checkpoint computed in another precision.
"""
from __future__ import annotations

import glob
import json
import math
import os
import re
import time
from typing import TYPE_CHECKING, Callable, NamedTuple, Optional, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from hrljax.blocks.base import restore_data, strip_data
from hrljax.blocks.placeholders import STATE
from hrljax.checkpoint import CheckpointError, _diff, load_checkpoint, read_manifest, remove_checkpoint, save_checkpoint
from hrljax.compile import CompiledDiagram
from hrljax.engine.advance import Recording
from hrljax.engine.devices import DeviceSpec
from hrljax.engine.lanes import experiment_ids_of
from hrljax.engine.plan import Plan, sync_points
from hrljax.engine.runner import Runner, ScheduleRunner
from hrljax.parameters import learned_params
from hrljax.precision import Precision

if TYPE_CHECKING:
    from hrljax.cluster_run import Share


class Results(NamedTuple):
    """``J``, ``L``: arrays ``[experiments, epochs + 1]`` (point 0 before any learning) of the run's
    real dtype.

    ``diverged``: bool ``[experiments]``, True for an experiment whose parameters or returns
    became NaN/inf. ``records``: ``None`` or a dict with ``trajectory_points`` (the evaluation
    points kept), ``trajectories`` ``[points, experiments recorded, episodes, samples, obs]``,
    ``trajectory_experiments`` (local indices) and, per recorded block, ``fits/<name>``
    ``[experiments, fits, d]`` (every fit of every learning run in order, NaN-padded).
    ``resumed_from``: the evaluation point the run resumed after (``None`` for a fresh run).
    ``precision``: the :class:`~hrljax.precision.Precision` the run was compiled with.
    ``lane_steps``: env steps of all experiments; ``steps``: ``[experiments]``, each one's.
    """

    J: np.ndarray
    L: np.ndarray
    wall_s: float
    compile_s: float
    lane_steps: int
    state: object
    diverged: Optional[np.ndarray] = None
    records: Optional[dict] = None
    resumed_from: Optional[int] = None
    precision: Optional[Precision] = None
    steps: Optional[np.ndarray] = None


class Stopped(Exception):
    """Raised by an ``on_epoch`` callback to stop a run after a checkpoint (tests, time limits)."""


# -------------------------------------------------------------------------------------- the driver

def run_protocol(compiled: CompiledDiagram, *, n_experiments: int, epochs: int, learn_episodes: int,
                 eval_episodes: int, seed: int = 0, first_experiment: int = 0,
                 experiment_ids: Optional[Sequence[int]] = None, runner: Optional[Runner] = None,
                 record: Optional[Recording] = None, trajectory_points: Sequence[int] = (), progress: bool = True,
                 checkpoint: Optional[str] = None, resume: bool = False, campaign: Optional[str] = None,
                 settings: Optional[dict] = None, description: Optional[str] = None,
                 on_epoch: Optional[Callable[[int], None]] = None, transform_state: Optional[Callable] = None,
                 sync_every: int = 5, devices: DeviceSpec = None, share: Optional["Share"] = None) -> Results:
    """Run the protocol on ``n_experiments`` experiments of ``compiled``; returns its evaluation curves.

    Experiment lane ``j`` draws from ``fold_in(PRNGKey(seed), experiment_ids[j])`` (default
    ``first_experiment + j``; lanes may repeat an index, e.g. a hyper-parameter grid reusing the
    same experiments).

    Args:
      runner: a :class:`~hrljax.Runner` of ``compiled`` for the same experiments (reused with its
        compiled programs; checked against ``n_experiments``, ``seed`` and the experiment
        indices); built here when ``None``.
      record: a :class:`~hrljax.Recording` for the runner built here (ignored with ``runner``,
        which carries its own); trajectories are kept for the evaluation points
        ``trajectory_points``, fitted parameters for every learning run.
      sync_every: epochs between sync points. Between two, every experiment runs the schedule at
        its own pace; at each, all have completed the same evaluation point, the progress bar
        shows it and the checkpoint (if any) is written.
      checkpoint: directory for a checkpoint at each sync point.
      resume: continue after the newest checkpoint in ``checkpoint`` if there is one (its
        campaign and settings must match, else :class:`~hrljax.checkpoint.CheckpointError`).
      campaign: the campaign name stored in (and checked against) the checkpoints (default: the
        env's name); ``settings``: more entries for the checkpoint settings (e.g. the agent's
        name); ``description``: the progress bar's label (default: the campaign).
      on_epoch: ``on_epoch(point)`` at each sync point ``point`` (after its checkpoint);
        raising :class:`Stopped` there stops the run (the checkpoint stays).
      transform_state: applied once to the freshly initialised state (fault injection in tests).
      devices: the devices the experiments are spread over, for the runner built here (ignored
        with ``runner``, which has its own): ``None`` or ``1`` one device, an int ``D`` the first
        ``D`` local devices, or a list (:mod:`hrljax.engine.devices`). The numbers are the same on
        any number of devices, bit for bit.
      share: this process's :class:`~hrljax.cluster_run.Share` of a run shared by several processes.
        ``n_experiments``, ``first_experiment``, ``experiment_ids`` and ``record`` then describe the
        whole run; the runner (given or built here) runs this process's lanes only. Process 0
        writes the whole run's checkpoints (every process passes the same ``checkpoint``), every
        process resumes its rows of them, and every process returns the whole run's results
        (``state`` ``None``).
    """
    t_start = time.perf_counter()
    if share is not None:
        n_experiments, first_experiment, experiment_ids, record = share.local(n_experiments, first_experiment,
                                                                              experiment_ids, record)
    runner = _runner_for(compiled, runner, n_experiments, seed, first_experiment, experiment_ids, record, devices)
    record = runner.record if (runner.record.trajectory_experiments or runner.record.fit_params) else None
    points = tuple(p for p in trajectory_points if 0 <= p <= epochs)
    plan = Plan(epochs, learn_episodes, eval_episodes, points)
    campaign = campaign or compiled.env.name
    settings = {**(settings or {}), **protocol_settings(plan, runner, record, sync_every)}
    if share is not None:
        settings = share.settings(settings)
    save, resume_from = (_save, _resume) if share is None else (share.save, share.resume)
    fresh = runner.init()
    if transform_state is not None:
        fresh = transform_state(fresh)
    tally = _empty_tally(runner, plan, record, fresh)
    state, resumed_from = fresh, None
    if checkpoint is not None and resume:
        state, tally, resumed_from = resume_from(checkpoint, campaign, settings, fresh, tally)
    sched = runner.schedule(plan)
    state = sched.placed(state)  # cut into the devices' blocks once; the whole tree is let go
    del fresh
    compile_before, wall_before = sched.compile_s, float(tally["wall_s"])
    done_point = -1 if resumed_from is None else resumed_from
    bar = _attach_bar(sched, epochs, progress, description or campaign, done_point)
    try:
        for point in sync_points(epochs, sync_every, done_point):
            state = _run_chunk(sched, state, tally, done_point, point)
            done_point = point
            if checkpoint is not None:
                tally["wall_s"] = np.asarray(wall_before + time.perf_counter() - t_start, float)
                save(checkpoint, campaign, settings, point, sched.stripped(state), tally)
            _show(bar, tally, point)
            if on_epoch is not None:
                on_epoch(point)
    finally:
        if bar is not None:
            bar.close()
        sched.on_progress = None
    state = jax.block_until_ready(sched.joined(state))
    wall = wall_before + time.perf_counter() - t_start
    res = Results(tally["J"], tally["L"], wall, sched.compile_s - compile_before, int(tally["lane_steps"].sum()),
                  state, tally["diverged"], _records(record, plan, tally, runner.compiled.precision), resumed_from,
                  runner.compiled.precision, tally["lane_steps"].copy())
    return res if share is None else share.results(res)


def _runner_for(compiled, runner, n_experiments, seed, first_experiment, experiment_ids, record,
                devices) -> Runner:
    """``runner``, checked against the run's settings (every runner passed in), or a new one."""
    ids = experiment_ids_of(n_experiments, first_experiment, experiment_ids)
    if runner is None:
        return Runner(compiled, n_experiments, seed, first_experiment, Recording() if record is None else record,
                      experiment_ids, devices=devices)
    if runner.compiled is not compiled:
        raise ValueError("the runner was built for another compiled diagram than the one given to run_protocol")
    built = (runner.n_experiments, runner.seed, runner.lane_experiments())
    if built != (n_experiments, seed, ids):
        raise ValueError(f"the runner was built for {runner.n_experiments} experiments {_describe(built[2])} with "
                         f"seed {runner.seed}, not {n_experiments} experiments {_describe(ids)} with seed {seed}")
    return runner


def _describe(ids: tuple) -> str:
    if ids == tuple(range(ids[0], ids[0] + len(ids))):
        return f"from {ids[0]}"
    return f"with experiment_ids {list(ids)}"


def protocol_settings(plan: Plan, runner: Runner, record: Optional[Recording], sync_every: int) -> dict:
    """The settings a checkpoint of this run records (and a resumed run must match)."""
    out = {"experiments": runner.n_experiments, "first_experiment": runner.first_experiment, "epochs": plan.epochs,
           "seed": runner.seed, "learn_episodes": plan.learn_episodes, "eval_episodes": plan.eval_episodes,
           "record": record_settings(record), "trajectory_points": list(plan.trajectory_points),
           "sync_every": sync_every, "precision": runner.compiled.precision.name}
    if runner.experiment_ids is not None:
        out["experiment_ids"] = list(runner.experiment_ids)
    return out


def record_settings(record: Optional[Recording]) -> Optional[dict]:
    """What a checkpoint records of ``record`` (``None``: nothing recorded)."""
    if record is None:
        return None
    out = {}
    for field in ("trajectory_experiments", "trajectory_episodes", "trajectory_every", "trajectory_max_steps",
                  "max_fits"):
        v = getattr(record, field)
        out[field] = list(v) if isinstance(v, (tuple, list)) else v
    out["fit_params"] = sorted(record.fit_params or {})
    return out


# -------------------------------------------------------------------------- host-side bookkeeping

def _empty_tally(runner: Runner, plan: Plan, record: Optional[Recording], fresh) -> dict:
    """What the driver keeps on the host (and checkpoints): curves, counters, recordings."""
    n, real = runner.n_experiments, np.dtype(runner.compiled.precision.real)
    records = {}
    if record is not None and record.trajectory_experiments and plan.trajectory_points:
        obs_dim = int(fresh.blocks[STATE].output.shape[-1])
        samples = math.ceil(record.trajectory_max_steps / record.trajectory_every) + 1
        records["trajectories"] = np.full((len(plan.trajectory_points), len(record.trajectory_experiments),
                                           record.trajectory_episodes, samples, obs_dim), np.nan, real)
    return {
        "J": np.zeros((n, plan.epochs + 1), real),
        "L": np.zeros((n, plan.epochs + 1), real),
        "lane_steps": np.zeros(n, int),  # host counters (per experiment): Python int / float, whatever the policy
        "wall_s": np.zeros((), float),
        "diverged": np.zeros(n, bool),
        "records": records,
        "fits": {},  # name -> [experiments, epochs, max_fits, d], created at the first sync point
    }


def _run_chunk(sched: ScheduleRunner, state, tally: dict, done_point: int, point: int):
    """Run every lane from after ``done_point`` through ``point``; fold the chunk into ``tally``."""
    plan = sched.plan
    carry = sched.start(state, Plan.start_segment(done_point))
    if not sched.compile_s:
        sched.compile(carry)
    carry = sched.run_to(carry, point)
    lanes, state = sched.lanes_of(carry), sched.state_of(carry)
    chunk = slice(done_point + 1, point + 1)
    J, L = tally["J"], tally["L"]
    Jc, Lc = sched.curves(carry)
    J[:, chunk], L[:, chunk] = Jc[:, chunk], Lc[:, chunk]
    tally["lane_steps"] = tally["lane_steps"] + np.asarray(lanes.steps).astype(int)
    tally["diverged"] |= np.asarray(lanes.learn_bad) | diverged_lanes(sched.stripped(state), sched.compiled.diagram,
                                                                     J[:, chunk], L[:, chunk])
    epochs = Plan.learning_epochs(done_point, point)
    for name, hist in lanes.fit_hist.items():
        if name not in tally["fits"]:
            tally["fits"][name] = np.full((sched.n_experiments,) + tuple(hist.shape[1:]), np.nan, J.dtype)
        tally["fits"][name][:, epochs] = np.asarray(hist)[:, epochs]
    if "trajectories" in tally["records"]:
        traj = sched.trajectories_of(carry)
        for k, p in enumerate(plan.trajectory_points):
            if done_point < p <= point:
                tally["records"]["trajectories"][k] = traj[k]
    return state


def diverged_lanes(state, diagram, *metrics) -> np.ndarray:
    """bool ``[experiments]``: a NaN/inf in the learned parameters of any block of ``diagram``
    (:func:`hrljax.learned_params`, selected by role) in the batched ``state``, or in ``metrics``."""
    n = state.t.shape[0]
    bad = np.zeros(n, bool)
    for name, block in diagram.all_blocks().items():
        if block.learned is None:
            continue
        for leaf in jax.tree_util.tree_leaves(learned_params(state, diagram, name)):
            if jnp.issubdtype(leaf.dtype, jnp.floating):
                bad |= ~np.asarray(jnp.all(jnp.isfinite(leaf.reshape(n, -1)), axis=1))
    for m in metrics:
        bad |= ~np.isfinite(np.asarray(m).reshape(n, -1)).all(axis=1)
    return bad


def _records(record: Optional[Recording], plan: Plan, tally: dict, precision: Precision) -> Optional[dict]:
    if record is None:
        return None
    index = np.dtype(precision.index)
    out = {"trajectory_points": np.asarray(plan.trajectory_points, index),
           "trajectory_experiments": np.asarray(record.trajectory_experiments, index)}
    if "trajectories" in tally["records"]:
        out["trajectories"] = tally["records"]["trajectories"]
    for name, f in tally["fits"].items():
        out[f"fits/{name}"] = compact_fits(f)
    return out


def compact_fits(f: np.ndarray) -> np.ndarray:
    """``[experiments, runs, max_fits, d]`` NaN-padded per run -> ``[experiments, fits, d]`` in fit order."""
    n, runs, m, d = f.shape
    flat = f.reshape(n, runs * m, d)
    valid = ~np.all(np.isnan(flat), axis=2)
    count = valid.sum(axis=1)
    out = np.full((n, max(int(count.max()) if n else 0, 0), d), np.nan, f.dtype)
    for i in range(n):
        rows = flat[i][valid[i]]
        out[i, :len(rows)] = rows
    return out


# ------------------------------------------------------------------------------------ progress bar

def _attach_bar(sched: ScheduleRunner, epochs: int, enabled: bool, desc: str, done_point: int):
    """A tqdm bar over the epochs, moved by the schedule as its slowest lane advances (or None)."""
    sched.on_progress = None
    if not enabled or epochs == 0:
        return None
    from tqdm import tqdm

    bar = tqdm(total=epochs, desc=desc, unit="epoch", leave=True, initial=max(done_point, 0))

    def on_progress(min_segment):
        epochs_done = max(Plan.completed_point(min_segment), 0)
        if epochs_done > bar.n:
            bar.update(epochs_done - bar.n)

    sched.on_progress = on_progress
    return bar


def _show(bar, tally: dict, point: int) -> None:
    """The bar at sync point ``point``, with the mean J and L over the experiments that did not diverge."""
    if bar is None:
        return
    ok = ~tally["diverged"]
    J, L = tally["J"], tally["L"]
    bar.set_postfix(J=f"{J[ok, point].mean():.1f}" if ok.any() else "nan",
                    L=f"{L[ok, point].mean():.0f}" if ok.any() else "nan")
    bar.update(point - bar.n)


# ------------------------------------------------------------------------------------- checkpoints

def _checkpoint_prefix(directory: str, point: int) -> str:
    return os.path.join(directory, f"epoch-{point:04d}")


def latest_checkpoint(directory: str) -> Optional[str]:
    """The prefix of the newest committed checkpoint (manifest present) in ``directory``, or None."""
    best = None
    for path in glob.glob(os.path.join(directory, "epoch-*.json")):
        m = re.fullmatch(r"epoch-(\d+)\.json", os.path.basename(path))
        if m and (best is None or int(m.group(1)) > best[0]):
            best = (int(m.group(1)), path[:-5])
    return None if best is None else best[1]


def _save(directory: str, campaign: str, settings: dict, point: int, state, tally: dict) -> None:
    """Write the checkpoint of sync point ``point`` (``state`` without its dataset buffers) and
    remove the older ones."""
    os.makedirs(directory, exist_ok=True)
    prefix = _checkpoint_prefix(directory, point)
    save_checkpoint(prefix, {"state": state, "progress": tally}, campaign, settings, point,
                    extra={"fits": {k: list(v.shape) for k, v in tally["fits"].items()}})
    for old in glob.glob(os.path.join(directory, "epoch-*.json")):
        if old[:-5] != prefix:
            remove_checkpoint(old[:-5])


def _resume(directory: str, campaign: str, settings: dict, fresh, tally: dict):
    """``(state, tally, point)`` from the newest checkpoint in ``directory``, or the fresh ones and None."""
    prefix = latest_checkpoint(directory)
    if prefix is None:
        return fresh, tally, None
    loaded, point = read_checkpoint(prefix, campaign, settings, strip_data(fresh), tally)
    state = restore_data(jax.tree_util.tree_map(jnp.asarray, loaded["state"]), fresh)
    return state, jax.tree_util.tree_map(np.array, loaded["progress"]), point


def read_checkpoint(prefix: str, campaign: str, settings: dict, stripped, tally: dict) -> tuple:
    """``({"state": ..., "progress": ...}, point)``: the checkpoint ``prefix``, checked against
    ``campaign``, ``settings`` and the templates ``stripped`` (a state without its dataset
    buffers) and ``tally`` (the host-side progress before any sync point)."""
    # validate campaign/settings before looking at the arrays: the messages are clearer
    load_checkpoint_manifest(prefix, campaign, settings)
    manifest = read_manifest(prefix)
    shapes = (manifest.get("extra") or {}).get("fits", {})  # created lazily: their shapes are in the manifest
    template = {"state": stripped, "progress": {**tally, "fits": {
        k: np.zeros(tuple(s), tally["J"].dtype) for k, s in shapes.items()}}}
    return load_checkpoint(prefix, template, campaign, settings).tree, int(manifest["epoch"])


def load_checkpoint_manifest(prefix: str, campaign: str, settings: dict) -> dict:
    """Check the manifest of ``prefix`` against ``campaign`` and ``settings`` (no arrays read)."""
    manifest = read_manifest(prefix)
    if manifest.get("campaign") != campaign:
        raise CheckpointError(f"checkpoint {prefix}.json belongs to campaign {manifest.get('campaign')!r}, not "
                              f"{campaign!r}; point --out elsewhere or run without --resume")
    check_precision(prefix, manifest, settings)
    expected = json.loads(json.dumps(settings))
    if manifest.get("settings") != expected:
        raise CheckpointError(f"checkpoint {prefix}.json was made with other settings "
                              f"({_diff(expected, manifest.get('settings', {}))}); resume with the same "
                              "settings or run without --resume")
    return manifest


def check_precision(prefix: str, manifest: dict, settings: dict) -> None:
    """Refuse a checkpoint computed in another precision than ``settings["precision"]``."""
    want = settings.get("precision")
    found = (manifest.get("settings") or {}).get("precision")
    if want is not None and found != want:
        made = "without a precision policy (an older version)" if found is None else f"in precision {found!r}"
        raise CheckpointError(f"checkpoint {prefix}.json was computed {made}, but this run asks for precision "
                              f"{want!r}; resume with the precision it was made with or run without --resume")
