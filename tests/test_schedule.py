"""Per-lane schedules (hrljax.schedule): the same numbers as lock-step runs, with and without
shrinking the batch for the tail."""
import numpy as np
import pytest

from hrljax.experiments import experiment
from hrljax.experiments.protocol import make_runner, run_protocol
from hrljax.run import Recording
from hrljax.schedule import Plan, ScheduleRunner, sync_points

N, EPOCHS, LEARN, EVAL = 4, 3, 20, 5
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


def test_sync_points():
    assert sync_points(25, 5) == [5, 10, 15, 20, 25]
    assert sync_points(25, 5, after=10) == [15, 20, 25]
    assert sync_points(7, 5) == [5, 7]
    assert sync_points(0, 5) == [0]
    assert sync_points(3, 5, after=3) == []
    with pytest.raises(ValueError, match="sync_every"):
        sync_points(3, 0)


def test_per_lane_schedule_equals_lock_step_runs(setup, lock_step):
    exp, runner = setup
    J, L, steps, fits, _ = lock_step
    res = run_protocol(exp, N, EPOCHS, seed=3, progress=False, learn_episodes=LEARN, eval_episodes=EVAL,
                       runner=runner, sync_every=2)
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
    plan = Plan(EPOCHS, LEARN, EVAL, trajectory_points=(EPOCHS,))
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
    np.testing.assert_allclose(Js, J, rtol=1e-6)
    np.testing.assert_allclose(Ls, L, rtol=1e-6)
    assert int(np.asarray(carry.lanes.steps).sum()) == steps
    np.testing.assert_array_equal(np.asarray(carry.lanes.experiment), np.arange(N))  # lanes back in place
    # the recorded experiment's last evaluation episodes, whichever batch ran them
    np.testing.assert_allclose(sched.trajectories_of(carry)[0], traj_last, rtol=1e-5, equal_nan=True)


def test_plan_is_checked(setup):
    _, runner = setup
    with pytest.raises(ValueError, match="episodes"):
        ScheduleRunner(runner.compiled, Plan(2, 0, 5), N)
    with pytest.raises(ValueError, match="grace_cycles"):
        ScheduleRunner(runner.compiled, Plan(2, 10, 1), N, grace_cycles=-1)
