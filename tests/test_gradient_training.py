"""Gradient training (hrljax.gradient_training): one step is the optimiser's step up the rollout's gradient."""
import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from hrljax import Runner, compile_diagram, learned_params
from hrljax.errors import ConfigError
from hrljax.gradient_training import gradient_trainer
from hrljax.parameters import with_learned
from tests.probes import line_env, line_pilot

GAMMA = 0.9


def _dreturn(theta):
    """d/dtheta of the line's return with the episode's end held: sum_{t<N} gamma^t (t+1)."""
    n = int(np.floor(1 / theta)) + 1
    return sum(GAMMA**t * (t + 1) for t in range(n))


@pytest.fixture(scope="module")
def line(request):
    before = jax.config.jax_enable_x64
    jax.config.update("jax_enable_x64", True)
    dg = line_pilot(0.3, GAMMA)
    compiled = compile_diagram(dg, line_env(GAMMA), precision="float64")
    runner = Runner(compiled, n_experiments=3, seed=0)
    state = with_learned(runner.init(), dg, "pilot", jnp.array([[0.3], [0.45], [0.15]]))
    yield dg, compiled, state
    jax.config.update("jax_enable_x64", before)


def test_one_sgd_step_moves_each_lane_up_its_own_gradient(line):
    dg, compiled, state = line
    lr = 0.01
    trainer = gradient_trainer(compiled, ["pilot"], optax.sgd(lr), "env", episodes=2, cycles=20)
    opt = trainer.init(state)
    new, opt, info = trainer.step(state, opt)
    thetas = [0.3, 0.45, 0.15]
    grads = [_dreturn(t) for t in thetas]
    np.testing.assert_allclose(learned_params(new, dg, "pilot")[:, 0], [t + lr * g for t, g in zip(thetas, grads)],
                               rtol=1e-12)
    np.testing.assert_allclose(info.grad_norm, grads, rtol=1e-12)
    n = [int(np.floor(1 / t)) + 1 for t in thetas]
    assert np.asarray(info.env_steps).tolist() == [2 * k for k in n]  # two episodes each
    expected = [sum(GAMMA**s * (s + 1) * t for s in range(k)) for t, k in zip(thetas, n)]
    np.testing.assert_allclose(info.objective, expected, rtol=1e-12)
    assert not np.array_equal(np.asarray(new.key), np.asarray(state.key))  # the rollout's key came off the lane's


def test_the_block_objective_and_a_function_of_the_rollout_agree(line):
    dg, compiled, state = line
    by_name = gradient_trainer(compiled, ["pilot"], optax.sgd(0.01), "pilot", episodes=1, cycles=20)
    by_fn = gradient_trainer(compiled, ["pilot"], optax.sgd(0.01), lambda r: jnp.mean(r.block_return["pilot"]),
                             episodes=1, cycles=20)
    a = by_name.step(state, by_name.init(state))[0]
    b = by_fn.step(state, by_fn.init(state))[0]
    np.testing.assert_array_equal(learned_params(a, dg, "pilot"), learned_params(b, dg, "pilot"))


def test_gradient_trainer_errors_name_the_argument(line):
    _, compiled, _ = line
    with pytest.raises(ConfigError, match="'nope' is not a block"):
        gradient_trainer(compiled, ["nope"], optax.sgd(0.1))
    with pytest.raises(ConfigError, match="objective 'nope'"):
        gradient_trainer(compiled, ["pilot"], optax.sgd(0.1), objective="nope")
    with pytest.raises(ConfigError, match="at least one block"):
        gradient_trainer(compiled, [], optax.sgd(0.1))
