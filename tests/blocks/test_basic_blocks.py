"""Event generator, basic operations, constant, hold-state and discretisation blocks against the
spec's semantics (§3.3, §3.4, §3.5, §3.8, §3.9), on hand-built input sequences."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from hrljax.blocks import (OUT_OF_RANGE, add_block, constant_block, discretization_block, event_block,
                           hold_state_block, sign_block, squared_norm_block)
from hrljax.blocks.base import Context
from hrljax.errors import ConfigError, ShapeError

KEY = jax.random.PRNGKey(0)


def ctx(alarm=True, last=False, active=True):
    return Context(jnp.float32(0.0), jnp.array(alarm), jnp.array(False), jnp.array(last), jnp.array(active),
                   jnp.zeros((0, 2), jnp.uint32), False)


def spec(*shape, dtype=jnp.float32):
    return jax.ShapeDtypeStruct(shape, dtype)


def arr(*xs):
    return jnp.array(xs, jnp.float32)


# -- event generator (§3.3) -------------------------------------------------------------------------

def test_event_block_init_reset_and_acceptance():
    ev = event_block("ev", lambda x: x[0] > 1.0)
    st = ev.init(KEY, [spec(1)])
    assert st.output.shape == (1,) and not bool(st.alarm)
    st = ev.reset(st, [arr(2.0)], ctx(alarm=False))  # reset evaluates psi unconditionally
    assert bool(st.alarm) and float(st.output[0]) == 0.0
    st = ev.step(st, [arr(0.0)], ctx(alarm=False))  # asleep: the alarm keeps its value
    assert bool(st.alarm)
    st = ev.step(st, [arr(0.0)], ctx(alarm=True))  # accepted: psi re-evaluated
    assert not bool(st.alarm)
    st = ev.step(st, [arr(5.0)], ctx(alarm=False, last=True))  # accepted by env last
    assert bool(st.alarm)
    st = ev.step(st, [arr(0.0)], ctx(alarm=True, active=False))  # finished experiment: nothing
    assert bool(st.alarm)
    assert float(jnp.sum(jnp.abs(st.output))) == 0.0  # the data output is always zeros
    st = ev.begin_run(st)
    assert not bool(st.alarm)


def test_event_block_reduces_array_predicates_with_any():
    ev = event_block("ev", lambda x, y: x > y)
    st = ev.init(KEY, [spec(2), spec(2)])
    st = ev.reset(st, [arr(0.0, 3.0), arr(1.0, 1.0)], ctx())
    assert bool(st.alarm)


# -- basic operations (§3.4) ------------------------------------------------------------------------

def test_add_block_sums_length1_inputs_and_follows_function_block_rules():
    add = add_block("add")
    st = add.init(KEY, [spec(1), spec(), spec(1)])
    assert st.output.shape == (1,)
    st = add.reset(st, [arr(1.0), jnp.float32(2.0), arr(3.0)], ctx(alarm=False))
    assert float(st.output[0]) == 6.0
    st = add.step(st, [arr(1.0), jnp.float32(1.0), arr(1.0)], ctx(alarm=False))
    assert float(st.output[0]) == 6.0  # not accepted
    st = add.step(st, [arr(1.0), jnp.float32(1.0), arr(1.0)], ctx(alarm=True))
    assert float(st.output[0]) == 3.0
    assert not bool(st.alarm)


def test_add_block_without_inputs_outputs_zero_and_rejects_long_inputs():
    add = add_block("add")
    st = add.reset(add.init(KEY, []), [], ctx())
    assert st.output.tolist() == [0.0]
    with pytest.raises(ShapeError, match="'add'.*length-1"):
        add.init(KEY, [spec(3)])


def test_sign_block_negates_the_last_input_only():
    sg = sign_block("minus")
    st = sg.init(KEY, [spec(1), spec(1)])
    st = sg.reset(st, [arr(5.0), arr(2.0)], ctx())
    assert st.output.tolist() == [-2.0]
    st = sg.step(st, [arr(5.0), arr(-7.0)], ctx(alarm=False, last=True))
    assert st.output.tolist() == [7.0]
    st0 = sg.reset(sg.init(KEY, []), [], ctx())
    assert st0.output.tolist() == [0.0]


def test_squared_norm_block_sums_inner_products():
    sq = squared_norm_block("sq")
    st = sq.init(KEY, [spec(2), spec(1)])
    assert st.output.shape == (1,)
    st = sq.reset(st, [arr(1.0, 2.0), arr(3.0)], ctx())
    assert float(st.output[0]) == pytest.approx(14.0)
    st = sq.step(st, [arr(0.0, 0.0), arr(1.0)], ctx(alarm=False))
    assert float(st.output[0]) == pytest.approx(14.0)


# -- constant (§3.5) ----------------------------------------------------------------------------------

def test_constant_block_outputs_its_value_and_raises_its_alarm_the_intended_behaviour():
    c = constant_block("c", [1.5, -2.0])
    st = c.init(KEY, [])
    assert st.output.dtype == jnp.float32 and st.output.tolist() == [1.5, -2.0]
    assert bool(st.alarm)  # output = alarm = the constant (non-zero -> high), not the original's None/False
    for fn in (lambda s: c.begin_run(s), lambda s: c.reset(s, [], ctx()), lambda s: c.step(s, [], ctx())):
        s2 = fn(st)
        assert s2.output.tolist() == [1.5, -2.0] and bool(s2.alarm)


def test_constant_block_dtypes_alarm_and_index_range():
    zero = constant_block("z", 0.0).init(KEY, [])
    assert zero.output.tolist() == [0.0] and not bool(zero.alarm)
    k = constant_block("k", 1)
    st = k.init(KEY, [])
    assert st.output.dtype == jnp.int32 and st.output.shape == (1,)
    assert k.index_range == (1, 1)
    assert bool(constant_block("q", 3.0, alarm=False).init(KEY, []).alarm) is False
    with pytest.raises(ConfigError, match="'s'"):
        constant_block("s", "abc")


# -- hold state (§3.8) -------------------------------------------------------------------------------

def test_hold_state_block_captures_first_two_entries_at_alarms_only():
    h = hold_state_block("hold")
    st = h.init(KEY, [spec(4)])
    assert st.output.shape == (2,)
    st = h.reset(st, [arr(1, 2, 3, 4)], ctx(alarm=False))
    assert st.output.tolist() == [1, 2]
    st = h.step(st, [arr(5, 6, 7, 8)], ctx(alarm=False))  # runs every cycle, holds without an alarm
    assert st.output.tolist() == [1, 2] and st.current.tolist() == [5, 6]
    st = h.step(st, [arr(9, 10, 11, 12)], ctx(alarm=False, last=True))  # env last is no alarm here
    assert st.output.tolist() == [1, 2]
    st = h.step(st, [arr(13, 14, 0, 0)], ctx(alarm=True))
    assert st.output.tolist() == [13, 14]


def test_hold_state_block_concatenates_inputs_and_checks_sizes():
    h = hold_state_block("hold", n=3)
    st = h.init(KEY, [spec(2), spec(2)])
    st = h.reset(st, [arr(1, 2), arr(3, 4)], ctx())
    assert st.output.tolist() == [1, 2, 3]
    with pytest.raises(ShapeError, match="'hold'"):
        h.init(KEY, [spec(2)])
    with pytest.raises(ConfigError):
        hold_state_block("bad", n=0)


# -- discretisation (§3.9, §9.1) ---------------------------------------------------------------------

def test_discretization_block_indexes_first_dimension_fastest():
    d = discretization_block("d", [0.0, 0.0], [10.0, 20.0], [5, 4])
    st = d.init(KEY, [spec(3)])
    assert st.output.dtype == jnp.int32 and st.output.shape == (1,)
    assert d.index_range == (-1, 19)
    cases = [((0.0, 0.0), 0), ((2.0, 0.0), 1), ((9.99, 0.0), 4), ((0.0, 5.0), 5), ((9.9, 19.9), 19),
             ((4.5, 12.0), 2 + 5 * 2)]
    for (x, y), want in cases:
        st = d.reset(st, [arr(x, y, 123.0)], ctx())  # the third component is ignored
        assert int(st.output[0]) == want, (x, y)


def test_discretization_block_out_of_range_and_acceptance():
    d = discretization_block("d", 0.0, 1.0, 4)  # scalars: the tiling covers every input component
    st = d.init(KEY, [spec(1)])
    st = d.reset(st, [arr(1.0)], ctx())  # the upper end is excluded
    assert int(st.output[0]) == OUT_OF_RANGE == -1
    st = d.reset(st, [arr(-0.01)], ctx())
    assert int(st.output[0]) == -1
    st = d.step(st, [arr(0.3)], ctx(alarm=False))  # not accepted
    assert int(st.output[0]) == -1
    st = d.step(st, [arr(0.3)], ctx(alarm=True))
    assert int(st.output[0]) == 1
    d2 = discretization_block("d2", 0.0, 1.0, 4, out_of_range=0)
    st2 = d2.reset(d2.init(KEY, [spec(1)]), [arr(7.0)], ctx())
    assert int(st2.output[0]) == 0


def test_discretization_block_rejects_bad_settings():
    with pytest.raises(ConfigError, match="'d'"):
        discretization_block("d", [0, 0], [1, 1, 1], 3)
    with pytest.raises(ConfigError, match="n_tiles"):
        discretization_block("d", 0, 1, 0)
    d = discretization_block("d", [0, 0, 0], [1, 1, 1], 2)
    with pytest.raises(ShapeError, match="3 dimension"):
        d.init(KEY, [spec(2)])
    with pytest.raises(ConfigError, match="exceed"):
        discretization_block("d", [1.0], [0.0], 2)


def test_basic_blocks_are_jittable_and_vmappable():
    d = discretization_block("d", -1.0, 1.0, 2)
    st = d.init(KEY, [spec(1)])
    xs = jnp.array([[-0.5], [0.5], [3.0]], jnp.float32)
    out = jax.jit(jax.vmap(lambda x: d.reset(st, [x], ctx()).output))(xs)
    np.testing.assert_array_equal(np.asarray(out)[:, 0], [0, 1, -1])


def test_discretization_block_is_exact_on_tile_boundaries_under_jit():
    d = discretization_block("d", [0.0], [100.0], [10])
    st = d.init(KEY, [spec(1)])
    xs = jnp.arange(100, dtype=jnp.float32)[:, None]
    jitted = jax.jit(jax.vmap(lambda v: d.reset(st, [v], ctx()).output[0]))(xs)
    eager = [int(d.reset(st, [v], ctx()).output[0]) for v in xs[::7]]
    np.testing.assert_array_equal(np.asarray(jitted), np.arange(100) // 10)
    assert eager == [int(v) // 10 for v in np.arange(100)[::7]]
