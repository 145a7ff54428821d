"""The gradient scripts' bad arguments: exit status 2, one line on stderr, nothing written."""
import os
import subprocess
import sys

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _run(script, *args):
    return subprocess.run([sys.executable, os.path.join(ROOT, "scripts", script), *args], capture_output=True,
                          text=True, timeout=120)


@pytest.mark.parametrize("script,args", [
    ("gradient_check.py", ["--cycles", "0"]),
    ("gradient_check.py", ["--json", "/no/such/dir/x.json"]),
    ("gradient_check.py", ["--episodes", "two"]),
    ("gradient_vs_policy_search.py", ["--out", ROOT]),  # exists
    ("gradient_vs_policy_search.py", ["--out", "/tmp/never-written-hrljax", "--epochs", "0"]),
    ("gradient_vs_policy_search.py", ["--out", "/tmp/never-written-hrljax", "--learning-rate", "-1"]),
])
def test_bad_arguments_exit_2_with_one_line(script, args):
    r = _run(script, *args)
    assert r.returncode == 2, r.stderr
    assert len(r.stderr.strip().splitlines()) == 1 and "error" in r.stderr
    assert not os.path.exists("/tmp/never-written-hrljax")
