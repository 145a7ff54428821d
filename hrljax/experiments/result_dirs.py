"""A command line's result directory: staged next to its target, then moved in place whole.

A run's directory (``metrics.npz``, ``summary.json``, figures) is written into a temporary
directory beside the target and renamed into place only when complete, so a failed or interrupted
run never leaves a half-written directory; it gets the umask's permissions like any directory.
"""
from __future__ import annotations

import contextlib
import os
import shutil
import tempfile

import numpy as np

from hrljax import _xla_flags
from hrljax.checkpoint import current_umask, write_npz
from hrljax.compile_cache import cache_dir
from hrljax.experiments.arguments import usage_error


def writable_parent(out: str, prog: str) -> bool:
    """Make sure ``out`` exists and is writable (else exit 2, one line); returns whether it was created."""
    created = False
    try:
        if not os.path.isdir(out):
            if os.path.exists(out):
                raise OSError(f"{out!r} exists and is not a directory")
            os.makedirs(out)
            created = True
        probe = tempfile.mkdtemp(prefix=".probe-", dir=out)
        os.rmdir(probe)
    except OSError as err:
        usage_error(prog, f"--out {out!r} cannot be written: {err.strerror if err.strerror else err}")
    return created


@contextlib.contextmanager
def staging(target: str):
    """A new temporary directory beside ``target`` (the umask's permissions; mkdtemp's are 0700),
    removed again if the block raises."""
    tmp = tempfile.mkdtemp(prefix=".tmp-", dir=os.path.dirname(os.path.abspath(target)))
    os.chmod(tmp, 0o777 & ~current_umask())
    try:
        yield tmp
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def commit_results(tmp: str, target: str) -> None:
    """Move the staged directory ``tmp`` to ``target`` (replacing an older one)."""
    parent = os.path.dirname(os.path.abspath(target))
    if os.path.exists(target):
        old = tempfile.mkdtemp(prefix=".old-", dir=parent)
        os.replace(target, os.path.join(old, "x"))
        os.replace(tmp, target)
        shutil.rmtree(old, ignore_errors=True)
    else:
        os.replace(tmp, target)


def finite_experiments(res) -> np.ndarray:
    """bool ``[experiments]``: finite J and L and not marked diverged (NaN/inf parameters)."""
    finite = np.all(np.isfinite(res.J), axis=1) & np.all(np.isfinite(res.L), axis=1)
    if getattr(res, "diverged", None) is not None:
        finite &= ~np.asarray(res.diverged, bool)
    return finite


def write_metrics(directory: str, res, real) -> None:
    """``metrics.npz``: ``J`` and ``L`` ``[experiments, epochs + 1]`` in the run's real dtype."""
    real = np.dtype(real)
    write_npz(os.path.join(directory, "metrics.npz"), {"J": res.J.astype(real), "L": res.L.astype(real)})


def versions() -> dict:
    """The ``jax`` and ``jaxlib`` versions (bit-for-bit claims hold per XLA version)."""
    import jax
    import jaxlib

    return {"jax": jax.__version__, "jaxlib": jaxlib.__version__}


def run_summary(res, precision, first_experiment: int, finite, lane_steps=None) -> dict:
    """The ``summary.json`` entries every run has: precision and versions, wall / compile seconds,
    lane steps and their rate (``lane_steps``: the program's, when several runs share it), the
    compile cache, the mean curves over the ``finite`` experiments and the diverged ones' indices."""
    steps = res.lane_steps if lane_steps is None else lane_steps
    return {
        "precision": precision.name, **versions(),
        "wall_s": round(res.wall_s, 3), "compile_s": round(res.compile_s, 3), "lane_steps": int(res.lane_steps),
        "lane_steps_per_s": round(steps / max(res.wall_s - res.compile_s, 1e-9), 1),
        "xla_hoisted_loops": _xla_flags.HOISTED_LOOPS, "compile_cache": cache_dir(),
        "J_mean": [float(x) for x in res.J[finite].mean(axis=0)] if finite.any() else [],
        "L_mean": [float(x) for x in res.L[finite].mean(axis=0)] if finite.any() else [],
        "diverged": [int(i) + first_experiment for i in np.flatnonzero(~finite)],
    }
