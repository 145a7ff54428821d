"""A tiny campaign on every available accelerator backend (skipped where there is none)."""
import jax
import numpy as np
import pytest

from hrljax import Runner, compile_diagram
from hrljax._xla_flags import compile_options
from hrljax.experiments import experiment
from hrljax.protocol import run_protocol


def _devices(platform):
    try:
        return jax.devices(platform)
    except RuntimeError:  # no such backend in this process
        return []


def test_cpu_only_options_stay_on_cpu():
    assert compile_options("gpu") == {} and compile_options("tpu") == {}


@pytest.mark.parametrize("platform", ["gpu", "tpu"])
def test_a_tiny_campaign_runs_unchanged_on_an_accelerator(platform):
    devices = _devices(platform)
    if not devices:
        pytest.skip(f"no {platform} in this process")
    exp = experiment("h-pgpe", "small", precision="float32")
    compiled = compile_diagram(exp.diagram, exp.env, precision="float32")
    runs = {}
    for where in ("cpu", platform):
        runner = Runner(compiled, 4, devices=jax.devices(where)[:1])
        runs[where] = run_protocol(compiled, n_experiments=4, epochs=1, learn_episodes=3, eval_episodes=2,
                                   runner=runner, progress=False)
    acc = runs[platform]
    assert acc.J.shape == (4, 2) and np.isfinite(acc.J).all() and acc.lane_steps > 0
    # the same keys: before any learning the episodes are about as long as on CPU (rounding may differ)
    assert abs(acc.L[:, 0].mean() - runs["cpu"].L[:, 0].mean()) <= 0.1 * runs["cpu"].L[:, 0].mean()
