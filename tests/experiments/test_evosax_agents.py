"""The ship-steering agents with an evosax strategy (hrljax.experiments.evosax_agents): the flat and
two-level experiments as built, learning in the compiled, vmapped two-level agent, and the command
line's ``--algorithm evosax-NAME`` / ``h-evosax-NAME`` checks."""
import sys

import numpy as np
import pytest

pytest.importorskip("evosax")

from hrljax import learned_params  # noqa: E402
from hrljax.experiments import experiment  # noqa: E402
from hrljax.experiments.cli import main  # noqa: E402
from hrljax.experiments.evosax_agents import hierarchical_evosax  # noqa: E402
from hrljax.experiments.protocol import run_protocol  # noqa: E402


def test_the_flat_baseline_is_pgpes_with_the_strategy():
    """evosax-SNES: PGPE's flat diagram (150 tile weights from 0, std 0.4, a fit every 20 episodes,
    20 evaluation episodes) with SNES, population 20."""
    exp = experiment("evosax-SNES")
    assert exp.algorithm == "evosax-SNES" and exp.diagram.name == "flat-evosax-SNES-small"
    assert (exp.learn_episodes, exp.eval_episodes) == (200, 20)
    agent = exp.diagram.blocks["agent"]
    assert agent.params == "evosax-SNES, H=5000, fit/20 eps"
    with pytest.raises(ValueError, match="flat baselines only on"):
        experiment("evosax-SNES", "regular")
    with pytest.raises(ValueError, match="unknown evosax strategy 'Snes'"):
        experiment("evosax-Snes")


def test_the_low_level_learns_in_the_compiled_vmapped_two_level_agent():
    """h-evosax-SNES (H-PGPE with SNES at the low level), 8 experiments through run_protocol: every fit
    of the low level told its strategy a complete population (its generation counter equals the
    block's fit count, across the evaluation runs between the learning runs), the gain |K| moved away
    from 0 as the low level's reward cos(dtheta) asks, and J improved. Measured: mean |K| 0.33 and J
    -96.8 -> -94.6; with the fitness' sign flipped (evosax maximising J's opposite) mean |K| stays at
    0.007 and J falls to -98.9, failing both checks."""
    n = 8
    exp = hierarchical_evosax("SNES")
    assert exp.algorithm == "h-pgpe[low=evosax-SNES]"
    r = run_protocol(exp, n, epochs=2, learn_episodes=60, progress=False)
    core = r.state.blocks["low"].core
    generations = np.asarray(core.learner.strategy.generation_counter)
    assert generations.shape == (n,) and np.all(generations > 10)
    np.testing.assert_array_equal(generations, np.asarray(core.n_fits))
    mean = np.asarray(core.learner.strategy.mean)
    assert mean.shape == (n, 1) and np.abs(mean).mean() > 0.15, mean
    learned = learned_params(r.state, exp.diagram, "low")  # the search distribution, through the public API
    assert sorted(learned) == ["mean", "std"]
    np.testing.assert_array_equal(learned["mean"], mean)
    assert r.J[:, -1].mean() > r.J[:, 0].mean() + 1.0, r.J


@pytest.mark.parametrize("algorithm, words", [
    ("evosax-snes", "unknown evosax strategy 'snes' in --algorithm evosax-snes; choose one of ARS, "),
    ("h-evosax-Nope", "unknown evosax strategy 'Nope' in --algorithm h-evosax-Nope"),
    ("evosax-", "unknown evosax strategy '' in --algorithm evosax-"),
    ("evosax-RandomSearch", "evosax_strategy('RandomSearch'): its constructor refused"),
])
def test_bad_strategy_names_exit_2_with_one_line(tmp_path, capsys, algorithm, words, x64):
    # x64: main() switches x64 on for its default float64 before it reads the name; the fixture restores it
    with pytest.raises(SystemExit) as e:
        main(["--algorithm", algorithm, "--experiments", "1", "--out", str(tmp_path / "never")])
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and err.startswith("ship_steering.py: error: ") and words in err, err
    assert not (tmp_path / "never").exists()


def test_without_evosax_the_command_line_exits_2_with_one_line(tmp_path, capsys, monkeypatch, x64):
    monkeypatch.setitem(sys.modules, "evosax", None)
    monkeypatch.setitem(sys.modules, "evosax.algorithms", None)
    with pytest.raises(SystemExit) as e:
        main(["--algorithm", "evosax-SNES", "--out", str(tmp_path / "never")])
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert err == ("ship_steering.py: error: --algorithm evosax-SNES needs evosax, which is not installed: "
                   "pip install 'hrljax[evosax]' (evosax>=0.3,<0.4)\n")
    assert not (tmp_path / "never").exists()
    with pytest.raises(ImportError, match="evosax_strategy needs evosax"):
        experiment("h-evosax-SNES")
