"""evosax strategies as learners (hrljax.learners.evosax_strategy): the learner's updates equal evosax's
own ask/tell loop on the same fitnesses and keys, the candidate bookkeeping over fit cycles, the
dtypes, the argument checks and a missing evosax. Learning in a compiled diagram and the command
line: tests/experiments/test_evosax_agents.py."""
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

pytest.importorskip("evosax")

from evosax.algorithms import CMA_ES, SNES, Open_ES  # noqa: E402

from hrljax import features as F  # noqa: E402
from hrljax import precision as hp  # noqa: E402
from hrljax.blocks.control import control_block  # noqa: E402
from hrljax.learners import Dataset, EpisodeTable, EvosaxState, StepBuffer, evosax_strategy  # noqa: E402
from hrljax.policies import deterministic_linear  # noqa: E402

P, N = 6, 3
MEAN = np.array([0.5, -1.0, 2.0])
STD = 0.7
TARGET = np.array([1.0, 0.0, -1.0])


def _policy():
    return deterministic_linear(F.constant(), N)


def _dataset(precision, index, J, n_valid):
    """An episode table of capacity P: row i is an episode of candidate ``index[i]`` with return ``J[i]``."""
    z = jnp.zeros((0, 1), precision.real)
    steps = StepBuffer(z, z, jnp.zeros((0,), precision.real), z, jnp.zeros((0,), bool), jnp.zeros((0,), bool))
    return Dataset(steps, jnp.asarray(0, precision.index),
                   EpisodeTable(jnp.asarray(J, precision.compute), jnp.asarray(index, precision.index)),
                   jnp.asarray(n_valid, precision.index))


def _strong(tree):
    """``tree`` without weakly typed leaves (evosax's init returns some; a scan carry must keep its types)."""
    return jax.tree_util.tree_map(lambda x: jnp.asarray(x).astype(jnp.asarray(x).dtype), tree)


def _returns(population):
    """J of each candidate: minus its squared distance to TARGET (in the population's dtype)."""
    return -jnp.sum(jnp.square(population - jnp.asarray(TARGET, population.dtype)), axis=1)


CASES = {  # name: (evosax class, its constructor arguments, how hrljax's std reaches it)
    "SNES": (SNES, {}, "std_init"),
    "CMA_ES": (CMA_ES, {}, "std_init"),
    "Open_ES": (Open_ES, {}, "std_schedule"),
}


def _reference(name, precision, key, generations):
    """evosax's own loop: init, ask, then (tell, ask) per generation, with the learner's key schedule
    and fitness -J; returns the populations asked ``[generations + 1, P, N]`` and the final state."""
    import optax

    cls, kwargs, how = CASES[name]
    kwargs = dict(kwargs)
    if how == "std_schedule":
        kwargs["std_schedule"] = optax.constant_schedule(STD)
    strategy = cls(population_size=P, solution=jnp.zeros(N, precision.compute), **kwargs)
    params = strategy.default_params
    if how == "std_init":
        params = params.replace(std_init=jnp.asarray(STD, precision.compute))

    def loop(key):
        k_init, k_ask, key = jax.random.split(key, 3)
        state = strategy.init(k_init, jnp.asarray(MEAN, precision.compute), params)
        population, state = strategy.ask(k_ask, state, params)

        def generation(carry, _):
            population, state, key = carry
            k_tell, k_ask, key = jax.random.split(key, 3)
            state, _ = strategy.tell(k_tell, population, -_returns(population), state, params)
            state = _strong(state)
            new, state = strategy.ask(k_ask, state, params)
            return (new, state, key), population

        (last, state, _), populations = jax.lax.scan(generation, (population, _strong(state), key), length=generations)
        return jnp.concatenate([populations, last[None]]), state

    return jax.jit(loop)(key)


def _learner_cycles(learner, precision, key, generations, pre_starts):
    """The learner's functions as a control block calls them: ``pre_starts`` episode starts without a
    fit (an evaluation run), then per cycle P episode starts and a fit on a table whose row i holds
    the i-th episode's candidate and return. Returns the populations at each cycle's start, the
    candidate of each episode ``[generations, P]``, the thetas run ``[generations, P, N]`` and the
    final state (one jitted program)."""

    def run(key):
        s = learner.init(key)
        for _ in range(pre_starts):
            s = learner.episode_start(s, key)

        def episode(s, _):
            s = learner.episode_start(s, key)
            return s, (s.index, s.theta)

        def cycle(s, _):
            population = s.population
            s, (index, theta) = jax.lax.scan(episode, s, length=P)
            s = learner.fit(s, _dataset(precision, index, _returns(s.population)[index], P))
            return s, (population, index, theta)

        s, (populations, indexes, thetas) = jax.lax.scan(cycle, s, length=generations)
        return jnp.concatenate([populations, s.population[None]]), indexes, thetas, s

    return jax.jit(run)(key)


@pytest.mark.parametrize("policy, name", [("float32", "SNES"), ("float32", "CMA_ES"), ("float32", "Open_ES"),
                                          ("float64", "SNES")])
def test_updates_equal_evosax_ask_tell_loop(request, policy, name):
    """Three fit cycles through the learner's functions: each cycle's candidates are what evosax asks
    for, and the strategy's state after the tells is evosax's. Before the first cycle 4 episodes start
    without a fit (an evaluation run), so that cycle runs candidates 4, 5, 0, 1, 2, 3 and the table's
    rows are in that order: the fit must give each candidate its own episode's fitness."""
    if policy == "float64":
        request.getfixturevalue("x64")
    with hp.use(policy) as precision:
        _check_cycles_against_evosax(precision, name)


def _check_cycles_against_evosax(precision, name):
    key = jax.random.PRNGKey(7)
    learner = evosax_strategy(name, _policy(), MEAN, P, std=STD)
    assert not learner.needs_steps and learner.name == f"evosax-{name}"
    ref_pops, ref_state = _reference(name, precision, key, generations=3)
    pops, index, thetas, s = _learner_cycles(learner, precision, key, generations=3, pre_starts=4)
    assert isinstance(s, EvosaxState)
    np.testing.assert_array_equal(index, [[4, 5, 0, 1, 2, 3], list(range(P)), list(range(P))])
    np.testing.assert_array_equal(thetas, np.take_along_axis(np.asarray(pops[:3]), np.asarray(index)[..., None], 1))
    np.testing.assert_allclose(pops, ref_pops, rtol=2e-6, atol=1e-7)
    assert int(s.next) == 0 and int(s.strategy.generation_counter) == 3 == int(ref_state.generation_counter)
    for field in ("mean", "std"):
        np.testing.assert_allclose(getattr(s.strategy, field), getattr(ref_state, field), rtol=2e-6, atol=1e-7)
    for leaf in jax.tree_util.tree_leaves((s.strategy, s.params, s.population, s.theta)):
        if jnp.issubdtype(leaf.dtype, jnp.floating):
            assert leaf.dtype == precision.compute
    assert s.index.dtype == s.next.dtype == precision.index


def test_an_incomplete_fit_keeps_the_strategy_and_asks_anew():
    """Fewer valid rows than candidates (here 5 of 6, the 6th row garbage): no tell (the state and
    its generation counter stay), but a new population is asked and the cycle restarts."""
    learner = evosax_strategy("SNES", _policy(), MEAN, P, std=STD)
    s = learner.init(jax.random.PRNGKey(1))
    J = np.r_[_returns(s.population)[:5], 1e9]
    new = jax.jit(learner.fit)(s, _dataset(hp.FLOAT32, [0, 1, 2, 3, 4, 0], J, 5))
    for field in ("mean", "std", "generation_counter"):
        np.testing.assert_array_equal(getattr(new.strategy, field), getattr(s.strategy, field))
    assert not np.allclose(new.population, s.population) and int(new.next) == 0
    empty = jax.jit(learner.fit)(s, _dataset(hp.FLOAT32, [0] * P, np.zeros(P), 0))
    assert np.all(np.isfinite(empty.population)) and int(empty.strategy.generation_counter) == 0


def test_act_act_mean_episode_info_and_learned():
    learner = evosax_strategy("CMA_ES", _policy(), MEAN, P, std=STD)
    s = learner.init(jax.random.PRNGKey(0))
    obs = jnp.zeros((1,))
    for k in range(P + 2):  # the candidates in turn, modulo P
        s = learner.episode_start(s, jax.random.PRNGKey(k))
        assert int(learner.episode_info(s)) == k % P
        np.testing.assert_allclose(learner.act(s, obs, jax.random.PRNGKey(9)), s.population[k % P], rtol=1e-6)
    np.testing.assert_allclose(learner.act_mean(s, obs), MEAN, rtol=1e-6)
    learned = learner.learned(s)
    assert sorted(learned) == ["B", "C", "D", "mean", "std"]  # the distribution, not the best-so-far record
    np.testing.assert_allclose(learned["std"], STD, rtol=1e-6)


def _one_cycle(learner, key):
    s = learner.init(key)
    for _ in range(P):
        s = learner.episode_start(s, key)
    return learner.fit(s, _dataset(hp.FLOAT32, list(range(P)), _returns(s.population), P))


def test_float32_policy_gives_the_same_bits_with_x64_on(request):
    learner = evosax_strategy("SNES", _policy(), MEAN, P, std=STD)
    off = jax.jit(lambda k: _one_cycle(learner, k))(jax.random.PRNGKey(3))
    request.getfixturevalue("x64")
    on = jax.jit(lambda k: _one_cycle(learner, k))(jax.random.PRNGKey(3))
    for a, b in zip(jax.tree_util.tree_leaves(off), jax.tree_util.tree_leaves(on)):
        assert a.dtype == b.dtype
        np.testing.assert_array_equal(a, b)


def test_a_ready_made_strategy_is_used_and_refused_under_another_dtype(x64):
    built = SNES(population_size=P, solution=jnp.zeros(N, jnp.float32))
    learner = evosax_strategy(built, _policy(), MEAN)
    assert learner.name == "evosax-SNES"
    _one_cycle(learner, jax.random.PRNGKey(0))
    with hp.use("float64"), pytest.raises(ValueError, match="built with a float32 solution"):
        learner.init(jax.random.PRNGKey(0))


@pytest.mark.parametrize("args, kw, words", [
    (("snes",), dict(population_size=P), "unknown strategy 'snes'"),
    (("SNES",), dict(population_size=0), "population_size must be a positive integer"),
    (("SNES",), dict(population_size=P, std=0.0), "std must be a number > 0"),
    (("SNES",), dict(population_size=P, gamma=2.0), "gamma"),
    (("SNES",), dict(population_size=P, params={"nope": 1.0}), r"params has no field\(s\) \['nope'\]"),
    (("Open_ES",), dict(population_size=5), "Population size must be even"),
    (("GradientlessDescent",), dict(population_size=P, std=0.1), "std=0.1 cannot be set"),
    ((SNES(population_size=4, solution=jnp.zeros(2)),), {}, "solution has 2 parameters, the policy 3"),
])
def test_bad_arguments_are_named(args, kw, words):
    with pytest.raises(ValueError, match=words):
        evosax_strategy(*args, _policy(), MEAN, **kw)
    with pytest.raises(ValueError, match="mean must have the policy's 3 parameters"):
        evosax_strategy("SNES", _policy(), np.zeros(2), P)


def test_population_size_must_match_the_blocks_fit_cycle(precision):
    learner = evosax_strategy("SNES", _policy(), MEAN, P)
    control_block("low", learner, horizon=10, n_episodes_per_fit=P + 1)  # the block itself cannot tell
    s = learner.init(jax.random.PRNGKey(0))
    ds = _dataset(precision, list(range(P)) + [0], np.zeros(P + 1), P + 1)
    with pytest.raises(ValueError, match="population_size 6 must equal the control block's n_episodes_per_fit"):
        jax.eval_shape(learner.fit, s, ds)


def test_missing_evosax_is_a_clear_import_error(monkeypatch):
    monkeypatch.setitem(sys.modules, "evosax", None)
    monkeypatch.setitem(sys.modules, "evosax.algorithms", None)
    with pytest.raises(ImportError, match=r"evosax_strategy needs evosax, which is not installed: pip install 'hrljax\[evosax\]'"):
        evosax_strategy("SNES", _policy(), MEAN, P)


def test_importing_hrljax_does_not_import_evosax():
    probe = ("import sys, hrljax, hrljax.learners, hrljax.experiments, hrljax.experiments.cli; "
             "print('evosax' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, check=True)
    assert out.stdout.strip().splitlines()[-1] == "False"
