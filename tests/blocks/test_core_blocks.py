"""Semantics of the core blocks against the spec (§3.2, §3.6, §3.7, §3.10, §6) on hand-built sequences."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from hrljax import Diagram, compile_diagram
from hrljax.blocks.accumulators import error_accumulator, mean_reward_accumulator, reward_accumulator
from hrljax.blocks.base import Context
from hrljax.blocks.control import ControlBlockError, control_block
from hrljax.blocks.function import function_block
from tests.probes import counter_env, empty_dataset, one_lane_cycle, probe_learner

T, F = jnp.array(True), jnp.array(False)


def ctx(alarm=True, last=False, reward=0.0, active=True, learn=False):
    return Context(jnp.float32(reward), jnp.array(alarm), jnp.array(False), jnp.array(last), jnp.array(active),
                   jax.random.PRNGKey(0), learn)


# -- accumulators and function blocks -------------------------------------------------------------

def run_block(block, xs, alarms, lasts=None):
    st = block.init(jax.random.PRNGKey(0), [jax.ShapeDtypeStruct((1,), jnp.float32)])
    st = block.reset(st, [jnp.zeros(1)], ctx())
    outs = []
    for i, (x, a) in enumerate(zip(xs, alarms)):
        last = lasts[i] if lasts else False
        st = block.step(st, [jnp.array([x], jnp.float32)], ctx(alarm=a, last=last))
        outs.append(float(st.output[0]))
    return outs


def test_reward_accumulator_thesis_formula_reverses_discount_and_resets_after_alarm():
    g = 0.5
    outs = run_block(reward_accumulator("ra", g, "thesis"), [1, 2, 4, 8, 16], [F, F, T, F, F])
    # acc = x + g acc; output before the alarm reset
    assert outs == pytest.approx([1, 2 + 0.5, 4 + 0.5 * 2.5, 8, 16 + 4])


def test_reward_accumulator_discounted_formula_keeps_running_discount_across_alarms():
    g = 0.5
    outs = run_block(reward_accumulator("ra", g, "discounted"), [1, 2, 4, 8, 16], [F, F, T, F, F])
    # acc += g^t x_t, t counted from the episode start, df never reset at alarms
    assert outs == pytest.approx([1, 1 + 1, 1 + 1 + 1, 1, 1 + 1])


def test_reward_accumulator_without_alarm_connection_emits_each_reward_alone():
    outs = run_block(reward_accumulator("ra", 0.9, "thesis"), [3, 5], [T, T])
    assert outs == pytest.approx([3, 5])


def test_mean_reward_accumulator():
    outs = run_block(mean_reward_accumulator("m"), [2, 4, 6, 1], [F, F, T, F])
    assert outs == pytest.approx([2, 3, 4, 1])


def test_error_accumulator_sums_and_resets_on_alarm_and_on_env_last():
    ea = error_accumulator("ea")
    outs = run_block(ea, [1, 2, 3, 4, 5, 6], [F, F, T, F, F, F], lasts=[False, False, False, False, True, False])
    assert outs == pytest.approx([1, 3, 0, 4, 0, 6])
    # no alarm connection: the graph passes alarm=True, so the accumulator is always 0 (thesis H-PI)
    assert run_block(ea, [1, 2, 3], [T, T, T]) == [0, 0, 0]


def test_function_block_computes_on_reset_and_only_when_accepted():
    fb = function_block("f", lambda x: 2 * x)
    st = fb.init(jax.random.PRNGKey(0), [jax.ShapeDtypeStruct((1,), jnp.float32)])
    st = fb.reset(st, [jnp.array([3.0])], ctx())
    assert float(st.output[0]) == 6
    st = fb.step(st, [jnp.array([4.0])], ctx(alarm=False))
    assert float(st.output[0]) == 6  # asleep
    st = fb.step(st, [jnp.array([5.0])], ctx(alarm=False, last=True))
    assert float(st.output[0]) == 10  # accepted by env last
    st = fb.step(st, [jnp.array([7.0])], ctx(alarm=True, active=False))
    assert float(st.output[0]) == 10  # a finished experiment does nothing


# -- control block --------------------------------------------------------------------------------

def test_control_block_rejects_invalid_settings():
    learner = probe_learner(empty_dataset(1, 1))
    with pytest.raises(ControlBlockError, match="exactly one of n_episodes_per_fit"):
        control_block("c", learner, horizon=5)
    with pytest.raises(ControlBlockError, match="exactly one of"):
        control_block("c", learner, horizon=5, n_episodes_per_fit=1, n_steps_per_fit=1)
    with pytest.raises(ControlBlockError, match="'c'.*horizon must be a positive integer"):
        control_block("c", learner, horizon=0, n_episodes_per_fit=1)
    with pytest.raises(ControlBlockError, match="n_steps_per_fit must be a positive"):
        control_block("c", learner, horizon=3, n_steps_per_fit=-2)


def two_level(h_low=3, low_fit=2, high_fit=1, env_h=50, absorb_at=-1, low_needs_steps=True):
    """high (probe, alarm from low) -> low (probe, horizon h_low) on the counter env."""
    low_cap = low_fit * h_low
    low = control_block("low", probe_learner(empty_dataset(low_cap if low_needs_steps else 0, low_fit, ds=2),
                                             needs_steps=low_needs_steps),
                        horizon=h_low, n_episodes_per_fit=low_fit)
    high = control_block("high", probe_learner(empty_dataset(high_fit * 100, high_fit)), horizon=100,
                         n_episodes_per_fit=high_fit)
    dg = Diagram()
    dg.add(high, inputs=[Diagram.STATE], reward=Diagram.REWARD, alarms=["low"])
    dg.add(low, inputs=["high", Diagram.STATE], reward=Diagram.REWARD)
    return compile_diagram(dg, counter_env(env_h, absorb_at))


def trace(compiled, n_cycles, learn=True):
    cycle = one_lane_cycle(compiled, learn)
    lane = compiled.init(jax.random.PRNGKey(0))
    lane = compiled.reset(compiled.begin_run(lane))
    rows = [lane]
    for _ in range(n_cycles):
        lane = cycle(lane)
        rows.append(lane)
    return rows


def test_low_level_episode_spans_horizon_plus_one_env_steps_with_orphan_action():
    rows = trace(two_level(h_low=3, low_fit=100), 12)
    low = [r.blocks["low"] for r in rows]
    alarms = [bool(b.alarm) for b in low]
    # c3: own horizon reached -> alarm; c4: reset (no sample); c7 alarm again (3 transitions later)
    assert alarms[:9] == [False, False, False, True, False, False, False, True, False]
    n_rows = [int(b.core.n_rows) for b in low]
    assert n_rows[:9] == [0, 1, 2, 3, 3, 4, 5, 6, 6]
    starts = [int(b.core.learner.n_starts) for b in low]
    assert starts[:9] == [1, 1, 1, 1, 2, 2, 2, 2, 3]
    # the orphan action drawn at c3 (same episode's parameters) is executed at c4 and never recorded
    assert float(low[3].output[0]) == 1.0 and float(rows[4].blocks["last_action"].output[0]) == 1.0


def test_thesis_low_level_horizon_100_occupies_101_env_steps():
    rows = trace(two_level(h_low=100, low_fit=100, env_h=400), 203)
    alarms = np.array([bool(r.blocks["low"].alarm) for r in rows])
    assert list(np.flatnonzero(alarms)) == [100, 201]


def test_high_level_wakes_one_cycle_after_low_alarm_and_records_the_segment():
    compiled = two_level(h_low=3, low_fit=100, high_fit=100)
    rows = trace(compiled, 9)
    high = [r.blocks["high"] for r in rows]
    # high is called at c4 (sees low's alarm of c3: one-cycle delay) and at c8
    assert [int(h.core.n_rows) for h in high] == [0, 0, 0, 0, 1, 1, 1, 1, 2, 2]
    # the first high-level transition: s = obs at reset ([0]), s' = obs at c4 ([4]), reward = r_4 = 4
    steps = compiled.diagram.blocks["high"].dataset(high[4]).steps
    assert float(steps.s[0, 0]) == 0 and float(steps.s_next[0, 0]) == 4 and float(steps.r[0]) == 4
    # high's new reference is drawn at c4, before low's reset in the same cycle
    assert int(high[4].core.learner.n_starts) == 1
    assert float(rows[4].blocks["low"].core.s_pending[0]) == float(high[4].output[0])


def test_fit_by_episodes_gets_complete_dataset_before_next_action():
    rows = trace(two_level(h_low=3, low_fit=2, high_fit=100), 9)
    low = [r.blocks["low"] for r in rows]
    fits = [int(b.core.learner.n_fits) for b in low]
    assert fits == [0, 0, 0, 0, 0, 0, 0, 1, 1, 1]  # second own episode ends at c7
    ds = low[7].core.learner.last_fit
    assert int(ds.n_steps) == 6 and int(ds.n_episodes) == 2
    last = np.asarray(ds.steps.last[:6])
    assert list(last) == [False, False, True, False, False, True]
    # s' of one row is s of the next within an episode; rewards are env rewards of cycles 1-3, 5-7
    np.testing.assert_allclose(np.asarray(ds.steps.r[:6]), [1, 2, 3, 5, 6, 7])
    # the orphan action after the fit of a step-based learner uses the new parameters (1000 * n_fits + starts)
    assert float(low[7].output[0]) == 1000 + 2
    # counters and dataset emptied by the fit
    assert int(low[7].core.n_rows) == 0 and int(low[7].core.ep_count) == 0


def test_env_last_accepts_sleeping_block_and_counts_truncated_episodes():
    compiled = two_level(h_low=3, low_fit=100, high_fit=100, absorb_at=6)
    rows = trace(compiled, 6)
    final = rows[6]
    high, low = final.blocks["high"], final.blocks["low"]
    high_steps = compiled.diagram.blocks["high"].dataset(high).steps
    low_steps = compiled.diagram.blocks["low"].dataset(low).steps
    assert bool(final.last)
    # high: called at c4 (alarm) and c6 (env last): two rows, the last one absorbing and last
    assert int(high.core.n_rows) == 2
    assert bool(high_steps.last[1]) and bool(high_steps.absorbing[1])
    # low: own episode 1 (c1-c3), reset at c4, then c5, c6 (env last): 5 rows, 2 episodes
    assert int(low.core.n_rows) == 5 and int(low.core.ep_count) == 2
    assert bool(low_steps.last[4])
    # no action is drawn at env last
    assert float(low.output[0]) == float(rows[5].blocks["low"].output[0])


def test_evaluation_never_fits_and_keeps_no_dataset():
    compiled = two_level(h_low=3, low_fit=1, high_fit=1)
    rows = trace(compiled, 12, learn=False)
    assert int(rows[-1].blocks["low"].core.learner.n_fits) == 0
    assert int(rows[-1].blocks["low"].core.ep_count) == 3  # the counter still grows
    steps = compiled.diagram.blocks["low"].dataset(rows[-1].blocks["low"]).steps
    assert float(jnp.abs(steps.r).sum()) == 0.0 and not bool(jnp.any(steps.last))


def test_fit_by_steps_uses_equality_and_ignores_episode_boundaries():
    low = control_block("low", probe_learner(empty_dataset(4, 4)), horizon=3, n_steps_per_fit=4)
    dg = Diagram()
    dg.add(low, inputs=[Diagram.STATE], reward=Diagram.REWARD)
    rows = trace(compile_diagram(dg, counter_env(50)), 10)
    fits = [int(r.blocks["low"].core.learner.n_fits) for r in rows]
    # rows at c1 c2 c3 | c4 reset | c5 -> 4th row -> fit; then c6 c7 (own episode ends) | c8 reset | c9 c10 -> fit
    assert fits == [0, 0, 0, 0, 0, 1, 1, 1, 1, 1, 2]
    ds = rows[5].blocks["low"].core.learner.last_fit
    assert list(np.asarray(ds.steps.last)) == [False, False, True, False]


def test_runner_fit_path_draws_the_orphan_action_with_the_new_parameters():
    """Through the vmapped runner (fits sliced out per lane): low's 2nd own episode ends at c7
    with a fit; the orphan action drawn then (executed at c8 = env last) uses the new parameters."""
    from hrljax import Runner

    compiled = two_level(h_low=3, low_fit=2, high_fit=100, env_h=8)
    runner = Runner(compiled, 3, seed=1)
    state, metrics = runner.learn(runner.init(), 1)
    np.testing.assert_array_equal(np.asarray(metrics.L), [8, 8, 8])
    np.testing.assert_array_equal(np.asarray(state.blocks["low"].core.learner.n_fits), [1, 1, 1])
    # 1000 * n_fits + n_starts: drawn after the fit, within the 2nd own episode
    np.testing.assert_array_equal(np.asarray(state.blocks["last_action"].output)[:, 0], [1002, 1002, 1002])
