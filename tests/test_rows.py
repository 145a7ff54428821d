"""Row writes (hrljax.rows) and the XLA flag that makes whole loops one function (hrljax._xla_flags)."""
import os
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from hrljax import _xla_flags
from hrljax.rows import LaneRows, _add_rows_loop, _set_row_loop, _update, add_rows, read_rows, set_row, set_rows, whole

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _data():
    k1, k2 = jax.random.split(jax.random.PRNGKey(3))
    buf = jax.random.normal(k1, (3, 5, 4))  # [lanes, capacity, width]
    rows = jax.random.normal(k2, (3, 4))
    return buf, rows


def test_a_lane_view_reads_the_lanes_rows():
    buf, _ = _data()
    read = jax.jit(lambda b, lane, start: read_rows(LaneRows(b, lane), start, 2))
    for lane in range(3):
        for start in (0, 2, 3):
            np.testing.assert_array_equal(read(buf, lane, start), buf[lane, start:start + 2])
        np.testing.assert_array_equal(whole(LaneRows(buf, jnp.int32(lane))), buf[lane])
    np.testing.assert_array_equal(read_rows(buf[1], 3, 2), buf[1, 3:5])  # a plain array: its own rows
    plain = buf[1]
    assert whole(plain) is plain


@pytest.mark.parametrize("i", [0, 3, 4, 5, 7])
def test_set_row_is_a_dropping_scatter(i):
    buf, rows = _data()
    want = buf[0].at[i].set(rows[0], mode="drop")
    assert np.array_equal(set_row(buf[0], i, rows[0]), want)
    assert np.array_equal(_set_row_loop(buf[0], jnp.int32(i), rows[0]), want)


def test_set_row_under_vmap_writes_each_lane_its_own_row():
    buf, rows = _data()
    idx = jnp.array([0, 5, 2], jnp.int32)  # lane 1: out of range, unchanged
    want = jax.vmap(lambda b, i, r: b.at[i].set(r, mode="drop"))(buf, idx, rows)
    for fn in (set_row, _set_row_loop):
        got = jax.jit(jax.vmap(fn))(buf, idx, rows)
        assert np.array_equal(got, want)
    assert np.array_equal(want[1], buf[1])
    # an unbatched buffer with batched rows: one copy per lane
    got = jax.vmap(_set_row_loop, in_axes=(None, 0, 0))(buf[0], idx, rows)
    assert np.array_equal(got, jax.vmap(lambda i, r: buf[0].at[i].set(r, mode="drop"))(idx, rows))


def test_add_rows_accumulates_duplicates_in_order_like_scatter_add():
    k1, k2 = jax.random.split(jax.random.PRNGKey(5))
    table = jax.random.normal(k1, (2, 6, 3))
    values = 1e3 * jax.random.normal(k2, (2, 9, 3))  # large values: the order of the sums shows in the bits
    idx = jnp.array([[0, 1, 1, 5, 6, 1, 0, 2, 2], [3, 3, 3, 6, 4, 9, 0, 5, 3]], jnp.int32)
    want = jax.vmap(lambda t, i, v: t.at[i].add(v, mode="drop"))(table, idx, values)
    for fn in (add_rows, _add_rows_loop):
        assert np.array_equal(jax.jit(fn)(table[0], idx[0], values[0]), want[0])
        assert np.array_equal(jax.jit(jax.vmap(fn))(table, idx, values), want)
    # linear in the table and the values: reverse-mode autodiff goes through it
    grad = jax.grad(lambda v: jnp.sum(add_rows(table[0], idx[0], v) ** 2))(values[0])
    ok = (idx[0] < table.shape[1])[:, None]
    np.testing.assert_allclose(grad, jnp.where(ok, 2 * want[0][jnp.clip(idx[0], 0, 5)], 0.0), rtol=1e-6)


def test_set_rows_writes_multi_index_rows_and_drops_out_of_range_ones():
    buf = jnp.arange(2 * 3 * 4 * 2, dtype=jnp.float32).reshape(2, 3, 4, 2)
    values = -jnp.arange(4 * 2, dtype=jnp.float32).reshape(4, 2)
    index = (jnp.array([0, 1, 2, 1]), jnp.array([2, 0, 1, 3]), jnp.array([3, 3, 0, 1]))  # row 2: first index out
    want = buf.at[index].set(values, mode="drop")
    assert np.array_equal(set_rows(buf, index, values), want)
    loop = jax.lax.fori_loop(0, 4, lambda k, b: _update(b, tuple(i[k] for i in index), values[k], add=False), buf)
    assert np.array_equal(loop, want)
    assert np.array_equal(set_rows(buf, (1, index[1], index[2]), values),
                          buf.at[(jnp.ones(4, jnp.int32), index[1], index[2])].set(values, mode="drop"))


def test_flag_respects_the_users_setting(monkeypatch):
    monkeypatch.setenv("XLA_FLAGS", f"--xla_backend_extra_options={_xla_flags.OPTION}=1024")
    assert _xla_flags.configure() is False  # theirs, and too small to hoist hrljax's loops
    assert os.environ["XLA_FLAGS"].endswith("=1024")
    monkeypatch.setenv("XLA_FLAGS", f"--xla_backend_extra_options={_xla_flags.OPTION}={_xla_flags.THRESHOLD}")
    assert _xla_flags.configure() is True
    monkeypatch.setenv("XLA_FLAGS", "--xla_backend_extra_options=something_else=1")
    assert _xla_flags.configure() is False
    assert os.environ["XLA_FLAGS"] == "--xla_backend_extra_options=something_else=1"
    monkeypatch.setenv("XLA_FLAGS", "")
    assert _xla_flags.configure() is False  # this process's backend runs already: too late
    assert os.environ["XLA_FLAGS"] == ""


@pytest.mark.parametrize("opt_out", [False, True])
def test_importing_hrljax_sets_the_flag_before_the_backend_starts(opt_out):
    env = {k: v for k, v in os.environ.items() if k not in ("XLA_FLAGS", "HRLJAX_XLA_FLAGS")}
    if opt_out:
        env["HRLJAX_XLA_FLAGS"] = "0"
    code = "import os, hrljax; print(hrljax._xla_flags.HOISTED_LOOPS, os.environ.get('XLA_FLAGS', ''))"
    out = subprocess.run([sys.executable, "-c", code], env=env, cwd=ROOT, capture_output=True, text=True, check=True)
    hoisted, _, flags = out.stdout.strip().partition(" ")
    assert hoisted == str(not opt_out)
    assert (_xla_flags.OPTION in flags) == (not opt_out)


def test_compile_options_drop_ynnpack_fusions_only_when_loops_are_hoisted(monkeypatch):
    assert _xla_flags._known("xla_cpu_experimental_ynn_fusion_type", "")
    assert not _xla_flags._known("xla_cpu_no_such_option", "")
    monkeypatch.setattr(_xla_flags, "HOISTED_LOOPS", True)
    assert _xla_flags.compile_options() == _xla_flags.NO_YNN_FUSIONS
    monkeypatch.setattr(_xla_flags, "HOISTED_LOOPS", False)
    assert _xla_flags.compile_options() == {}
    # a reduction over 300 values: a YNNPACK fusion by default, which a hoisted loop cannot hold
    f = lambda x: jax.lax.fori_loop(0, 3, lambda k, y: y + jnp.sum(y, axis=0)[None, :] * 1e-9, x)  # noqa: E731
    x = jnp.ones((20, 300))
    text = jax.jit(f, compiler_options=_xla_flags.NO_YNN_FUSIONS).lower(x).compile().as_text()
    assert "__ynn_fusion" not in text
