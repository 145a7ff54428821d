"""scripts/bench.py's argument errors: exit status 2, one line naming the argument, nothing written."""
import json
import os
import subprocess
import sys

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
BENCH = os.path.join(ROOT, "scripts", "bench.py")


@pytest.mark.parametrize("args, words", [
    (["--cases", "graph-learn,nope"], "unknown case(s) nope"),
    (["--cases", "host-loop-2dev", "--devices", "1"], "host-loop-2dev need 2 devices"),
    (["--cases", "host-loop", "--scaling", "10,x"], "--scaling"),
    (["--rounds", "0"], "must be positive"),
])
def test_bad_arguments_exit_2_with_one_line(tmp_path, args, words):
    out = tmp_path / "bench.json"
    proc = subprocess.run([sys.executable, BENCH, *args, "--json", str(out)], capture_output=True, text=True,
                          cwd=tmp_path, timeout=120)
    assert proc.returncode == 2, proc.stderr
    lines = [l for l in proc.stderr.splitlines() if l.strip() and "Warn" not in l]
    assert len(lines) == 1 and words in lines[0], proc.stderr
    assert not out.exists()


def test_host_loop_cases_write_their_ratio(tmp_path):
    out = tmp_path / "bench.json"
    proc = subprocess.run([sys.executable, BENCH, "--cases", "host-loop,host-loop-2dev", "--rounds", "1",
                           "--min-time", "0.01", "--devices", "2", "--json", str(out)],
                          capture_output=True, text=True, cwd=tmp_path, timeout=300)
    assert proc.returncode == 0, proc.stderr
    data = json.loads(out.read_text())
    one, two = data["cases"]["host-loop"], data["cases"]["host-loop-2dev"]
    assert (one["devices"], two["devices"]) == (1, 2)
    assert one["lane_steps"] == two["lane_steps"] == 100 * 200_000  # every lane ran every iteration
    assert data["ratios"]["host-loop-2dev / host-loop"] > 0
