"""The precision policy: one place decides the dtypes, x64 is never switched on silently, a float32
run gives the same bits with x64 on or off, and every leaf of a compiled diagram takes its dtype
from the policy."""
from __future__ import annotations

import pathlib
import re
import threading

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from hrljax import Runner, compile_diagram, precision
from hrljax.errors import PrecisionError
from hrljax.experiments.catalog import experiment

LIBRARY = pathlib.Path(__file__).resolve().parents[1] / "hrljax"
DTYPE_LITERAL = re.compile(r"\b(?:jnp|np|numpy|jax\.numpy)\.(?:float16|bfloat16|float32|float64|int8|int16|int32|int64)\b"
                           r"|dtype\s*=\s*[\"'](?:float|int|bfloat)\d+[\"']")


def test_no_dtype_literals_outside_the_policy():
    offenders = []
    for path in sorted(LIBRARY.rglob("*.py")):
        if path.name == "precision.py":
            continue
        for n, line in enumerate(path.read_text().splitlines(), 1):
            if DTYPE_LITERAL.search(line.split("#")[0]):
                offenders.append(f"{path.relative_to(LIBRARY.parent)}:{n}: {line.strip()}")
    assert not offenders, "dtype literals belong in hrljax/precision.py:\n" + "\n".join(offenders)


def test_unknown_precision_is_refused_in_words():
    exp = experiment("h-pgpe", "small")
    with pytest.raises(PrecisionError, match="unknown precision 'float16'"):
        compile_diagram(exp.diagram, exp.env, precision="float16")


@pytest.mark.parametrize("name", ["float64", "mixed"])
def test_64_bit_precision_needs_x64_and_says_how(name):
    assert not jax.config.jax_enable_x64  # the library never switches it on
    exp = experiment("h-pgpe", "small")
    with pytest.raises(PrecisionError, match=re.escape('jax.config.update("jax_enable_x64", True)')):
        compile_diagram(exp.diagram, exp.env, precision=name)


def _run_short(compiled, n=3):
    """A short learning run's ``(state, metrics)`` on the host."""
    runner = Runner(compiled, n_experiments=n, seed=4)
    return jax.tree_util.tree_map(np.asarray, runner.learn(runner.init(), 12))


def _shapes_short(compiled, n=2):
    """The ``(state, learned, evaluated)`` a learning then an evaluation run would return, traced only
    (``jax.eval_shape``: the dtypes of the compiled programs' outputs, without compiling them)."""
    runner = Runner(compiled, n_experiments=n, seed=4)
    state, learned = jax.eval_shape(runner._learn, runner.init(), runner._count(12))
    _, evaluated = jax.eval_shape(runner._evaluate, state, runner._count(3))
    return state, learned, evaluated


def _leaf_dtypes(tree):
    return {jax.tree_util.keystr(k): np.dtype(x.dtype) for k, x in jax.tree_util.tree_leaves_with_path(tree)}


@pytest.fixture(scope="module")
def float32_run():
    exp = experiment("h-pgpe", "small")
    return _run_short(compile_diagram(exp.diagram, exp.env, precision="float32"))


def test_float32_gives_the_same_bits_with_x64_on(float32_run, x64):
    exp = experiment("h-pgpe", "small")  # built with x64 on: no dtype may come from the flag
    again = _run_short(compile_diagram(exp.diagram, exp.env, precision="float32"))
    assert _leaf_dtypes(again) == _leaf_dtypes(float32_run)
    for a, b in zip(jax.tree_util.tree_leaves(again), jax.tree_util.tree_leaves(float32_run)):
        np.testing.assert_array_equal(a, b)


def test_every_leaf_takes_its_dtype_from_the_policy(x64):
    exp = experiment("h-pgpe", "small")
    runs = {}
    for name in ("float64", "mixed"):
        compiled = compile_diagram(exp.diagram, exp.env, precision=name)
        assert compiled.precision is precision.get_precision(name)
        runs[name] = _shapes_short(compiled)
    state, learned, evaluated = runs["float64"]
    kinds = {np.dtype(x.dtype) for x in jax.tree_util.tree_leaves((state, learned, evaluated))}
    assert kinds <= {np.dtype("float64"), np.dtype("int64"), np.dtype("uint32"), np.dtype("bool")}, kinds
    assert evaluated.J.dtype == np.float64
    state, learned, evaluated = runs["mixed"]
    assert state.env.pos.dtype == np.float32 and state.blocks["state"].output.dtype == np.float32
    assert state.blocks["low"].core.learner.rho.mu.dtype == np.float64
    assert state.blocks["low"].data[0].dtype == np.float32  # step rows: real
    assert state.blocks["high"].data[1].dtype == np.float64  # episode returns: compute
    assert state.t.dtype == np.int32 and learned.J.dtype == np.float64


def test_compiled_functions_trace_in_their_precision_in_any_thread(x64):
    exp = experiment("h-pgpe", "small")
    compiled = compile_diagram(exp.diagram, exp.env, precision="float64")
    out = {}
    thread = threading.Thread(target=lambda: out.update(lane=jax.eval_shape(compiled.init, jax.random.PRNGKey(0))))
    thread.start()
    thread.join()
    assert out["lane"].env.pos.dtype == jnp.float64 and out["lane"].t.dtype == jnp.int64
    assert precision.current() is precision.FLOAT32  # the scope ended with the call
