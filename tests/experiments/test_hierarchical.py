"""The thesis's H-PGPE agent end to end: lane equivalence, learning, the CLI's outputs and errors."""
import json
import os
import subprocess
import sys

import jax
import jaxlib
import numpy as np
import pytest

from hrljax import Runner, _xla_flags, compile_diagram
from hrljax.experiments import experiment
from hrljax.experiments.presets import DEFAULT_PRECISION
from hrljax.precision import get_precision
from tests.probes import assert_loops_as_configured

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


@pytest.fixture(scope="module")
def hpgpe():
    exp = experiment("h-pgpe", "small")
    return exp, compile_diagram(exp.diagram, exp.env)


def schedule(runner, epochs=2, learn=30, evaluate=5):
    state = runner.init()
    Js, Ls = [], []
    state, m = runner.evaluate(state, evaluate)
    Js.append(np.asarray(m.J)), Ls.append(np.asarray(m.L))
    for _ in range(epochs):
        state, _ = runner.learn(state, learn)
        state, m = runner.evaluate(state, evaluate)
        Js.append(np.asarray(m.J)), Ls.append(np.asarray(m.L))
    return state, np.stack(Js, 1), np.stack(Ls, 1)


SCHEDULE = dict(epochs=2, learn=200, evaluate=20)


@pytest.fixture(scope="module")
def runners(hpgpe):
    """One compiled runner per batch size; seed and first experiment are not compiled in."""
    _, compiled = hpgpe
    return {4: Runner(compiled, 4), 1: Runner(compiled, 1)}


def configured(runner, seed, first_experiment=0):
    runner.seed, runner.first_experiment = seed, first_experiment
    return runner


@pytest.fixture(scope="module")
def four_lanes(runners):
    return schedule(configured(runners[4], 0), **SCHEDULE)


def test_experiment_k_of_a_batch_equals_the_same_experiment_in_a_shifted_batch(runners, four_lanes):
    """The randomness of experiment i comes only from fold_in(PRNGKey(seed), i): bit-identical results."""
    state4, J4, L4 = four_lanes
    state_b, J_b, L_b = schedule(configured(runners[4], 0, first_experiment=2), **SCHEDULE)
    np.testing.assert_array_equal(J_b[:2], J4[2:])
    np.testing.assert_array_equal(L_b[:2], L4[2:])
    np.testing.assert_array_equal(np.asarray(state_b.blocks["high"].core.learner.params.W)[:2],
                                  np.asarray(state4.blocks["high"].core.learner.params.W)[2:])
    assert len({tuple(np.round(row, 3)) for row in J4}) > 1  # the experiments really differ


def test_the_whole_learning_run_compiles_to_one_function(runners):
    """With XLA's loop hoisting on (hrljax._xla_flags, the default), the run's while loop, fits
    included, is one function: no scatter in it (hrljax.rows), no while left at the top level;
    with HRLJAX_XLA_FLAGS=0 it stays a while loop on the thunk runtime."""
    runner = runners[4]
    for fn in (runner._learn, runner._evaluate):
        assert_loops_as_configured(fn, runner.init(), jax.numpy.int32(1))


def test_experiment_k_of_a_batch_equals_a_batch_of_one_started_at_k(runners, four_lanes):
    """Bit for bit: a batch of one runs as two lanes, the second an inactive copy
    (hrljax.run.MIN_LANES); the runner returns the real lane only."""
    short = dict(epochs=2, learn=30, evaluate=5)
    state4, J4, L4 = schedule(configured(runners[4], 3), **short)
    state1, J1, L1 = schedule(configured(runners[1], 3, first_experiment=2), **short)
    np.testing.assert_array_equal(J1[0], J4[2])
    np.testing.assert_array_equal(L1[0], L4[2])
    for leaf1, leaf4 in zip(jax.tree_util.tree_leaves(state1), jax.tree_util.tree_leaves(state4)):
        assert leaf1.shape[0] == 1
        np.testing.assert_array_equal(leaf1, np.asarray(leaf4)[2:3])


def test_fits_happen_on_schedule(four_lanes):
    state, _, _ = four_lanes
    # 2 learning runs x 200 env episodes, high fits every 20 episodes -> 10 fits per run
    np.testing.assert_array_equal(np.asarray(state.blocks["high"].core.n_fits), [20, 20, 20, 20])
    assert np.all(np.asarray(state.blocks["low"].core.n_fits) > 0)


def test_h_pgpe_learns(four_lanes):
    _, J, L = four_lanes
    assert J[:, 0].mean() == pytest.approx(-100.0, abs=0.5)  # untrained: the ship leaves the map
    assert J[:, -1].mean() > J[:, 0].mean() + 3.0
    assert L[:, -1].mean() > L[:, 0].mean()  # first it learns to stay in the map (thesis §5.4)


def run_cli(*args, cwd=None):
    return subprocess.run([sys.executable, os.path.join(ROOT, "scripts", "ship_steering.py"), *args],
                          capture_output=True, text=True, cwd=cwd)


def test_cli_writes_metrics_summary_and_figures(tmp_path):
    """The default precision (a 64-bit one today): the script switches x64 on itself."""
    out = tmp_path / "res"
    r = run_cli("--experiments", "2", "--epochs", "1", "--learn-episodes", "10", "--eval-episodes", "3",
                "--seed", "5", "--out", str(out), "--no-progress")
    assert r.returncode == 0, r.stderr
    d = out / "h-pgpe-small"
    m = np.load(d / "metrics.npz")
    real = np.dtype(get_precision(DEFAULT_PRECISION).real)
    assert m["J"].shape == (2, 2) and m["L"].shape == (2, 2) and m["J"].dtype == m["L"].dtype == real
    s = json.loads((d / "summary.json").read_text())
    for key in ("algorithm", "domain", "experiments", "first_experiment", "epochs", "seed", "wall_s", "compile_s",
                "lane_steps", "J_mean", "L_mean", "precision", "jax", "jaxlib"):
        assert key in s
    assert s["precision"] == DEFAULT_PRECISION and s["jax"] == jax.__version__ and s["jaxlib"] == jaxlib.__version__
    assert s["experiments"] == 2 and s["seed"] == 5 and len(s["J_mean"]) == 2
    assert s["lane_steps"] > 0
    assert s["xla_hoisted_loops"] == _xla_flags.HOISTED_LOOPS  # same environment as this process
    assert (d / "J.png").stat().st_size > 1000 and (d / "L.png").stat().st_size > 1000
    assert (d / "diagram.png").stat().st_size > 1000
    np.testing.assert_allclose(s["J_mean"], m["J"].mean(0), rtol=1e-5)


@pytest.mark.parametrize("args, words", [
    (["--algorithm", "q-pgpe"], "unknown --algorithm"),
    (["--domain", "huge"], "unknown --domain"),
    (["--experiments", "0"], "--experiments must be >= 1"),
    (["--epochs", "-1"], "--epochs must be >= 0"),
    (["--first-experiment", "-3"], "--first-experiment must be >= 0"),
    (["--experiments", "many"], "invalid int value"),
    (["--algorithm", "reps", "--domain", "regular"], "flat baselines only on"),
    (["--precision", "double"], "unknown --precision 'double'; choose one of float32, float64, mixed"),
])
def test_cli_bad_arguments_exit_2_with_one_line_and_write_nothing(tmp_path, args, words):
    out = tmp_path / "never"
    r = run_cli(*args, "--out", str(out))
    assert r.returncode == 2
    assert words in r.stderr and len(r.stderr.strip().splitlines()) == 1 and "Traceback" not in r.stderr
    assert not out.exists()


def test_cli_unwritable_out_exits_2(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("not a directory")
    r = run_cli("--out", str(blocker / "sub"))
    assert r.returncode == 2 and "cannot be written" in r.stderr and len(r.stderr.strip().splitlines()) == 1


def test_cli_help_explains_every_option():
    r = run_cli("--help")
    assert r.returncode == 0
    for opt in ("--algorithm", "--domain", "--experiments", "--epochs", "--seed", "--first-experiment", "--out",
                "--precision"):
        assert opt in r.stdout


def test_evaluation_skips_the_reward_blocks_and_changes_no_result(hpgpe, runners):
    """Evaluation cycles compute only what the actions and alarms depend on: for H-PGPE not f2
    (the low level's reward) nor the reward accumulator. J, L and everything learnt afterwards
    are bit for bit those of the unpruned program."""
    from hrljax.compile import evaluation_blocks

    exp, _ = hpgpe
    assert evaluation_blocks(exp.diagram) == {"high", "f1", "low"}
    full = compile_diagram(exp.diagram, exp.env, prune_evaluation=False)
    out = []
    pruned_runner = configured(runners[4], 5)  # the module's compiled programs (pruned by default)
    for runner in (pruned_runner, Runner(full, 4, seed=5)):
        state, metrics = runner.init(), []
        for run, n in ((runner.learn, 20), (runner.evaluate, 5), (runner.learn, 20), (runner.evaluate, 5)):
            state, m = run(state, n)
            metrics += [np.asarray(m.J), np.asarray(m.L)]
        learnt = [np.asarray(x) for b in ("high", "low") for x in jax.tree_util.tree_leaves(state.blocks[b].core.learner)]
        out.append((metrics, learnt, np.asarray(state.blocks["acc"].acc)))
    for a, b in zip(out[0][0] + out[0][1], out[1][0] + out[1][1]):
        np.testing.assert_array_equal(a, b)
    # the pruned evaluation left the accumulator as the last episode reset did (0)
    assert np.all(out[0][2] == 0.0) and not np.all(out[1][2] == 0.0)
