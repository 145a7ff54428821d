"""gymnax environments as hrljax environments (hrljax.envs.from_gymnax): the same trajectory as
gymnax's own raw ``step_env`` loop, inside a compiled, vmapped diagram too (absorbing = gymnax's
``terminated``, the time limit left to the runner's horizon, gymnax's auto-reset bypassed), in the
precision policy's dtypes, and build-time errors in words."""
import os
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

gymnax = pytest.importorskip("gymnax")

from hrljax import Diagram, Recording, Runner, compile_diagram  # noqa: E402
from hrljax.blocks import function_block  # noqa: E402
from hrljax.envs import from_gymnax  # noqa: E402
from hrljax.envs import gymnax_env  # noqa: E402
from hrljax.errors import ActionShapeError, EnvContractError  # noqa: E402
from hrljax.precision import index_dtype, real_dtype, use  # noqa: E402

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
STEPS = 250  # past Pendulum's time limit of 200, where gymnax's own step would have reset


def torques(n):
    """``[n, 1]`` float32 torques, the same numbers whatever JAX's x64 mode (numpy computes them)."""
    return jnp.asarray((1.5 * np.sin(0.1 * np.arange(n)))[:, None].astype(np.float32))


def adapter_rollout(env, key, actions):
    """``env.reset`` then ``env.step`` with ``actions`` (a lax.scan), keys split as gymnax_rollout's."""
    params = gymnax_env.to_policy_dtypes(env.default_params)
    obs, state = env.reset(key, params)

    def body(s, xs):
        k, a = xs
        o, s, r, d = env.step(k, s, a, params)
        return s, (o, r, d, s)

    keys = jax.random.split(jax.random.fold_in(key, 1), actions.shape[0])
    return obs, jax.lax.scan(body, state, (keys, actions))[1]


def gymnax_rollout(gx_env, gx_params, key, actions, scalar=False):
    """gymnax's own loop: ``reset_env`` then ``step_env`` (no auto-reset, no time limit applied)."""
    obs, state = gx_env.reset_env(key, gx_params)

    def body(s, xs):
        k, a = xs
        o, s, r, d, _ = gx_env.step_env(k, s, a[0] if scalar else a, gx_params)
        return s, (o, r, d, s)

    keys = jax.random.split(jax.random.fold_in(key, 1), actions.shape[0])
    return obs, jax.lax.scan(body, state, (keys, actions))[1]


@pytest.fixture(scope="module")
def pendulum_x64_off():
    """Pendulum's adapter and gymnax trajectories with x64 off (module scope: before any x64 test)."""
    env = from_gymnax("Pendulum-v1", gamma=0.9)
    gx_env, gx_params = gymnax.make("Pendulum-v1")
    key = jax.random.PRNGKey(7)
    return (env, jax.jit(lambda k: adapter_rollout(env, k, torques(STEPS)))(key),
            jax.jit(lambda k: gymnax_rollout(gx_env, gx_params, k, torques(STEPS)))(key))


def _bits_equal(a, b):
    for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


def test_pendulum_declaration():
    env = from_gymnax("Pendulum-v1", gamma=0.9)
    assert (env.name, env.obs_shape, env.action_shape, env.action_kind) == ("gymnax/Pendulum-v1", (3,), (1,), "real")
    assert env.horizon == 200 and env.gamma == 0.9  # horizon = params.max_steps_in_episode, gamma an argument
    assert isinstance(env.default_params.max_speed, np.ndarray) and env.default_params.max_speed.dtype == np.float64
    assert from_gymnax("Pendulum-v1", horizon=50).horizon == 50


def test_pendulum_same_trajectory_as_gymnax_step_env_past_its_time_limit(pendulum_x64_off):
    env, (obs0, (obs, r, d, states)), (g_obs0, (g_obs, g_r, g_d, g_states)) = pendulum_x64_off
    np.testing.assert_array_equal(np.asarray(obs0), np.asarray(g_obs0))
    np.testing.assert_array_equal(np.asarray(obs), np.asarray(g_obs))
    np.testing.assert_array_equal(np.asarray(r), np.asarray(g_r))
    np.testing.assert_array_equal(np.asarray(states.theta), np.asarray(g_states.theta))
    np.testing.assert_array_equal(np.asarray(states.time), np.arange(1, STEPS + 1))  # gymnax's clock runs on
    assert obs.dtype == jnp.float32 and r.dtype == jnp.float32 and d.dtype == jnp.bool_
    assert not np.asarray(d).any()  # absorbing: the pendulum never terminates; 200 is a time limit, not absorbing
    # gymnax's own auto-resetting step starts a new episode after 200 steps; the adapter does not
    gx_env, gx_params = gymnax.make("Pendulum-v1")
    s = g_states
    state199 = jax.tree_util.tree_map(lambda x: x[198], s)
    o_auto, _, _, _, truncated, _ = gx_env.step(jax.random.PRNGKey(3), state199, torques(STEPS)[199], gx_params)
    assert bool(truncated) and not np.allclose(np.asarray(o_auto), np.asarray(obs[199]))


def test_float32_gives_the_same_bits_with_x64_on(pendulum_x64_off, x64):
    env, (obs0, (obs, r, _, states)), _ = pendulum_x64_off
    obs0_64, (obs_64, r_64, _, states_64) = jax.jit(lambda k: adapter_rollout(env, k, torques(STEPS)))(
        jax.random.PRNGKey(7))
    assert obs_64.dtype == jnp.float32 and states_64.time.dtype == jnp.int32
    np.testing.assert_array_equal(np.asarray(obs0_64), np.asarray(obs0))
    np.testing.assert_array_equal(np.asarray(obs_64), np.asarray(obs))
    np.testing.assert_array_equal(np.asarray(r_64), np.asarray(r))


def test_float64_runs_gymnax_in_float64(x64):
    env = from_gymnax("Pendulum-v1")
    gx_env, gx_params = gymnax.make("Pendulum-v1")
    key = jax.random.PRNGKey(7)
    actions = torques(40).astype(jnp.float64)
    with use("float64"):
        obs0, (obs, r, d, states) = jax.jit(lambda k: adapter_rollout(env, k, actions))(key)
        assert real_dtype() == np.float64 and index_dtype() == np.int64
    assert obs.dtype == jnp.float64 and r.dtype == jnp.float64 and states.theta.dtype == jnp.float64
    assert states.time.dtype == jnp.int64
    g_obs0, (g_obs, g_r, _, _) = jax.jit(lambda k: gymnax_rollout(gx_env, gx_params, k, actions))(key)
    assert g_obs.dtype == jnp.float64
    np.testing.assert_array_equal(np.asarray(obs0), np.asarray(g_obs0))
    np.testing.assert_array_equal(np.asarray(obs), np.asarray(g_obs))
    np.testing.assert_array_equal(np.asarray(r), np.asarray(g_r))


def test_pendulum_in_a_vmapped_diagram_follows_gymnax_past_its_time_limit():
    """Constant torque 0.3 from each experiment's own start, time limit 30, horizon 60: the recorded
    observations and J are those of gymnax's step_env loop from that start for all 60 steps (theta
    recovered from cos/sin: to 1e-4), with no reset at step 30."""
    gx_env, gx_params = gymnax.make("Pendulum-v1")
    gx_params = gx_params.replace(max_steps_in_episode=30)
    env = from_gymnax(gx_env, gx_params, gamma=0.95, horizon=60)
    dg = Diagram("constant-torque")
    dg.add(function_block("u", lambda s: jnp.full((1,), 0.3, s.dtype)), inputs=["state"])
    n = 3
    runner = Runner(compile_diagram(dg, env), n_experiments=n, seed=2,
                    record=Recording(trajectory_experiments=tuple(range(n)), trajectory_episodes=1,
                                     trajectory_every=1, trajectory_max_steps=60))
    _, m = runner.evaluate(runner.init(), 1)
    np.testing.assert_array_equal(np.asarray(m.L), 60.0)  # the horizon, no absorbing
    traj = np.asarray(m.trajectories)[:, 0]  # [experiments, 61, 3]
    gx_state = gx_env.reset_env(jax.random.PRNGKey(0), gx_params)[1]
    for i in range(n):
        start = gx_state.replace(theta=jnp.arctan2(traj[i, 0, 1], traj[i, 0, 0]), theta_dot=jnp.float32(traj[i, 0, 2]))

        def body(s, _):
            o, s, r, _, _ = gx_env.step_env(jax.random.PRNGKey(0), s, jnp.full((1,), 0.3, jnp.float32), gx_params)
            return s, (o, r)

        _, (o, r) = jax.lax.scan(body, start, None, length=60)
        np.testing.assert_allclose(traj[i, 1:], np.asarray(o), atol=1e-4)
        J = float(np.sum(0.95 ** np.arange(60) * np.asarray(r, float)))
        np.testing.assert_allclose(float(m.J[i]), J, rtol=1e-4)
    assert len({float(j) for j in np.asarray(m.J)}) == n  # each experiment its own start


def cartpole_diagram(policy):
    dg = Diagram("cartpole")
    dg.add(function_block("push", lambda s: policy(s).astype(index_dtype())[None]), inputs=["state"])
    return dg


def cartpole_reference(obs0, policy, steps, params):
    """gymnax's step_env loop from the state ``obs0`` (CartPole observes its whole state) with the
    actions ``policy(obs)``; returns the observations, rewards and terminated flags."""
    gx_env, _ = gymnax.make("CartPole-v1")
    state = gx_env.reset_env(jax.random.PRNGKey(0), params)[1]
    state = state.replace(x=obs0[0], x_dot=obs0[1], theta=obs0[2], theta_dot=obs0[3])

    def body(c, _):
        s, o = c
        o, s, r, d, _ = gx_env.step_env(jax.random.PRNGKey(0), s, policy(o).astype(jnp.int32), params)
        return (s, o), (o, r, d)

    return jax.lax.scan(body, (state, jnp.asarray(obs0)), None, length=steps)[1]


def test_cartpole_discrete_in_a_diagram_same_trajectory_as_gymnax():
    """Discrete actions (action_kind "index"); absorbing = gymnax's terminated: always pushing right,
    the pole falls well before the horizon, and the episode ends on the very step gymnax says."""
    gx_env, gx_params = gymnax.make("CartPole-v1")
    env = from_gymnax(gx_env, gx_params, gamma=1.0, horizon=40)
    assert (env.action_kind, env.action_shape, env.obs_shape, env.horizon) == ("index", (1,), (4,), 40)
    policy = lambda o: o[0] < 100.0  # noqa: E731 - push right (1), as a function of the observation
    runner = Runner(compile_diagram(cartpole_diagram(policy), env), n_experiments=3, seed=5,
                    record=Recording(trajectory_experiments=(0, 1, 2), trajectory_episodes=1, trajectory_every=1,
                                     trajectory_max_steps=40))
    _, m = runner.evaluate(runner.init(), 1)
    traj = np.asarray(m.trajectories)[:, 0]
    for i in range(3):
        o, r, d = (np.asarray(x) for x in cartpole_reference(jnp.asarray(traj[i, 0]), policy, 40, gx_params))
        assert d.any()
        length = int(np.argmax(d)) + 1
        assert int(m.L[i]) == length < 20
        np.testing.assert_array_equal(traj[i, 1:length + 1], o[:length])  # bit for bit
        assert np.isnan(traj[i, length + 1:]).all()
        assert float(m.J[i]) == float(np.sum(r[:length]))


def test_cartpole_refuses_a_real_action():
    env = from_gymnax("CartPole-v1")
    dg = Diagram("real-push")
    dg.add(function_block("push", lambda s: s[:1]), inputs=["state"])
    with pytest.raises(ActionShapeError, match="index"):
        compile_diagram(dg, env)


def test_build_time_errors_in_words():
    with pytest.raises(ValueError, match="unknown gymnax environment id 'Pendulum-v9'.*registered_envs"):
        from_gymnax("Pendulum-v9")
    with pytest.raises(TypeError, match="env_or_id must be a gymnax environment id"):
        from_gymnax(42)
    with pytest.raises(EnvContractError, match="gamma must be a real number in \\[0, 1\\]"):
        from_gymnax("Pendulum-v1", gamma=1.5)
    with pytest.raises(EnvContractError, match="horizon must be a positive int"):
        from_gymnax("Pendulum-v1", horizon=0)
    from gymnax.environments import spaces
    from gymnax.environments.classic_control.pendulum import Pendulum

    class TupleActions(Pendulum):
        def action_space(self, params=None):
            return spaces.Tuple([spaces.Discrete(2), spaces.Discrete(3)])

    with pytest.raises(EnvContractError, match="action space is a Tuple; from_gymnax takes a Discrete .* or a Box"):
        from_gymnax(TupleActions())

    class WrongSpace(Pendulum):
        def observation_space(self, params):
            return spaces.Box(-1.0, 1.0, (4,), jnp.float32)

    with pytest.raises(EnvContractError, match="observation of shape \\(3,\\), but its observation_space declares "
                                               "shape \\(4,\\)"):
        from_gymnax(WrongSpace())

    class WrongActionShape(Pendulum):
        def step_env(self, key, state, action, params):
            return super().step_env(key, state, jnp.reshape(action, (2,)), params)

    with pytest.raises(EnvContractError, match="gymnax/Pendulum-v1.*step raised"):
        from_gymnax(WrongActionShape())


def test_import_error_says_what_to_install(monkeypatch):
    monkeypatch.setitem(sys.modules, "gymnax", None)  # ``import gymnax`` now raises ImportError
    with pytest.raises(ImportError, match=r"needs the optional package gymnax.*pip install 'hrljax\[gymnax\]'"):
        from_gymnax("Pendulum-v1")


def test_importing_hrljax_does_not_import_gymnax():
    probe = ("import sys, hrljax, hrljax.envs, hrljax.experiments.pendulum, hrljax.experiments.pendulum_cli; "
             "print('gymnax' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", probe], cwd=ROOT, capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"
