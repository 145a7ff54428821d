"""scripts/pendulum.py with the hierarchical agent (hrljax.experiments.pendulum): a hybrid selector
on gymnax's Pendulum-v1 that learns within a few epochs; its outputs; bad arguments refused in
one line with status 2 before anything is written."""
import json
import os
import subprocess
import sys

import numpy as np
import pytest

pytest.importorskip("gymnax")

from hrljax.experiments.pendulum_cli import main  # noqa: E402

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
SMALL = ["--experiments", "8", "--epochs", "3", "--learn-episodes", "20", "--eval-episodes", "4", "--seed", "1",
         "--precision", "float32", "--no-progress", "--no-compile-cache"]


def test_hierarchical_agent_learns_and_writes_its_results(tmp_path, capsys):
    assert main(["--agent", "hierarchical", *SMALL, "--out", str(tmp_path)]) == 0
    target = tmp_path / "pendulum-hierarchical"
    assert sorted(p.name for p in target.iterdir()) == ["J.png", "metrics.npz", "summary.json"]
    assert (tmp_path / "pendulum-J.png").stat().st_size > 1000
    with np.load(target / "metrics.npz") as m:
        J, L = m["J"], m["L"]
    assert J.shape == L.shape == (8, 4) and J.dtype == np.float32
    np.testing.assert_array_equal(L, 200.0)  # never absorbing: every episode runs to gymnax's time limit
    assert J[:, -1].mean() > J[:, 0].mean() + 50.0  # -505 -> -412 with these seeds
    s = json.loads((target / "summary.json").read_text())
    assert s["agent"] == "hierarchical" and s["env"] == "gymnax/Pendulum-v1" and s["horizon"] == 200
    assert s["experiments"] == 8 and s["epochs"] == 3 and s["diverged"] == []
    np.testing.assert_allclose(s["J_mean"], J.mean(axis=0), rtol=1e-6)
    assert s["learned_mean"]["swing"]["mu"][0] > 0.0  # the swing-up controller learned to pump energy in
    assert len(s["learned_mean"]["balance"]["mu"]) == 2
    assert "pendulum-hierarchical" in capsys.readouterr().out


@pytest.mark.parametrize("args, message", [
    (["--agent", "pid"], "unknown --agent 'pid'; choose one of hierarchical, flat"),
    (["--experiments", "0"], "--experiments must be >= 1, got 0"),
    (["--epochs", "-1"], "--epochs must be >= 0, got -1"),
    (["--learn-episodes", "0"], "--learn-episodes must be >= 1, got 0"),
    (["--precision", "float16"], "unknown --precision 'float16'"),
])
def test_bad_arguments_exit_2_with_one_line(tmp_path, capsys, args, message):
    out = tmp_path / "out"
    with pytest.raises(SystemExit) as exit_:
        main([*args, "--out", str(out)])
    assert exit_.value.code == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and message in err and err.startswith("pendulum.py: error: ")
    assert not out.exists()


def test_the_script_runs_main(tmp_path):
    r = subprocess.run([sys.executable, os.path.join(ROOT, "scripts", "pendulum.py"), "--agent", "pid"],
                       cwd=ROOT, capture_output=True, text=True)
    assert r.returncode == 2 and r.stderr == "pendulum.py: error: unknown --agent 'pid'; choose one of hierarchical, flat\n"
