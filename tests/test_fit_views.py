"""A fit of one experiment of a batch reads its step rows in place (``FitPhase.views``): the same
numbers as a fit of a copy of its lane, and no copy of the lane's buffer in the program."""
import jax
import numpy as np
import pytest

import hrljax.engine.speed as speed
from hrljax import Diagram, Runner, compile_diagram
from hrljax.blocks import control_block
from hrljax.features import tiles
from hrljax.learners import adaptive_step, gpomdp
from hrljax.policies import diag_gaussian

from probes import line_env

LANES, FIT_EVERY, HORIZON = 6, 3, 50  # a lane's step buffer: 150 rows of 6 values (x, a, r, x', two flags)


def _runner():
    """Line env, one GPOMDP block walking its rows (``row_walk``), fitted every 3 episodes."""
    policy = diag_gaussian(tiles([0.0], [1.5], [4]), np.full((1, 4), 0.2), 0.1)
    learner = gpomdp(policy, adaptive_step(1e-2), 0.9, max_episode_steps=HORIZON, row_walk=True)
    dg = Diagram("line-gpomdp")
    dg.add(control_block("pilot", learner, horizon=HORIZON, n_episodes_per_fit=FIT_EVERY),
           inputs=[Diagram.STATE], reward=Diagram.REWARD)
    return Runner(compile_diagram(dg, line_env(), precision="float32"), LANES, seed=1)


def _copies(batch, lane):
    """What a fit read before views: every buffer of the lane sliced out of the batch."""
    return jax.tree_util.tree_map(lambda x: x[lane], batch)


@pytest.fixture(scope="module")
def views_run():
    runner = _runner()
    runner.compile(runner.init())
    state, metrics = runner.learn(runner.init(), 7)
    return runner, [np.asarray(x) for x in jax.tree_util.tree_leaves((state, metrics))]


def test_views_give_the_numbers_of_copies(views_run, monkeypatch):
    _, views = views_run
    monkeypatch.setattr(speed, "lane_views", _copies)
    runner = _runner()
    state, metrics = runner.learn(runner.init(), 7)
    copies = [np.asarray(x) for x in jax.tree_util.tree_leaves((state, metrics))]
    n_fits = np.asarray(state.blocks["pilot"].core.n_fits)
    assert (n_fits == 2).all()  # 7 episodes, a fit every 3: the fits happened
    assert len(views) == len(copies)
    for a, b in zip(views, copies):
        np.testing.assert_array_equal(a, b)


def test_no_fit_copies_its_lanes_buffer(views_run):
    runner, _ = views_run
    hlo = runner._learn.as_text()
    rows = f"[{FIT_EVERY * HORIZON},6]"
    assert f"[{LANES},{FIT_EVERY * HORIZON},6]" in hlo  # the batch's buffer is there
    assert rows not in hlo and f"[1,{FIT_EVERY * HORIZON},6]" not in hlo  # one lane's is not
