"""The flat pendulum baseline (hrljax.experiments.pendulum, agent "flat"): one PGPE controller over
the same features on gymnax's Pendulum-v1, learning within a few epochs through the protocol."""
import numpy as np
import pytest

pytest.importorskip("gymnax")

from hrljax import learned_params  # noqa: E402
from hrljax.experiments.pendulum import pendulum_experiment  # noqa: E402
from hrljax.experiments.protocol import run_protocol  # noqa: E402


def test_flat_agent_learns():
    exp = pendulum_experiment("flat", learn_episodes=20, eval_episodes=4)
    assert exp.diagram.order()[-1] == "agent" and exp.env.name == "gymnax/Pendulum-v1"
    res = run_protocol(exp, n_experiments=8, epochs=3, seed=1, progress=False)
    assert res.J.shape == (8, 4) and not res.diverged.any()
    np.testing.assert_array_equal(res.L, 200.0)
    assert res.J[:, -1].mean() > res.J[:, 0].mean() + 30.0  # -651 -> -591 with these seeds
    assert learned_params(res.state, exp.diagram, "agent").mu.shape == (8, 3)


def test_unknown_agent_and_guard_refused():
    with pytest.raises(ValueError, match="unknown pendulum agent 'pid'"):
        pendulum_experiment("pid")
    with pytest.raises(ValueError, match="balance_angle must lie in \\(0, pi\\)"):
        pendulum_experiment(balance_angle=4.0)
