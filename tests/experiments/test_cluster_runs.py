"""The command lines on several processes (--coordinator / --num-processes / --process-id): a pair
of processes on 127.0.0.1 writes what one process writes, bit for bit; a reproduce_thesis.py pair
killed after a checkpoint resumes to the uninterrupted run's files; bad combinations exit 2."""
import json
import os
import signal
import socket
import subprocess
import sys
import time

import jax
import pytest

from hrljax.experiments import cli, reproduce

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
# the flat PGPE compiles fastest; 5 experiments: process 0 runs 3, process 1 runs 2 (and the recorded #4)
SHIP = ["--algorithm", "pgpe", "--experiments", "5", "--epochs", "2", "--learn-episodes", "20", "--eval-episodes", "3",
        "--no-progress", "--precision", "float32", "--devices", "1"]
REPRO = ["--campaigns", "pgpe-small", "--experiments", "5", "--epochs", "4", "--sync-every", "1",
         "--learn-episodes", "20", "--eval-episodes", "3", "--no-progress", "--precision", "float32", "--devices", "1"]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def env(tmp_path_factory):
    """The subprocesses' environment: this worktree first, one compilation cache for all of them."""
    e = dict(os.environ, PYTHONPATH=os.pathsep.join([ROOT, os.environ.get("PYTHONPATH", "")]).rstrip(os.pathsep))
    e["HRLJAX_COMPILE_CACHE"] = str(tmp_path_factory.mktemp("jax-cache"))
    return e


def start_pair(script, outs, args, env):
    """Processes 0 and 1 of one run, process k writing (if at all) into ``outs[k]``."""
    port = free_port()
    return [subprocess.Popen([sys.executable, os.path.join(ROOT, "scripts", script), "--out", str(outs[k]),
                              "--coordinator", f"127.0.0.1:{port}", "--num-processes", "2", "--process-id", str(k),
                              "--coordinator-timeout", "120", *args],
                             env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True) for k in (0, 1)]


def finish(procs):
    outputs = [p.communicate(timeout=600) for p in procs]
    for p, (out, err) in zip(procs, outputs):
        assert p.returncode == 0, err[-3000:]
    return [out for out, _ in outputs]


def test_two_processes_write_what_one_writes(tmp_path, env):
    one, two, elsewhere = tmp_path / "one", tmp_path / "two", tmp_path / "process-1"
    pair = start_pair("ship_steering.py", [two, elsewhere], SHIP, env)
    assert cli.main(["--out", str(one), *SHIP]) == 0  # meanwhile, the same run in this process
    outs = finish(pair)
    assert "process 1 of 2: ran experiments 3..4 on 1 device(s); process 0 writes the results" in outs[1]
    assert not elsewhere.exists()  # the other processes write nothing
    a, b = one / "pgpe-small", two / "pgpe-small"
    assert (a / "metrics.npz").read_bytes() == (b / "metrics.npz").read_bytes()
    assert sorted(p.name for p in b.iterdir()) == sorted(p.name for p in a.iterdir())
    sa, sb = json.loads((a / "summary.json").read_text()), json.loads((b / "summary.json").read_text())
    assert sb.pop("processes") == 2 and sb.pop("devices") == 2 and sa.pop("devices") == 1  # one per process
    for timing in ("wall_s", "compile_s", "lane_steps_per_s", "compile_cache"):
        sa.pop(timing), sb.pop(timing)
    assert sa == sb


def test_a_killed_pair_resumes_to_the_uninterrupted_run(tmp_path, env, capsys):
    """SIGKILL both processes once process 0 has written the checkpoint of epoch 1, resume with a new
    pair, compare with one uninterrupted process."""
    killed, elsewhere = tmp_path / "killed", tmp_path / "process-1"
    pair = start_pair("reproduce_thesis.py", [killed, elsewhere], REPRO, env)
    marker = killed / ".checkpoints" / "pgpe-small" / "epoch-0001.json"
    deadline = time.time() + 300
    while not marker.exists() and all(p.poll() is None for p in pair) and time.time() < deadline:
        time.sleep(0.01)
    for p in pair:
        p.send_signal(signal.SIGKILL)
    for p in pair:
        p.communicate()
    assert [p.returncode for p in pair] == [-signal.SIGKILL] * 2, "the run ended before it could be killed"
    assert not (killed / "pgpe-small").exists()
    manifest = json.loads(marker.read_text())
    assert manifest["settings"]["experiments"] == 5 and manifest["settings"]["record"]["trajectory_experiments"] == [4]

    resumed = finish(start_pair("reproduce_thesis.py", [killed, elsewhere], [*REPRO, "--resume"], env))
    assert "pgpe-small: J" in resumed[0] and "resumed after point 1" in resumed[0]
    assert not elsewhere.exists()
    clean = tmp_path / "clean"
    assert reproduce.main(["--out", str(clean), *REPRO]) == 0
    capsys.readouterr()
    for name in ("metrics.npz", "records.npz"):
        assert (killed / "pgpe-small" / name).read_bytes() == (clean / "pgpe-small" / name).read_bytes(), name
    assert not (killed / ".checkpoints" / "pgpe-small").exists()


@pytest.mark.parametrize("main", [cli.main, reproduce.main], ids=["ship_steering", "reproduce_thesis"])
@pytest.mark.parametrize("args, words", [
    (["--process-id", "2", "--num-processes", "2"], "--process-id 2 is not one of the 2 processes (0 .. 1)"),
    (["--process-id", "-1", "--num-processes", "2"], "--process-id must be >= 0, got -1"),
    (["--process-id", "0", "--num-processes", "0"], "--num-processes must be >= 1, got 0"),
    (["--process-id", "0", "--num-processes", "6"], "--num-processes 6 is more than the 5 experiments"),
    (["--process-id", "0", "--num-processes", "2", "--coordinator-timeout", "0"], "--coordinator-timeout must be"),
    (["--coordinator-only"], "--coordinator without --num-processes and --process-id"),
    (["--process-id", "1", "--no-coordinator"], "--process-id without --coordinator and --num-processes"),
    (["--process-id", "0", "--num-processes", "2", "--coordinator", "nohost"],
     "--coordinator 'nohost' is not HOST:PORT"),
])
def test_bad_combinations_exit_2_with_one_line_and_write_nothing(tmp_path, capsys, main, args, words):
    address = ["--coordinator", f"127.0.0.1:{free_port()}"]
    if "--coordinator-only" in args:
        args = address
    elif "--no-coordinator" in args:
        args = [a for a in args if a != "--no-coordinator"]
    elif "--coordinator" not in args:
        args = [*args, *address]
    base = SHIP if main is cli.main else REPRO
    with pytest.raises(SystemExit) as e:
        main([*base, "--out", str(tmp_path / "never"), *args])
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert words in err and len(err.strip().splitlines()) == 1 and "Traceback" not in err
    assert not (tmp_path / "never").exists()


@pytest.mark.parametrize("main", [cli.main, reproduce.main], ids=["ship_steering", "reproduce_thesis"])
@pytest.mark.parametrize("process_id, words", [
    (1, "process 1: the coordinator 127.0.0.1:{port} did not answer within 0.5 s"),
    (0, "processes 1 of 2 did not reach the coordinator 127.0.0.1:{port} within 0.5 s"),
])
def test_a_coordinator_or_process_that_does_not_come_exits_2_in_words(tmp_path, capsys, main, process_id, words):
    """Before JAX's distributed runtime starts (it would abort the process): safe in this process."""
    port = free_port()
    base = SHIP if main is cli.main else REPRO
    with pytest.raises(SystemExit) as e:
        main([*base, "--out", str(tmp_path / "never"), "--coordinator", f"127.0.0.1:{port}", "--num-processes", "2",
              "--process-id", str(process_id), "--coordinator-timeout", "0.5"])
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert words.format(port=port) in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "never").exists()
    assert jax.process_count() == 1  # JAX's distributed runtime was never started


@pytest.mark.parametrize("args, words", [(["--report-only"], "--report-only runs no campaign"),
                                         (["--side-by-side", "2"], "--side-by-side 2 with --coordinator")])
def test_what_a_shared_reproduction_cannot_do(tmp_path, capsys, args, words):
    with pytest.raises(SystemExit) as e:
        reproduce.main(["--out", str(tmp_path / "never"), *args, "--coordinator", "h:1", "--num-processes", "2",
                        "--process-id", "0"])
    assert e.value.code == 2 and words in capsys.readouterr().err
    assert not (tmp_path / "never").exists()
