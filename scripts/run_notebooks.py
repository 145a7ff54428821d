#!/usr/bin/env python
"""Execute notebooks in place and store their outputs; see ``--help``.

Each notebook runs top to bottom in a fresh kernel whose working directory is a new temporary
directory (a notebook must not depend on it), with this checkout first on ``PYTHONPATH`` (the
outputs are the checkout's, whatever hrljax is installed), matplotlib's inline backend, and
``HRLJAX_NOTEBOOK_FAST`` removed (full settings) or set to ``1`` (``--fast``). The executed
notebook is written back without per-cell timing metadata, so a re-run changes only what the
computation changed. Prints each notebook's wall time. Bad arguments exit with status 2 and one
line on stderr (nothing is run); a notebook that raises leaves its file unchanged, and the
script exits with status 1 after the others have run.
"""
from __future__ import annotations

import glob
import os
import sys
import tempfile
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)
from hrljax.experiments.arguments import OneLineParser  # noqa: E402  (one-line errors, status 2)
FAST_ENV = "HRLJAX_NOTEBOOK_FAST"
INLINE = "module://matplotlib_inline.backend_inline"


def kernel_env(fast: bool, base=None) -> dict:
    """The kernel's environment: ``base`` (default ``os.environ``) with this checkout first on
    ``PYTHONPATH``, the inline backend, and ``HRLJAX_NOTEBOOK_FAST=1`` only when ``fast``."""
    env = dict(os.environ if base is None else base)
    env.pop(FAST_ENV, None)
    if fast:
        env[FAST_ENV] = "1"
    env["PYTHONPATH"] = os.pathsep.join([ROOT] + ([env["PYTHONPATH"]] if env.get("PYTHONPATH") else []))
    env["MPLBACKEND"] = INLINE
    return env


def strip_volatile(nb) -> None:
    """Drop what changes at every run without the computation changing: per-cell execution timing
    and the notebook-level ``widgets`` state."""
    nb.metadata.pop("widgets", None)
    for cell in nb.cells:
        cell.metadata.pop("execution", None)
        cell.metadata.pop("ExecuteTime", None)


def execute(nb, fast: bool, timeout: int = 900):
    """Run notebook ``nb`` (an ``nbformat`` node, changed in place) top to bottom in a fresh kernel."""
    from nbclient import NotebookClient

    with tempfile.TemporaryDirectory(prefix="hrljax-notebook-") as cwd:
        client = NotebookClient(nb, timeout=timeout, kernel_name="python3", record_timing=False,
                                resources={"metadata": {"path": cwd}})
        client.execute(env=kernel_env(fast))
    strip_volatile(nb)
    return nb


def _check(path: str) -> str | None:
    """Why ``path`` cannot be run (one line), or None."""
    if not path.endswith(".ipynb"):
        return f"{path}: not a notebook (.ipynb)"
    if not os.path.isfile(path):
        return f"{path}: no such file"
    import nbformat

    try:
        nbformat.read(path, as_version=4)
    except Exception as err:  # a notebook file that nbformat cannot read, whatever the reason
        return f"{path}: not a readable notebook ({type(err).__name__})"
    return None


def _error_line(err: Exception) -> str:
    """One line for a failed run: the cell's exception (nbclient's ``CellExecutionError``) or ``err``."""
    name, value = getattr(err, "ename", None) or type(err).__name__, getattr(err, "evalue", None)
    text = str(err) if value is None else value
    return f"{name}: {text.strip().splitlines()[0] if text.strip() else ''}"


def main(argv=None) -> int:
    parser = OneLineParser(description="Execute notebooks in place (fresh kernel each, full settings) "
                                                 "and store their outputs; prints each one's wall time.")
    parser.add_argument("paths", nargs="*", help="notebooks to run (default: every notebooks/*.ipynb)")
    parser.add_argument("--fast", action="store_true", help=f"set {FAST_ENV}=1 (the tests' small settings)")
    parser.add_argument("--timeout", type=int, default=900, help="seconds a cell may take (default 900)")
    args = parser.parse_args(argv)
    paths = args.paths or sorted(glob.glob(os.path.join(ROOT, "notebooks", "*.ipynb")))
    if not paths:
        print("run_notebooks: no notebooks found", file=sys.stderr)
        return 2
    if args.timeout < 1:
        print(f"run_notebooks: --timeout must be >= 1, got {args.timeout}", file=sys.stderr)
        return 2
    for path in paths:
        problem = _check(path)
        if problem is not None:
            print(f"run_notebooks: {problem}", file=sys.stderr)
            return 2
    import nbformat

    failed = 0
    for path in paths:
        nb = nbformat.read(path, as_version=4)
        t0 = time.perf_counter()
        try:
            execute(nb, args.fast, args.timeout)
        except Exception as err:  # a failing cell (or kernel): report it, keep the stored file
            failed += 1
            print(f"{path}: FAILED after {time.perf_counter() - t0:.1f} s: {_error_line(err)}", flush=True)
            continue
        nbformat.write(nb, path)
        print(f"{path}: {time.perf_counter() - t0:.1f} s", flush=True)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
