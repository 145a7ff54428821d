"""CEM (hrljax.learners.cem): the elite fit against a hand computation, its argument checks, and
learning on the two-level ship-steering agent."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from hrljax import features as F
from hrljax.experiments import hierarchical
from hrljax.experiments.protocol import run_protocol
from hrljax.learners import CEMState, Dataset, EpisodeTable, StepBuffer, cem, elite_mask
from hrljax.policies import abs_linear, deterministic_linear

MU = np.array([0.5, -1.0], np.float32)
STD = np.array([0.8, 1.3], np.float32)
THETAS = np.array([[0.9, -0.2], [0.1, -2.5], [1.7, -1.1], [0.4, 0.6], [-0.6, -1.9], [1.2, 0.3]], np.float32)
J = np.array([-3.1, -0.4, -1.7, -2.2, -0.9, -5.0], np.float32)
CAP = 8  # rows 6, 7 are invalid: their garbage (a huge J, NaN theta) must not enter the fit


def _dataset(precision, n_valid=6):
    th = np.full((CAP, 2), np.nan, precision.compute)
    j = np.full((CAP,), 1e6, precision.compute)
    th[:6], j[:6] = THETAS, J
    z = jnp.zeros((0, 1), precision.real)
    steps = StepBuffer(z, z, jnp.zeros((0,), precision.real), z, jnp.zeros((0,), bool), jnp.zeros((0,), bool))
    return Dataset(steps, jnp.asarray(0, precision.index), EpisodeTable(jnp.asarray(j), jnp.asarray(th)),
                   jnp.asarray(n_valid, precision.index))


def _learner(**kw):
    return cem(deterministic_linear(F.constant(), 2), MU, STD, **kw)


def test_elite_mask_picks_the_best_valid_rows():
    mask = np.arange(CAP) < 6
    J8 = np.r_[J, 1e6, 1e6]
    np.testing.assert_array_equal(elite_mask(jnp.asarray(J8), mask, 2), [0, 1, 0, 0, 1, 0, 0, 0])
    np.testing.assert_array_equal(elite_mask(jnp.asarray(J8), mask, 7), mask)  # k > valid rows: all valid


@pytest.mark.parametrize("frac, k", [(0.25, 2), (0.5, 4)])  # k = round(frac * CAP) of the 6 valid rows
def test_fit_is_the_elite_mean_and_std(precision, frac, k):
    learner = _learner(elite_fraction=frac, smoothing=1.0)
    state = learner.init(jax.random.PRNGKey(0))
    assert isinstance(state, CEMState) and not learner.needs_steps and state.mu.dtype == precision.compute
    new = jax.jit(learner.fit)(state, _dataset(precision))
    best = np.argsort(-J.astype(np.float64))[:k]  # by hand: rows 1, 4 (then 2, 3)
    elite = THETAS[best].astype(np.float64)
    np.testing.assert_allclose(new.mu, elite.mean(0), rtol=1e-6)
    np.testing.assert_allclose(new.std, elite.std(0), rtol=1e-5)
    np.testing.assert_array_equal(new.theta, state.theta)
    assert new.mu.dtype == new.std.dtype == precision.compute


def test_smoothing_and_min_std(precision):
    alpha, floor = 0.3, 0.7
    learner = _learner(elite_fraction=0.25, smoothing=alpha, min_std=floor)
    new = jax.jit(learner.fit)(learner.init(jax.random.PRNGKey(0)), _dataset(precision))
    elite = THETAS[[1, 4]].astype(np.float64)
    np.testing.assert_allclose(new.mu, alpha * elite.mean(0) + (1 - alpha) * MU, rtol=1e-6)
    np.testing.assert_allclose(new.std, np.maximum(alpha * elite.std(0) + (1 - alpha) * STD, floor), rtol=1e-5)
    assert float(new.std[0]) == pytest.approx(floor) and float(new.std[1]) > floor  # dim 0 hits the floor


def test_smoothing_is_a_hyper_parameter_and_an_empty_dataset_changes_nothing(precision):
    learner = _learner(smoothing=0.7)
    state = learner.init(jax.random.PRNGKey(1))
    assert float(state.hyper["smoothing"]) == pytest.approx(0.7) and state.hyper.positive == ("smoothing",)
    same = jax.jit(learner.fit)(state, _dataset(precision, n_valid=0))
    np.testing.assert_array_equal(same.mu, state.mu)
    np.testing.assert_array_equal(same.std, state.std)


def test_episode_start_draws_theta_and_act_uses_it():
    learner = _learner()
    state = learner.init(jax.random.PRNGKey(0))
    draws = jax.vmap(lambda k: learner.episode_start(state, k).theta)(jax.random.split(jax.random.PRNGKey(2), 4000))
    np.testing.assert_allclose(draws.mean(0), MU, atol=0.06)
    np.testing.assert_allclose(draws.std(0), STD, rtol=0.05)
    obs = jnp.zeros((1,))
    np.testing.assert_allclose(learner.act(state, obs, jax.random.PRNGKey(3)), state.theta, rtol=1e-6)
    np.testing.assert_allclose(learner.act_mean(state, obs), MU, rtol=1e-6)
    np.testing.assert_array_equal(learner.episode_info(state), state.theta)


@pytest.mark.parametrize("kw, words", [
    (dict(elite_fraction=0.0), "elite_fraction"), (dict(elite_fraction=1.5), "elite_fraction"),
    (dict(elite_fraction=True), "elite_fraction"), (dict(smoothing=0.0), "smoothing"),
    (dict(smoothing=2.0), "smoothing"), (dict(min_std=-1e-3), "min_std"), (dict(gamma=1.5), "gamma"),
    (dict(std=0.0), "std"), (dict(mu=np.zeros(3)), "mu"), (dict(policy="linear"), "policy")])
def test_bad_arguments_are_named(kw, words):
    args = dict(policy=deterministic_linear(F.constant(), 2), mu=MU, std=STD)
    args.update(kw)
    with pytest.raises(ValueError, match=f"cem: {words}"):
        cem(**args)


def test_hierarchical_takes_a_low_learner_and_checks_it():
    low = cem(abs_linear(F.identity(1), sign=-1.0), np.zeros(1), 1e-3)
    exp = hierarchical("h-pgpe", low_learner=low)
    assert exp.algorithm == "h-pgpe[low=CEM]" and exp.diagram.name == "h-pgpe[low=CEM]-small"
    with pytest.raises(ValueError, match="low_learner"):
        hierarchical("h-pgpe", low_learner="cem")


def test_cem_learns_the_low_level_of_the_two_level_agent():
    """H-PGPE's diagram with CEM at the low level: over 8 experiments the ship's J improves well
    beyond its noise and the low level's gain |K| moves away from 0 (the steering the low level's
    reward cos(dtheta) asks for). A fit keeping the *worst* episodes instead leaves |K| near 0
    (measured: mean |mu| 0.02, against 0.31 here) and fails the second assertion; the high level
    learns too, so J alone would not tell."""
    low = cem(abs_linear(F.identity(1), sign=-1.0), np.zeros(1), 1e-3, elite_fraction=0.2, min_std=0.05)
    n = 8
    r = run_protocol(hierarchical("h-pgpe", low_learner=low), n, epochs=2, learn_episodes=100, progress=False)
    gain = r.J[:, -1] - r.J[:, 0]
    assert gain.mean() > 4 * gain.std(ddof=1) / np.sqrt(n), r.J
    mu = np.asarray(r.state.blocks["low"].core.learner.mu)
    assert mu.shape == (n, 1) and np.abs(mu).mean() > 0.15, mu
