"""The selector block (spec §3.11) on hand-built sequences: list selection, first flags (fixed and
thesis-era), chained inputs, inner rewards/alarms, masking of inactive lists, inner fits."""
from typing import NamedTuple

import jax
import jax.numpy as jnp
import pytest

from hrljax.blocks import (FitPhase, InnerContext, constant_block, control_block, event_block, function_block,
                           selector_block)
from hrljax.blocks.base import Context, block_phases
from hrljax.errors import DuplicateNameError, SelectorError, ShapeError
from hrljax.learners.base import Learner

KEY = jax.random.PRNGKey(0)
F32 = jax.ShapeDtypeStruct((1,), jnp.float32)
I32 = jax.ShapeDtypeStruct((1,), jnp.int32)


class Probe(NamedTuple):
    n_fits: jax.Array
    n_starts: jax.Array



def steps_of(sel, st, name):
    """The step buffer of the control block ``name`` inside selector ``sel`` (state ``st``)."""
    block = {b.name: b for b in sel.inner}[name]
    return block.dataset(st.inner[name]).steps

def probe_learner() -> Learner:
    """act = [1000 n_fits + 10 n_starts + obs[0]]: the action shows the learner's counters."""

    def init(key):
        del key
        return Probe(jnp.zeros((), jnp.int32), jnp.zeros((), jnp.int32))

    def episode_start(state, key):
        del key
        return state._replace(n_starts=state.n_starts + 1)

    def act(state, obs, key):
        del key
        return (1000.0 * state.n_fits + 10.0 * state.n_starts + obs[0]).astype(jnp.float32)[None]

    def fit(state, dataset):
        del dataset
        return state._replace(n_fits=state.n_fits + 1)

    return Learner(init, episode_start, act, fit, lambda s: (), 1.0, True, "probe")


def cb(name, horizon=100, n_steps_per_fit=2):
    return control_block(name, probe_learner(), horizon=horizon, n_steps_per_fit=n_steps_per_fit)


def ctx(sel, alarm=True, last=False, active=True, learn=True, inner=None):
    return Context(jnp.float32(0.0), jnp.array(alarm), jnp.array(False), jnp.array(last), jnp.array(active),
                   jnp.zeros((sel.n_keys, 2), jnp.uint32), learn, inner)


def idx(k):
    return jnp.array([k], jnp.int32)


def x(v):
    return jnp.array([v], jnp.float32)


def rows(state, name):
    return int(state.inner[name].core.n_rows)


def fits(state, name):
    return int(state.inner[name].core.n_fits)


def starts(state, name):
    return int(state.inner[name].core.learner.n_starts)


# -- construction and init errors -------------------------------------------------------------------

def test_selector_construction_errors_name_the_selector():
    f = function_block("f", lambda v: v)
    with pytest.raises(SelectorError, match="'s'.*non-empty"):
        selector_block("s", [])
    with pytest.raises(SelectorError, match="list 1 is empty"):
        selector_block("s", [[f], []])
    with pytest.raises(SelectorError, match="not a Block"):
        selector_block("s", [[f, "g"]])
    with pytest.raises(DuplicateNameError, match="'f'"):
        selector_block("s", [[f], [f]])
    inner = selector_block("inner", [[f]])
    with pytest.raises(SelectorError, match="nested"):
        selector_block("s", [[inner]])


def test_selector_init_checks_index_and_output_shapes():
    sel = selector_block("s", [[function_block("a", lambda v: v)], [function_block("b", lambda v: v)]])
    st = sel.init(KEY, [I32, F32])
    assert st.output.shape == (1,) and st.first.tolist() == [True, True]
    with pytest.raises(SelectorError, match="'s'.*first input.*float32"):
        sel.init(KEY, [F32, F32])
    with pytest.raises(SelectorError, match="no inputs"):
        sel.init(KEY, [])
    sel.init(KEY, [jax.ShapeDtypeStruct((), bool), F32])  # a bool index is fine
    bad = selector_block("s", [[function_block("a", lambda v: v)], [function_block("b", lambda v: jnp.concatenate([v, v]))]])
    with pytest.raises(ShapeError, match="list 1 ends with 'b'"):
        bad.init(KEY, [I32, F32])


# -- chained inputs ---------------------------------------------------------------------------------

def test_later_blocks_of_a_list_receive_the_previous_blocks_output():
    sel = selector_block("s", [[function_block("double", lambda v, w: 2 * v), function_block("plus1", lambda v: v + 1)],
                               [function_block("neg", lambda v, w: -v - w)]])
    st = sel.begin_run(sel.init(KEY, [I32, F32, F32]))
    st = sel.reset(st, [idx(0), x(3.0), x(100.0)], ctx(sel))
    assert float(st.output[0]) == 7.0  # plus1(double(3)): not the original's "same inputs for every block"
    st = sel.step(st, [idx(0), x(5.0), x(100.0)], ctx(sel))
    assert float(st.output[0]) == 11.0
    st = sel.step(st, [idx(1), x(5.0), x(1.0)], ctx(sel))  # first selection of list 1: reset, -5 - 1
    assert float(st.output[0]) == -6.0
    st = sel.step(st, [idx(0), x(1.0), x(1.0)], ctx(sel))
    assert float(st.output[0]) == 3.0


def test_control_block_later_in_a_list_records_the_previous_output_as_its_state():
    sel = selector_block("s", [[function_block("scale", lambda v: 10 * v), cb("c")]])
    st = sel.begin_run(sel.init(KEY, [I32, F32]))
    st = sel.reset(st, [idx(0), x(1.0)], ctx(sel))
    assert float(st.output[0]) == 10.0 * 1 + 10.0  # act: 10 n_starts + obs, obs = scale(1)
    st = sel.step(st, [idx(0), x(2.0)], ctx(sel, learn=True))
    steps = steps_of(sel, st, "c")
    assert float(steps.s[0, 0]) == 10.0 and float(steps.s_next[0, 0]) == 20.0
    assert float(st.output[0]) == 20.0 + 10.0


# -- switching across episode boundaries --------------------------------------------------------------

@pytest.mark.parametrize("first_fixed", [True, False])
def test_two_lists_switching_back_and_forth_across_episodes(first_fixed):
    sel = selector_block("s", [[cb("A")], [cb("B")]], first_fixed=first_fixed)
    st = sel.begin_run(sel.init(KEY, [I32, F32]))
    st = sel.reset(st, [idx(0), x(0.0)], ctx(sel))  # episode 1 starts on list 0
    assert (starts(st, "A"), starts(st, "B")) == (1, 0)
    assert st.first.tolist() == [False, True]
    assert float(st.output[0]) == 10.0  # A's first action

    st = sel.step(st, [idx(0), x(1.0)], ctx(sel))  # A called: one transition
    assert (rows(st, "A"), rows(st, "B")) == (1, 0)
    st = sel.step(st, [idx(1), x(2.0)], ctx(sel))  # B selected the first time: reset, no record
    assert (rows(st, "A"), rows(st, "B")) == (1, 0) and starts(st, "B") == 1
    assert float(st.output[0]) == 10.0 + 2.0  # B's first action
    st = sel.step(st, [idx(1), x(3.0)], ctx(sel))  # B called
    assert (rows(st, "A"), rows(st, "B")) == (1, 1)
    assert fits(st, "A") == 0
    st = sel.step(st, [idx(0), x(4.0)], ctx(sel))  # A's 2nd transition: due, fits before acting
    assert fits(st, "A") == 1 and rows(st, "A") == 0
    assert float(st.output[0]) == 1000.0 + 10.0 + 4.0  # drawn with the fitted learner
    assert fits(st, "B") == 0 and rows(st, "B") == 1  # B untouched while inactive
    st = sel.step(st, [idx(0), x(5.0)], ctx(sel, last=True))  # env last on list 0
    assert rows(st, "A") == 1 and int(st.inner["A"].core.ep_count) == 1

    st = sel.reset(st, [idx(1), x(0.0)], ctx(sel))  # episode 2 starts on list 1
    assert starts(st, "B") == 2
    st = sel.step(st, [idx(0), x(6.0)], ctx(sel))  # back to list 0 within episode 2
    if first_fixed:  # list 0 was marked first at the reset: a fresh own episode, no stale transition
        assert starts(st, "A") == 2 and rows(st, "A") == 1
        assert float(st.output[0]) == 1000.0 + 20.0 + 6.0
    else:  # thesis-era flags: A continues its own episode across the env reset, recording a stale
        # transition from episode 1 into episode 2 (which completes its batch of 2: a fit)
        assert starts(st, "A") == 1 and fits(st, "A") == 2 and rows(st, "A") == 0
        steps = steps_of(sel, st, "A")
        assert float(steps.s[1, 0]) == 5.0 and float(steps.s_next[1, 0]) == 6.0
    assert rows(st, "B") == 1  # B neither reset its data nor recorded


def test_inactive_lists_alarms_are_forced_low_and_need_reset_survives():
    sel = selector_block("s", [[cb("A", horizon=2, n_steps_per_fit=50)], [cb("B", n_steps_per_fit=50)]])
    st = sel.begin_run(sel.init(KEY, [I32, F32]))
    st = sel.reset(st, [idx(0), x(0.0)], ctx(sel))
    st = sel.step(st, [idx(0), x(1.0)], ctx(sel))
    st = sel.step(st, [idx(0), x(2.0)], ctx(sel))  # A's own episode ends (horizon 2): alarm high
    assert bool(st.inner["A"].alarm) and bool(st.inner["A"].core.need_reset)
    st = sel.step(st, [idx(1), x(3.0)], ctx(sel))  # another list is selected: A's alarm forced low
    assert not bool(st.inner["A"].alarm) and bool(st.inner["A"].core.need_reset)
    st = sel.step(st, [idx(0), x(4.0)], ctx(sel))  # re-selected: A restarts through its own need_reset
    assert starts(st, "A") == 2 and rows(st, "A") == 2 and not bool(st.inner["A"].core.need_reset)
    assert not bool(st.alarm)  # the selector's own alarm is always low


def test_a_sleeping_selector_does_nothing_and_inactive_lanes_are_masked():
    sel = selector_block("s", [[cb("A")], [cb("B")]])
    st = sel.reset(sel.begin_run(sel.init(KEY, [I32, F32])), [idx(0), x(0.0)], ctx(sel))
    for c in (ctx(sel, alarm=False), ctx(sel, active=False)):
        st2 = sel.step(st, [idx(1), x(1.0)], c)
        assert st2.first.tolist() == st.first.tolist() and starts(st2, "B") == 0
        assert rows(st2, "A") == 0 and float(st2.output[0]) == float(st.output[0])
    st3 = sel.step(st, [idx(0), x(1.0)], ctx(sel, alarm=False, last=True))  # env last wakes it
    assert rows(st3, "A") == 1


def test_index_is_clipped_into_the_lists():
    sel = selector_block("s", [[constant_block("a", 1.0)], [constant_block("b", 2.0)]])
    st = sel.begin_run(sel.init(KEY, [I32]))
    assert float(sel.reset(st, [idx(-1)], ctx(sel)).output[0]) == 1.0
    assert float(sel.reset(st, [idx(7)], ctx(sel)).output[0]) == 2.0


# -- inner rewards and alarms --------------------------------------------------------------------------

def test_inner_blocks_take_their_own_reward_and_alarm():
    sel = selector_block("s", [[function_block("r", lambda v: 3 * v), cb("c")],
                               [event_block("ev", lambda v: v[0] > 0), cb("d")]])
    st = sel.begin_run(sel.init(KEY, [I32, F32]))
    links = {"c": InnerContext(jnp.float32(0.0), jnp.array(False), reward_from="r"),
             "d": InnerContext(jnp.float32(-5.0), jnp.array(False), alarm_from=("ev",), has_alarm=True),
             "r": InnerContext(jnp.float32(0.0), jnp.array(False)),
             "ev": InnerContext(jnp.float32(0.0), jnp.array(False))}
    st = sel.reset(st, [idx(0), x(1.0)], ctx(sel, inner=links))
    st = sel.step(st, [idx(0), x(2.0)], ctx(sel, inner=links))
    assert float(steps_of(sel, st, "c").r[0]) == 6.0  # the live output of r, computed this cycle
    st = sel.step(st, [idx(1), x(-1.0)], ctx(sel, inner=links))  # list 1 first: reset (ev evaluates psi)
    assert not bool(st.inner["ev"].alarm)
    st = sel.step(st, [idx(1), x(-1.0)], ctx(sel, inner=links))  # ev low -> d asleep
    assert rows(st, "d") == 0
    st = sel.step(st, [idx(1), x(2.0)], ctx(sel, inner=links))  # ev fires this cycle -> d wakes, reward -5
    assert rows(st, "d") == 1 and float(steps_of(sel, st, "d").r[0]) == -5.0


def test_inner_fit_phases_are_exposed_and_due_only_when_called():
    sel = selector_block("s", [[cb("A", n_steps_per_fit=1)], [cb("B", n_steps_per_fit=1)]])
    fit_phases = [p for p in block_phases(sel) if isinstance(p, FitPhase)]
    assert len(fit_phases) == 2
    assert sel.n_keys == 4
    st = sel.reset(sel.begin_run(sel.init(KEY, [I32, F32])), [idx(0), x(0.0)], ctx(sel))
    # run the phases by hand, as the compiler does, and look at due between them
    st_ = st
    dues = []
    for ph in sel.phases:
        if isinstance(ph, FitPhase):
            d = bool(ph.due(st_))
            dues.append(d)
            if d:
                st_ = ph.fit(st_)
        else:
            st_ = ph(st_, [idx(0), x(1.0)], ctx(sel))
    assert dues == [True, False]  # A (called) is due after one step; B (inactive) never
    assert fits(st_, "A") == 1 and fits(st_, "B") == 0
    assert float(st_.output[0]) == 1000.0 + 10.0 + 1.0  # the act phase after the fit


def test_selector_vmaps_with_a_different_list_per_experiment():
    sel = selector_block("s", [[cb("A")], [cb("B")]])
    st0 = sel.begin_run(sel.init(KEY, [I32, F32]))

    def run(k):
        st = sel.reset(st0, [k, x(0.0)], ctx(sel))
        st = sel.step(st, [k, x(1.0)], ctx(sel))
        return jnp.stack([st.inner["A"].core.n_rows, st.inner["B"].core.n_rows, st.inner["B"].core.learner.n_starts])

    out = jax.jit(jax.vmap(run))(jnp.array([[0], [1], [0]], jnp.int32))
    assert out.tolist() == [[1, 0, 0], [0, 1, 1], [1, 0, 0]]
