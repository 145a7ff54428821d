"""A command line whose reader closes the pipe (``script ... | head``) ends quietly: status 141, as
for a program killed by SIGPIPE, and no traceback (hrljax.experiments.arguments.run_command)."""
import os
import subprocess
import sys

import pytest

from hrljax.experiments.arguments import BROKEN_PIPE_STATUS, run_command

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SCRIPTS = ("ship_steering.py", "reproduce_thesis.py", "pendulum.py", "gradient_check.py",
           "gradient_vs_policy_search.py")


def test_run_command_returns_main_status():
    assert run_command(lambda argv: 3, ["x"]) == 3


@pytest.mark.parametrize("output", ["'x' * 100000", "'a short line'"], ids=["at-the-write", "at-the-flush"])
def test_a_closed_stdout_ends_the_command_without_a_traceback(output):
    main = f"lambda argv: print({output}) or 0"
    code = f"import sys; from hrljax.experiments.arguments import run_command; sys.exit(run_command({main}))"
    read, write = os.pipe()
    os.close(read)  # the reader is gone before the first line
    try:
        r = subprocess.run([sys.executable, "-c", code], stdout=write, stderr=subprocess.PIPE, text=True, cwd=ROOT)
    finally:
        os.close(write)
    assert r.returncode == BROKEN_PIPE_STATUS
    assert "Traceback" not in r.stderr and "BrokenPipeError" not in r.stderr, r.stderr


@pytest.mark.parametrize("script", SCRIPTS)
def test_every_command_line_runs_through_run_command(script):
    source = open(os.path.join(ROOT, "scripts", script)).read()
    assert "sys.exit(run_command(main, sys.argv[1:]))" in source
