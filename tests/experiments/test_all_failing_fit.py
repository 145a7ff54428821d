"""Why the thesis preset computes in float64: a batch in which every episode fails carries no
information, and only float64 turns it into a (nearly) zero step.

Every failing flat episode has J = -100 in exact arithmetic. In float32 the baseline-corrected
returns of such a batch are rounding noise (~1e-5), which the adaptive step (its lambda floored at
1e-8) normalises into a full-length step; in float64 they are ~1e-14 and the step stays ~1e-5.
"""
import numpy as np
import pytest

from hrljax import Runner, compile_diagram
from hrljax.experiments.flat import flat


def _first_fit(precision):
    """Mean J of each lane's first 10 episodes and how far its one fit moved the distribution's mean."""
    exp = flat("pgpe", "small", n_episodes_per_fit=10, precision=precision)
    runner = Runner(compile_diagram(exp.diagram, exp.env, precision=precision), n_experiments=4, seed=0)
    state = runner.init()
    before = np.asarray(state.blocks["agent"].core.learner.rho.mu)
    state, metrics = runner.learn(state, 10)
    assert np.all(np.asarray(state.blocks["agent"].core.n_fits) == 1)
    step = np.linalg.norm(np.asarray(state.blocks["agent"].core.learner.rho.mu) - before, axis=1)
    return np.asarray(metrics.J, float), step


@pytest.mark.parametrize("precision, tol, check", [
    ("float64", 1e-9, lambda step: step < 1e-4),
    ("float32", 1e-4, lambda step: step > 0.1),
])
def test_an_all_failing_batch_moves_pgpe_only_in_float32(precision, tol, check, request):
    if precision == "float64":
        request.getfixturevalue("x64")
    J, step = _first_fit(precision)
    failed = np.abs(J + 100.0) < tol  # every episode of the batch left the map (J > -100 otherwise)
    assert failed.sum() >= 2, J
    assert np.all(check(step[failed])), (precision, J, step)
