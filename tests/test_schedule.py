"""Per-lane schedules (hrljax.schedule): the same numbers as lock-step runs, with and without
shrinking the batch for the tail, and for an experiment run alone."""
import jax
import numpy as np
import pytest

from hrljax.checkpoint import read_manifest
from hrljax.experiments import experiment
from hrljax.experiments.protocol import make_runner, run_protocol
from hrljax.run import Recording
from hrljax.engine.runner import READY_GRACE_CYCLES, shrink_ladder
from hrljax.schedule import Plan, ScheduleRunner, sync_points

N, EPOCHS, LEARN, EVAL = 4, 3, 20, 5
TRAJECTORY_POINTS = (EPOCHS,)  # the same plan everywhere: the session's compilation cache holds its programs
RECORD = Recording(trajectory_experiments=(3,), trajectory_episodes=2, trajectory_every=5,
                   trajectory_max_steps=400, fit_params={"high": lambda s: s.params.W[:, 0]}, max_fits=4)


@pytest.fixture(scope="module")
def setup():
    exp = experiment("h-pgpe", "small")
    return exp, make_runner(exp, N, seed=3, record=RECORD)


@pytest.fixture(scope="module")
def lock_step(setup):
    """The protocol written as lock-step runs: evaluate, then EPOCHS x (learn, evaluate)."""
    _, runner = setup
    state = runner.init()
    state, m = runner.evaluate(state, EVAL)
    J, L, steps, fits = [np.asarray(m.J)], [np.asarray(m.L)], int(np.asarray(m.lane_steps).sum()), []
    for _ in range(EPOCHS):
        state, ml = runner.learn(state, LEARN)
        fits.append(np.asarray(ml.fit_params["high"]))
        state, m = runner.evaluate(state, EVAL)
        J.append(np.asarray(m.J))
        L.append(np.asarray(m.L))
        steps += int(np.asarray(ml.lane_steps).sum() + np.asarray(m.lane_steps).sum())
    return np.stack(J, 1), np.stack(L, 1), steps, np.stack(fits, 1), np.asarray(m.trajectories)


@pytest.fixture(scope="module")
def protocol(setup):
    """The protocol of the N experiments in one batch (per-lane schedule)."""
    exp, runner = setup
    return run_protocol(exp, N, EPOCHS, seed=3, progress=False, learn_episodes=LEARN, eval_episodes=EVAL,
                        runner=runner, sync_every=2, trajectory_points=TRAJECTORY_POINTS)


def test_sync_points():
    assert sync_points(25, 5) == [5, 10, 15, 20, 25]
    assert sync_points(25, 5, after=10) == [15, 20, 25]
    assert sync_points(7, 5) == [5, 7]
    assert sync_points(0, 5) == [0]
    assert sync_points(3, 5, after=3) == []
    with pytest.raises(ValueError, match="sync_every"):
        sync_points(3, 0)


def test_per_lane_schedule_equals_lock_step_runs(protocol, lock_step):
    J, L, steps, fits, _ = lock_step
    res = protocol
    # each experiment does exactly the same computation, only no longer waiting for the others
    np.testing.assert_array_equal(res.J, J)
    np.testing.assert_array_equal(res.L, L)
    assert res.lane_steps == steps
    rec = res.records["fits/high"]  # every fit of every learning run, in order
    per_run = [f[~np.isnan(f).all(axis=-1)] for f in fits[0]]
    np.testing.assert_array_equal(rec[0][:sum(len(f) for f in per_run)], np.concatenate(per_run))
    assert (J[:, -1] > J[:, 0]).any()  # it is a learning run at all


def test_shrinking_the_batch_changes_nothing(setup, lock_step):
    exp, runner = setup
    J, L, steps, _, traj_last = lock_step
    plan = Plan(EPOCHS, LEARN, EVAL, trajectory_points=TRAJECTORY_POINTS)
    sched = ScheduleRunner(runner.compiled, plan, N, RECORD, shrink_sizes=(2,), grace_cycles=0)
    calls = []
    call = sched._call

    def spy(carry, stop, min_active, max_cycles):
        calls.append(int(carry.lanes.segment.shape[0]))
        return call(carry, stop, min_active, max_cycles)

    sched._call = spy
    carry = sched.start(runner.init())
    sched.compile(carry)
    assert set(sched._programs) == {N} and set(sched._pending) == {2}  # compiling in the background
    carry = sched.run_to(carry, EPOCHS)
    assert 2 in calls and set(sched._programs) == {N, 2}  # the tail ran in a batch of two
    assert not sched._pending  # the background-compiled program was the one used
    Js, Ls = sched.curves(carry)
    np.testing.assert_array_equal(Js, J)  # batches of two or more lanes give the same bits
    np.testing.assert_array_equal(Ls, L)
    assert int(np.asarray(carry.lanes.steps).sum()) == steps
    np.testing.assert_array_equal(np.asarray(carry.lanes.experiment), np.arange(N))  # lanes back in place
    # the recorded experiment's last evaluation episodes, whichever batch ran them
    np.testing.assert_array_equal(sched.trajectories_of(carry)[0], traj_last)


def test_an_experiment_alone_equals_the_same_experiment_in_a_batch(setup, protocol, tmp_path):
    """``--experiments 1 --first-experiment k`` gives row k of a batch bit for bit: a one-lane batch
    is compiled as two lanes, the second an inactive copy (XLA:CPU contracts other multiply-adds
    into FMAs for one lane than for two or more; hrljax.run.MIN_LANES). The copy never shows:
    curves, steps, fits, trajectories, state and checkpoint hold the real experiment only."""
    exp, _ = setup
    alone = make_runner(exp, 1, seed=3, record=RECORD._replace(trajectory_experiments=(0,)))
    steps = 0
    for k in (3, 0, 1, 2):  # one compiled program for all (the first experiment is not compiled in)
        alone.first_experiment = k
        res = run_protocol(exp, 1, EPOCHS, seed=3, first_experiment=k, progress=False, learn_episodes=LEARN,
                           eval_episodes=EVAL, runner=alone, sync_every=2, checkpoint=str(tmp_path / str(k)),
                           trajectory_points=TRAJECTORY_POINTS)
        np.testing.assert_array_equal(res.J, protocol.J[k:k + 1])
        np.testing.assert_array_equal(res.L, protocol.L[k:k + 1])
        fits, fits4 = res.records["fits/high"], protocol.records["fits/high"][k:k + 1]
        assert fits.shape[1] > 0 and np.isnan(fits4[:, fits.shape[1]:]).all()
        np.testing.assert_array_equal(fits, fits4[:, :fits.shape[1]])
        steps += res.lane_steps
        if k == 3:  # the experiment whose trajectories the batch recorded
            np.testing.assert_array_equal(res.records["trajectories"], protocol.records["trajectories"])
            assert not np.isnan(res.records["trajectories"]).all()
            for leaf, leaf4 in zip(jax.tree_util.tree_leaves(res.state), jax.tree_util.tree_leaves(protocol.state)):
                assert leaf.shape[0] == 1  # no padding lane in the state ...
                np.testing.assert_array_equal(leaf, np.asarray(leaf4)[3:])
            manifest = read_manifest(str(tmp_path / "3" / f"epoch-{EPOCHS:04d}"))
            lanes = [leaf["shape"][0] for leaf in manifest["leaves"] if leaf["key"].startswith("['state']")]
            assert lanes and set(lanes) == {1}  # ... nor in the checkpoint
    assert steps == protocol.lane_steps  # the copies' steps are never counted


def test_plan_is_checked(setup):
    _, runner = setup
    with pytest.raises(ValueError, match="episodes"):
        ScheduleRunner(runner.compiled, Plan(2, 0, 5), N)
    with pytest.raises(ValueError, match="grace_cycles"):
        ScheduleRunner(runner.compiled, Plan(2, 10, 1), N, grace_cycles=-1)


def test_big_batches_shrink_by_quarters_and_wait_fewer_cycles(setup):
    assert shrink_ladder(100) == (16, 2)  # the default sizes
    assert shrink_ladder(5000) == (1250, 312, 78, 16, 2)  # no batch runs long with under a quarter active
    assert shrink_ladder(10) == (2,) and shrink_ladder(5000, (2,)) == (2,)  # sizes given: exactly those
    _, runner = setup
    sched = ScheduleRunner(runner.compiled, Plan(1, 2, 1), N, RECORD)
    sched._programs[16] = None  # as if compiled
    assert sched._grace(16, 100) == READY_GRACE_CYCLES
    assert sched._grace(16, 5000) == READY_GRACE_CYCLES * 100 // 5000  # the same lane-cycles
    assert sched._grace(2, 5000) == sched.grace_cycles * 100 // 5000  # not compiled: the long grace, scaled


def test_finish_compiling_waits_for_the_background_programs(setup):
    from concurrent.futures import Future

    _, runner = setup
    sched = ScheduleRunner(runner.compiled, Plan(1, 2, 1), N, RECORD)
    done = Future()
    sched._pending[2] = done
    done.set_result("the 2-lane program")
    assert sched.finish_compiling() >= 0.0
    assert sched._programs == {2: "the 2-lane program"} and not sched._pending  # used as if compiled in the foreground
