"""Every notebook in notebooks/ is stored with its outputs and runs top to bottom without error.

The run uses ``HRLJAX_NOTEBOOK_FAST=1`` (each notebook's first cell shrinks its experiments), a
fresh kernel whose working directory is a temporary directory, and this checkout first on the
kernel's ``PYTHONPATH`` (so the checkout's hrljax is the one imported, however hrljax is
installed); ``scripts/run_notebooks.py`` regenerates the stored outputs at full settings.
"""
import glob
import os
import subprocess
import sys

import nbformat
import pytest
from nbclient import NotebookClient

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
NOTEBOOKS = sorted(glob.glob(os.path.join(ROOT, "notebooks", "*.ipynb")))
SCRIPT = os.path.join(ROOT, "scripts", "run_notebooks.py")


def kernel_env() -> dict:
    env = dict(os.environ)
    env["HRLJAX_NOTEBOOK_FAST"] = "1"
    env["MPLBACKEND"] = "module://matplotlib_inline.backend_inline"
    env["PYTHONPATH"] = os.pathsep.join([ROOT] + ([env["PYTHONPATH"]] if env.get("PYTHONPATH") else []))
    return env


def outputs(nb) -> list:
    return [o for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", [])]


def images(nb) -> list:
    return [o for o in outputs(nb) if o.get("output_type") in ("display_data", "execute_result")
            and "image/png" in o.get("data", {})]


def errors(nb) -> list:
    return [o for o in outputs(nb) if o.get("output_type") == "error"]


def test_there_are_notebooks():
    assert NOTEBOOKS


@pytest.mark.parametrize("path", NOTEBOOKS, ids=os.path.basename)
def test_stored_notebook_has_its_outputs(path):
    """Committed executed, in one kernel from top to bottom (execution counts 1, 2, ...), with figures."""
    nb = nbformat.read(path, as_version=4)
    counts = [c.get("execution_count") for c in nb.cells if c.cell_type == "code"]
    assert counts == list(range(1, len(counts) + 1)), f"{path}: run scripts/run_notebooks.py {path} (counts {counts})"
    assert images(nb), f"{path} is stored without a figure"
    assert not errors(nb)


@pytest.mark.parametrize("path", NOTEBOOKS, ids=os.path.basename)
def test_notebook_runs(path, tmp_path):
    nb = nbformat.read(path, as_version=4)
    NotebookClient(nb, timeout=300, kernel_name="python3", resources={"metadata": {"path": str(tmp_path)}}
                   ).execute(env=kernel_env())
    assert not errors(nb)
    assert images(nb)  # the figures are drawn in the fast run too
    assert os.listdir(tmp_path) == []  # nothing written to the working directory


def test_fast_flag_and_checkout_reach_the_kernel(tmp_path):
    """The kernel sees HRLJAX_NOTEBOOK_FAST=1 and imports this checkout's hrljax, whatever its cwd."""
    nb = nbformat.v4.new_notebook(cells=[nbformat.v4.new_code_cell(
        "import os, hrljax; print(os.environ.get('HRLJAX_NOTEBOOK_FAST'), os.path.dirname(os.path.dirname(hrljax.__file__)))")])
    NotebookClient(nb, timeout=60, kernel_name="python3", resources={"metadata": {"path": str(tmp_path)}}
                   ).execute(env=kernel_env())
    fast, where = nb.cells[0].outputs[0]["text"].split()
    assert fast == "1" and os.path.samefile(where, ROOT)


@pytest.mark.parametrize("args, message", [(["no/such.ipynb"], "no such file"), (["README.md"], "not a notebook"),
                                           (["--timeout", "0"], "--timeout must be >= 1")])
def test_run_notebooks_rejects_bad_arguments(args, message):
    out = subprocess.run([sys.executable, SCRIPT, *args], capture_output=True, text=True, cwd=ROOT)
    assert out.returncode == 2
    assert out.stdout == "" and out.stderr.count("\n") == 1 and message in out.stderr, out.stderr
