"""Rare phases in big batches run on a compact block of the lanes that need them: same numbers."""
import jax
import numpy as np

import hrljax.engine.speed as speed
from hrljax import Runner, compile_diagram
from hrljax.experiments.flat import flat


def _learn(monkeypatch, compact: bool, algorithm: str = "gpomdp"):
    """Flat GPOMDP's episode reset writes a few values per lane (a compact phase in a big batch);
    flat PGPE's draws a 150-D theta, which goes lane by lane in a batch of any size."""
    if compact:  # a 12-lane batch counts as big: 2..4 lanes needing a reset run as a block
        monkeypatch.setattr(speed, "COMPACT_MIN_BATCH", 8)
        monkeypatch.setattr(speed, "COMPACT_LANES", 4)
    exp = flat(algorithm, "small", n_episodes_per_fit=3, precision="float32")
    runner = Runner(compile_diagram(exp.diagram, exp.env, precision="float32"), 12, seed=3)
    state, metrics = runner.learn(runner.init(), 7)
    return [np.asarray(x) for x in jax.tree_util.tree_leaves((state, metrics))]


def test_compact_block_gives_the_dense_numbers(monkeypatch):
    dense = _learn(monkeypatch, False)
    compact = _learn(monkeypatch, True)
    assert len(dense) == len(compact)
    for a, b in zip(dense, compact):
        np.testing.assert_array_equal(a, b)


def test_the_compact_block_grows_with_the_batch():
    assert speed.compact_lanes(256) == speed.compact_lanes(1024) == speed.COMPACT_LANES
    assert speed.compact_lanes(5000) == 256  # ~50 lanes end an episode per cycle there: a block holds them
    assert speed.compact_lanes(10000) == 512
