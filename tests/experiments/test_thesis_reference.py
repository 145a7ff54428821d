"""hrljax.experiments.thesis_reference: the thesis's plotted curves and the comparison against them (no JAX runs)."""
import numpy as np
import pytest

from hrljax.experiments.thesis_reference import (ALGORITHM_NAMES, POINTS, compare_to_thesis, confidence_half_width,
                                                 student_t_975, thesis_curves)

CAMPAIGNS = [(a, "small") for a in ALGORITHM_NAMES] + [("h-pgpe", "regular"), ("h-pi", "regular")]


@pytest.mark.parametrize("algorithm,domain", CAMPAIGNS)
@pytest.mark.parametrize("metric", ["J", "L"])
def test_every_campaign_has_26_points(algorithm, domain, metric):
    mean, hw = thesis_curves(domain, metric, algorithm)
    assert mean.shape == hw.shape == (POINTS,)
    assert np.isfinite(mean).all() and (hw >= 0).all()
    if metric == "J":
        assert (mean <= 0).all() and (mean >= -100 - 1e-9).all()
    else:
        assert (mean >= 0).all()


def test_known_values():
    mean, hw = thesis_curves("small", "J", "h-pgpe")
    assert -62 <= mean[-1] <= -58
    assert mean[0] == -100 and hw[0] == 0  # every episode fails before learning
    assert thesis_curves("small", "J", "gpomdp")[0][-1] == pytest.approx(-73.4, abs=0.1)
    assert thesis_curves("small", "J", "pgpe")[0][-1] == pytest.approx(-67.9, abs=0.1)
    assert thesis_curves("small", "J", "reps")[0][-1] == pytest.approx(-62.0, abs=0.1)
    assert thesis_curves("regular", "J", "h-pi")[0][-1] == pytest.approx(-87.74, abs=0.01)
    # the thesis's own spelling is accepted
    np.testing.assert_array_equal(thesis_curves("small", "L", "H-PGPE")[0], thesis_curves("small", "L", "h-pgpe")[0])


def test_missing_curves_raise_key_error():
    with pytest.raises(KeyError, match="regular"):
        thesis_curves("regular", "J", "gpomdp")
    with pytest.raises(KeyError, match="unknown algorithm"):
        thesis_curves("small", "J", "dqn")
    with pytest.raises(KeyError, match="unknown domain"):
        thesis_curves("big", "J", "h-pgpe")
    with pytest.raises(KeyError, match="unknown metric"):
        thesis_curves("small", "R", "h-pgpe")


def test_half_width_is_the_thesis_student_t():
    assert student_t_975(99) == pytest.approx(1.9842169515864, abs=1e-10)
    assert student_t_975(1) == pytest.approx(12.706204736174, abs=1e-9)
    assert student_t_975(2) == pytest.approx(4.302652729911, abs=1e-9)
    x = np.random.default_rng(0).normal(size=(100, POINTS))
    np.testing.assert_allclose(confidence_half_width(x), 1.9842169515864 * x.std(axis=0, ddof=1) / 10.0, rtol=1e-12)


@pytest.mark.parametrize("algorithm,domain", CAMPAIGNS)
def test_thesis_mean_is_inside_and_a_far_shift_is_not(algorithm, domain):
    J, _ = thesis_curves(domain, "J", algorithm)
    L, _ = thesis_curves(domain, "L", algorithm)
    J100, L100 = np.tile(J, (100, 1)), np.tile(L + 1.0, (100, 1))  # ours counts every step: thesis L + 1
    r = compare_to_thesis(J100, L100, domain, algorithm)
    assert r["points"] == POINTS
    assert r["J_points_inside"] == POINTS and r["L_points_inside"] == POINTS
    assert r["final_J_gap"] == pytest.approx(0.0, abs=1e-9) and r["final_L_gap"] == pytest.approx(0.0, abs=1e-9)
    assert r["final_L_thesis_convention"] == pytest.approx(L[-1])
    assert r["experiments_J"] == r["experiments_L"] == 100
    far = compare_to_thesis(J100 + 1000, L100 + 1000, domain, algorithm)
    assert far["J_points_inside"] == 0 and far["L_points_inside"] == 0
    assert far["final_J_gap"] == pytest.approx(1000.0)


def test_nan_rows_are_dropped_and_our_width_widens_the_interval():
    J, J_hw = thesis_curves("small", "J", "h-pgpe")
    L, _ = thesis_curves("small", "L", "h-pgpe")
    Jx = np.tile(J, (10, 1))
    Jx[3] = np.nan
    r = compare_to_thesis(Jx, np.tile(L + 1, (10, 1)), "small", "h-pgpe")
    assert r["experiments_J"] == 9 and r["experiments_L"] == 10 and r["J_points_inside"] == POINTS
    # shifted by 2 thesis half-widths: outside where the thesis's width is > 0 ...
    shift = 2 * J_hw.max()
    tight = compare_to_thesis(np.tile(J + shift, (10, 1)), np.tile(L + 1, (10, 1)), "small", "h-pgpe")
    assert tight["J_points_inside"] == int((np.abs(shift) <= J_hw + 1e-3).sum())
    # ... inside again once our own spread is wide enough (±spread -> half-width t_9 * spread * sqrt(10/9) / sqrt(10))
    spread = np.where(np.arange(10)[:, None] % 2 == 0, 1.0, -1.0) * 3 * shift
    wide = compare_to_thesis(J + shift + spread, np.tile(L + 1, (10, 1)), "small", "h-pgpe")
    assert wide["J_points_inside"] == POINTS
    with pytest.raises(ValueError, match="26"):
        compare_to_thesis(Jx[:, :25], np.tile(L + 1, (10, 1)), "small", "h-pgpe")
