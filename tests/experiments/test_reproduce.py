"""scripts/reproduce_thesis.py: campaigns, figures, REPORT.md, bad arguments, resume after a real kill."""
import json
import os
import re
import signal
import subprocess
import sys
import time

import jax
import jaxlib
import numpy as np
import pytest

from hrljax.experiments import campaign_runs, statistics, thesis_campaigns
from hrljax.experiments.presets import DEFAULT_PRECISION
from hrljax.experiments.report import _tail_sentence, write_report
from hrljax.experiments.reproduce import main
from hrljax.experiments.statistics import epochs_to_90
from hrljax.experiments.thesis_campaigns import campaigns

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
# same experiments / seed / learning episodes as test_resume: the compiled runner is shared in one pytest run.
# In-process runs name float32: a 64-bit precision would switch x64 on for the rest of the pytest process.
QUICK = ["--campaigns", "h-pgpe-small", "--experiments", "2", "--sync-every", "1", "--learn-episodes", "20", "--eval-episodes", "3",
         "--no-progress", "--precision", "float32"]


def test_campaign_list_is_the_chapter():
    names = [c.name for c in campaigns("thesis")]
    assert names == ["gpomdp-small", "pgpe-small", "reps-small", "rwr-small", "h-gpomdp-small", "h-pgpe-small",
                     "h-pi-small", "h-pgpe-regular", "h-pi-regular", "h-pgpe-small-corrected",
                     "gpomdp-small-corrected"]
    assert {c.preset for c in campaigns("thesis")[:9]} == {"thesis"}
    assert [c.name for c in campaigns("corrected")][-2:] == ["h-pgpe-small-thesis", "gpomdp-small-thesis"]
    assert {c.precision for c in campaigns("thesis")} == {DEFAULT_PRECISION}
    for c in campaigns("thesis", "mixed"):  # every campaign resolves to an experiment through the library's entry points
        exp = thesis_campaigns.get_experiment(c)
        assert (exp.algorithm, exp.domain, exp.preset, exp.precision.name) == (c.algorithm, c.domain, c.preset, "mixed")
    assert thesis_campaigns.trajectory_experiment(100) == 25 and thesis_campaigns.trajectory_experiment(4) == 3


def test_epochs_to_90():
    assert epochs_to_90(np.array([-100.0, -80.0, -62.0, -61.0, -60.0])) == 2
    assert epochs_to_90(np.array([-100.0, -100.0, -99.5])) is None


@pytest.mark.parametrize("args, words", [
    (["--campaigns", "h-pgpe-huge"], "unknown campaign 'h-pgpe-huge'"),
    (["--experiments", "0"], "--experiments must be >= 1"),
    (["--epochs", "-1"], "--epochs must be >= 0"),
    (["--learn-episodes", "0"], "--learn-episodes must be >= 1"),
    (["--sync-every", "0"], "--sync-every must be >= 1"),
    (["--preset", "modern"], "unknown --preset 'modern'"),
    (["--experiments", "lots"], "invalid int value"),
    (["--precision", "float16"], "unknown --precision 'float16'; choose one of float32, float64, mixed"),
])
def test_bad_arguments_exit_2_with_one_line(tmp_path, capsys, args, words):
    with pytest.raises(SystemExit) as e:
        main([*args, "--out", str(tmp_path / "never")])
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert words in err and len(err.strip().splitlines()) == 1 and "Traceback" not in err
    assert not (tmp_path / "never").exists()
    assert not jax.config.jax_enable_x64  # refused before the (default 64-bit) precision switched x64 on


def test_unwritable_out_exits_2(tmp_path, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    with pytest.raises(SystemExit) as e:
        main(["--out", str(blocker / "sub"), *QUICK])
    assert e.value.code == 2 and "cannot be written" in capsys.readouterr().err


QUICK_EPOCHS = "3"  # enough for test_killed_run_resumes_to_the_same_metrics to kill a run after epoch 1


@pytest.fixture(scope="module")
def quick_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("repro")
    assert main(["--out", str(out), "--epochs", QUICK_EPOCHS, *QUICK]) == 0
    return out


def test_one_campaign_writes_its_results_figures_and_report(quick_run):
    out = quick_run
    d = out / "h-pgpe-small"
    with np.load(d / "metrics.npz") as m:
        assert m["J"].shape == (2, 4) and m["L"].shape == (2, 4) and m["J"].dtype == np.float32
    s = json.loads((d / "summary.json").read_text())
    assert s["experiments"] == 2 and s["epochs"] == 3 and s["preset"] == "thesis" and s["diverged"] == []
    assert s["precision"] == "float32" and s["jax"] == jax.__version__ and s["jaxlib"] == jaxlib.__version__
    with np.load(d / "records.npz") as r:
        assert r["trajectories"].shape == (2, 1, 5, 1251, 4) and r["fits/high"].shape == (2, 3, 4)  # points 0 and 3; 3 fits
        np.testing.assert_array_equal(r["trajectory_points"], [0, 3])
    assert not (out / ".checkpoints" / "h-pgpe-small").exists()  # removed once the campaign is written
    figs = {p.name for p in (out / "figures").iterdir()}
    for name in ("fig5_05_J_flat_vs_hierarchical.png", "fig5_08_J_hierarchical.png", "fig5_09_L_hierarchical.png",
                 "fig5_15_trajectories_h-pgpe-small.png", "fig5_18_high_level_h-pgpe-small.png"):
        assert name in figs and (out / "figures" / name).stat().st_size > 5000
    report = (out / "REPORT.md").read_text()
    assert "### h-pgpe-small — H-PGPE, small domain, preset `thesis`" in report
    assert re.search(r"\| J \(mean ± 95 %\) \| -?\d+\.\d ± \d+\.\d \| -?\d+\.\d ± \d+\.\d \|", report)
    assert "compile" in report and "## The thesis's statements" in report
    assert "## Thesis-era options vs the corrected maths" in report
    for link in re.findall(r"!\[[^\]]*\]\(([^)]+)\)", report):  # every embedded figure exists
        assert (out / link).exists(), link


def test_resume_keeps_a_finished_campaign(quick_run, capsys):
    before = (quick_run / "h-pgpe-small" / "metrics.npz").read_bytes()
    assert main(["--out", str(quick_run), "--epochs", QUICK_EPOCHS, "--resume", *QUICK]) == 0
    assert "already complete, kept" in capsys.readouterr().out
    assert (quick_run / "h-pgpe-small" / "metrics.npz").read_bytes() == before


def test_resume_with_other_settings_is_refused_before_anything_runs(quick_run, capsys):
    before = (quick_run / "h-pgpe-small" / "metrics.npz").read_bytes()
    with pytest.raises(SystemExit) as e:
        main(["--out", str(quick_run), "--epochs", "2", "--resume", *QUICK])
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert "other settings" in err and len(err.strip().splitlines()) == 1
    assert (quick_run / "h-pgpe-small" / "metrics.npz").read_bytes() == before


def test_resume_in_another_precision_is_refused_before_anything_runs(quick_run, capsys, x64):
    before = (quick_run / "h-pgpe-small" / "metrics.npz").read_bytes()
    with pytest.raises(SystemExit) as e:
        main(["--out", str(quick_run), "--epochs", QUICK_EPOCHS, "--resume", *QUICK, "--precision", "float64"])
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert "computed in precision 'float32', not 'float64'" in err and len(err.strip().splitlines()) == 1
    assert (quick_run / "h-pgpe-small" / "metrics.npz").read_bytes() == before


def test_killed_run_resumes_to_the_same_metrics(quick_run, tmp_path, capsys):
    """SIGKILL the script once its first epoch is checkpointed, resume, compare with the uninterrupted
    ``quick_run`` (the killed process loads its program from the session's compilation cache)."""
    killed = tmp_path / "killed"
    proc = subprocess.Popen([sys.executable, os.path.join(ROOT, "scripts", "reproduce_thesis.py"), "--out",
                             str(killed), "--epochs", QUICK_EPOCHS, *QUICK], stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    marker = killed / ".checkpoints" / "h-pgpe-small" / "epoch-0001.json"
    deadline = time.time() + 240
    while not marker.exists() and proc.poll() is None and time.time() < deadline:
        time.sleep(0.01)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert proc.returncode == -signal.SIGKILL, "the run ended before it could be killed"
    assert not (killed / "h-pgpe-small" / "metrics.npz").exists()
    assert main(["--out", str(killed), "--epochs", QUICK_EPOCHS, "--resume", *QUICK]) == 0
    assert "resumed after point 1" in capsys.readouterr().out
    for name in ("metrics.npz", "records.npz"):
        assert (killed / "h-pgpe-small" / name).read_bytes() == (quick_run / "h-pgpe-small" / name).read_bytes()


def synthetic(c, rng, n=6, epochs=25):
    """Made-up curves of the thesis's shape, to exercise every check of the report without running."""
    final = {"gpomdp": -90.0, "pgpe": -99.7, "reps": -80.0, "rwr": -82.0, "h-gpomdp": -75.0, "h-pgpe": -60.0,
             "h-pi": -61.0}[c.algorithm] + (3.0 if c.domain == "regular" else 0.0)
    rate = {"gpomdp": 0.1, "pgpe": 0.05, "reps": 1.5, "rwr": 1.5}.get(c.algorithm, 0.6 if c.domain == "small" else 0.3)
    x = np.arange(epochs + 1)
    mean = -100.0 + (final + 100.0) * (1 - np.exp(-rate * x))
    J = (mean + rng.normal(0, 1.0, (n, epochs + 1))).astype(np.float32)
    L = (60 + 200 * np.exp(-0.3 * x) + rng.normal(0, 5, (n, epochs + 1))).astype(np.float32)
    summary = {"experiments": n, "epochs": epochs, "learn_episodes": 200, "eval_episodes": 20, "seed": 0,
               "wall_s": 10.0, "compile_s": 2.0, "lane_steps": 1000, "lane_steps_per_s": 125.0,
               "diverged": [2] if c.algorithm == "h-gpomdp" else []}
    records = {"fits/agent": np.linspace(0.4, 0.05, 20, dtype=np.float32)[None, :, None].repeat(n, 0)} \
        if c.algorithm in thesis_campaigns.FLAT else {}
    ok = np.array([i not in summary["diverged"] for i in range(n)])
    return campaign_runs.Loaded(c, J, L, summary, records, ok)


def test_report_with_every_campaign_runs_every_check(tmp_path):
    rng = np.random.default_rng(0)
    loaded = {c.name: synthetic(c, rng) for c in campaigns("thesis")}
    text = open(write_report(loaded, {}, str(tmp_path))).read()
    assert "not checked" not in text
    for i in range(1, 7):
        assert re.search(rf"^{i}\. \*", text, re.M), i
    assert text.count("**agrees**") + text.count("**differs**") == 6
    assert "Where ours differ — PGPE does not learn" in text  # the synthetic PGPE is flat
    assert "In float32 the baseline-corrected returns" in text  # no precision recorded: a float32 run
    assert "h-gpomdp-small: 2" in text and "over 5 experiments" in text
    assert "### H-PGPE (small)" in text and "corrected − thesis" in text
    for name in loaded:
        assert f"### {name} —" in text


@pytest.mark.parametrize("names", [["gpomdp-small", "pgpe-small", "reps-small", "rwr-small"], ["h-gpomdp-small"],
                                   ["h-pi-small", "h-pi-regular"]])
def test_report_on_some_campaigns_says_which_checks_it_could_not_make(tmp_path, names):
    """A ``--campaigns`` subset: every check whose campaigns are missing says so; none raises."""
    rng = np.random.default_rng(0)
    loaded = {c.name: synthetic(c, rng) for c in campaigns("thesis") if c.name in names}
    text = open(write_report(loaded, {}, str(tmp_path))).read()
    for i in range(1, 7):
        assert re.search(rf"^{i}\. \*", text, re.M), i
    assert text.count("not checked") + text.count("**agrees**") + text.count("**differs**") == 6
    for name in names:
        assert f"### {name} —" in text


def test_a_slow_hierarchical_curve_is_named_beside_the_thesis_s_own_t90(tmp_path):
    rng = np.random.default_rng(0)
    loaded = {c.name: synthetic(c, rng) for c in campaigns("thesis")}
    slow = loaded["h-pi-small"]
    x = np.arange(slow.J.shape[1])
    loaded["h-pi-small"] = slow._replace(J=(-100.0 + 39.0 * (1 - np.exp(-0.15 * x)) + 0 * slow.J).astype(np.float32))
    text = open(write_report(loaded, {}, str(tmp_path))).read()
    claim = text[text.index("3. *H-PGPE and H-PI"):text.index("4. *H-GPOMDP")]
    assert "**differs**" in claim and "*Where ours differ:* H-PI is not steep (t90 > 10)" in claim
    assert "the thesis's own curves reach t90 at epoch: H-PGPE 9, H-PI 10." in claim
    assert "H-PGPE is not" not in claim and "Where ours differ" not in text[text.index("4. *H-GPOMDP"):]


def test_report_explains_by_float32_only_what_ran_in_float32(tmp_path):
    rng = np.random.default_rng(0)
    loaded = {}
    for c in campaigns("thesis", "float64"):
        ld = synthetic(c, rng)
        loaded[c.name] = ld._replace(summary={**ld.summary, "precision": "float64", "jax": jax.__version__,
                                              "jaxlib": jaxlib.__version__})
    text = open(write_report(loaded, {}, str(tmp_path))).read()
    assert "Where ours differ — PGPE does not learn" in text
    assert "in float64 (precision `float64`)" in text and "does not explain it" in text
    assert "In float32 the baseline-corrected returns" not in text
    assert f"jax {jax.__version__} / jaxlib {jaxlib.__version__}" in text


def test_length_tail_separates_failing_and_circling_experiments():
    # 2 failing experiments (out at once), 6 reaching the gate in ~90 steps, 1 circling to the horizon
    L = np.array([1.0, 1.1, 88.0, 89.0, 90.0, 90.0, 91.0, 92.0, 5000.0])
    J = np.array([-100.0, -100.0, -59.0, -59.3, -59.5, -59.5, -59.8, -60.0, -99.5])
    t = statistics.length_tail(L, J)
    assert t["median"] == 90.0 and t["failing"] == 3 and t["long"] == 1 and t["max"] == 5000.0
    assert np.isclose(t["mean_without_long"], L[:-1].mean()) and np.isclose(t["lift"], L.mean() - L[:-1].mean())
    sentence = _tail_sentence(t)
    assert "median 90.0 steps" in sentence and "1 average more than 500 (largest 5000)" in sentence
    t = statistics.length_tail(L[2:-1], J[2:-1])
    assert t["failing"] == 0 and t["failing_L"] is None and t["long"] == 0 and t["lift"] == 0.0
    assert "no experiment fails" in _tail_sentence(t)


def test_report_compares_every_thesis_campaign_with_the_thesis_curves(tmp_path):
    from hrljax.experiments.thesis_reference import thesis_curves

    loaded = {}
    for c in campaigns("thesis"):
        if c.comparison:
            continue
        J, L = (np.repeat(thesis_curves(c.domain, m, c.algorithm)[0][None], 4, 0) for m in ("J", "L"))
        if c.name == "reps-small":
            J = J + 50.0  # far off the thesis's curve at every point
        ld = synthetic(c, np.random.default_rng(0), n=4)
        loaded[c.name] = ld._replace(J=J, L=L + 1.0, ok=np.ones(4, bool))
    text = open(write_report(loaded, {}, str(tmp_path))).read()
    section = text[text.index("## Against the thesis's curves"):text.index("## The thesis's statements")]
    assert section.count("26/26") == 2 * len(loaded) - 1  # J and L of every campaign but reps' J
    assert "| reps-small | float32 | -12.0 ± 0.0 | -62.0 ± 1.6 | +50.0 | 0/26 |" in section
