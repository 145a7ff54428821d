"""REPORT.md: the reproduced chapter 5 in words, tables and figures, from the campaigns in ``DIR``.

:func:`build_report` loads every campaign present, draws the figures
(:mod:`hrljax.experiments.thesis_figures`) and writes the report (:func:`write_report`): run
times, the comparison with the thesis's own curves, each statement of the chapter checked
against our curves, the figures, the preset comparison and one table per campaign.
"""
from __future__ import annotations

import math
import os
from typing import Dict, List, Optional, Sequence

import numpy as np

from hrljax.experiments.campaign_runs import Loaded, load_campaign
from hrljax.experiments.statistics import LONG_EPISODE, curve_stats, epochs_to_90, sigma_path
from hrljax.experiments.thesis_campaigns import (COMPARED, LABELS, PARAM_FIGS, TRAJECTORY_FIGS, campaigns,
                                                 other_preset)
from hrljax.experiments.thesis_figures import make_figures
from hrljax.experiments.thesis_reference import POINTS, compare_to_thesis

REPORT_POINTS = (0, 5, 10, 25)


def _fmt(m, h, digits=1):
    if m is None or not np.isfinite(m):
        return "—"
    return f"{m:.{digits}f} ± {h:.{digits}f}"


def _points(epochs: int) -> List[int]:
    pts = [p for p in REPORT_POINTS if p <= epochs]
    if epochs not in pts:
        pts.append(epochs)
    return pts


def _campaign_table(ld: Loaded) -> List[str]:
    st = curve_stats(ld)
    s = ld.summary
    lines = [f"### {ld.campaign.name} — {LABELS[ld.campaign.algorithm]}, {ld.campaign.domain} domain, "
             f"preset `{ld.campaign.preset}`", ""]
    lines.append(f"{s.get('experiments')} experiments × {s.get('epochs')} epochs, {s.get('learn_episodes')} learning / "
                 f"{s.get('eval_episodes')} evaluation episodes per epoch, seed {s.get('seed')}, precision "
                 f"`{_fit_dtype(ld)[0]}`; wall "
                 f"{s.get('wall_s', float('nan')):.1f} s, of which compile {s.get('compile_s', float('nan')):.1f} s; "
                 f"{s.get('lane_steps', 0):,} env steps ({s.get('lane_steps_per_s', 0):,.0f} per second).")
    lines.append("")
    div = s.get("diverged", [])
    if div:
        lines.append(f"**Diverged** (NaN/inf parameters or returns; excluded from every mean, band and figure): "
                     f"experiments {', '.join(map(str, div))} — the means below are over {st['n']} experiments.")
        lines.append("")
        note = _divergence_note(ld)
        if note:
            lines += [note, ""]
    if st["n"] == 0:
        lines += ["Every experiment diverged; nothing to average.", ""]
        return lines
    pts = _points(st["epochs"])
    lines.append("| epoch | " + " | ".join(str(p) for p in pts) + " |")
    lines.append("|---|" + "---|" * len(pts))
    lines.append("| J (mean ± 95 %) | " + " | ".join(_fmt(st["J"][p], st["Jh"][p]) for p in pts) + " |")
    lines.append("| L (mean ± 95 %) | " + " | ".join(_fmt(st["L"][p], st["Lh"][p], 0) for p in pts) + " |")
    lines.append("| L (median) | " + " | ".join(f"{st['L_median'][p]:.0f}" for p in pts) + " |")
    lines.append("")
    lines.append(_tail_sentence(st["L_tail"]))
    lines.append("")
    t90 = "never (mean J did not improve by 1 or more)" if st["t90"] is None else f"at epoch {st['t90']}"
    lines.append(f"90 % of the total change of mean J reached {t90}; change over the last 5 epochs "
                 f"{st['last5']:+.1f}; experiments whose last evaluation failed every episode (J ≤ −99): "
                 f"{100 * st['failing']:.0f} %.")
    lines.append("")
    d = ld.campaign.name
    lines.append(f"![J]({d}/J.png) ![L]({d}/L.png)")
    lines.append("")
    return lines


def _tail_sentence(t: dict) -> str:
    """The last evaluation's episode lengths per experiment, in one sentence (see ``length_tail``)."""
    fail = (f"{t['failing']} failing experiments (J ≤ −99) average {t['failing_L']:.1f} steps"
            if t["failing"] else "no experiment fails")
    if t["long"]:
        tail = (f"{t['long']} average more than {LONG_EPISODE} (largest {t['max']:.0f}) and lift the mean by "
                f"{t['lift']:.1f} to {t['mean']:.1f} (without them {t['mean_without_long']:.1f})")
    else:
        tail = f"none averages more than {LONG_EPISODE} (largest {t['max']:.0f})"
    return (f"Last evaluation, mean episode length per experiment: median {t['median']:.1f} steps; {fail}; {tail}. "
            "The thesis's curves count each episode's length − 1.")


def _verdict(ok: Optional[bool]) -> str:
    return {True: "**agrees**", False: "**differs**", None: "**not checked** (campaign missing)"}[ok]


def _divergence_note(ld: Loaded) -> str:
    """What the recorded parameters say about how a campaign's experiments diverged."""
    f = ld.records.get("fits/agent")
    if f is None or f.size == 0 or ld.ok.all():
        return ""
    sig = f[~ld.ok, :, 0]
    # NaN is also the padding after the last fit: count it only where a finite value follows
    later_finite = np.flip(np.logical_or.accumulate(np.flip(np.isfinite(sig), axis=1), axis=1), axis=1)
    bad = np.isinf(sig) | (np.isnan(sig) & np.roll(later_finite, -1, axis=1) & (np.arange(sig.shape[1]) <
                                                                             sig.shape[1] - 1))
    hit = bad.any(axis=1)
    if not hit.any():
        return ""
    first = np.array([int(np.argmax(row)) for row in bad[hit]])
    inf_first = np.array([np.isinf(sig[hit][i, j]) for i, j in enumerate(first)])
    text = (f"{int(hit.sum())} of the {int((~ld.ok).sum())} diverged experiments have a non-finite distribution σ "
            f"after fit {int(np.min(first)) + 1}–{int(np.max(first)) + 1} (median {int(np.median(first)) + 1}); "
            f"{int(inf_first.sum())} of them start with σ = +inf.")
    if ld.campaign.algorithm in ("rwr", "reps") and inf_first.any():
        name, compute, bits32 = _fit_dtype(ld)
        text += (" A weighted-MLE fit gives σ = +inf when one episode's weight dominates the batch: the unbiased "
                 f"variance divides by Σd − Σd²/Σd, which cancels to exactly 0 once the other weights fall below "
                 f"the resolution of the dtype the fit is computed in — here {compute} (precision `{name}`).")
        if bits32:
            text += (" In float32 that happens readily (e.g. one episode reaching the gate at J ≈ −70 among 19 "
                     "failures at J = −100 gives the others d = exp(−0.7·30) ≈ 7.6e-10 under RWR's β = 0.7); in "
                     "float64, as in the 2018 code, that denominator is ≈ 2.9e-8 and σ stays finite. A numerical "
                     "difference of a 32-bit run, reported, not tuned away; `--precision float64` computes the "
                     "fits in float64.")
        else:
            text += (" In a 64-bit fit that takes the other weights below about 1e-16 of the dominating one; "
                     "reported, not tuned away.")
    return text


def _fit_dtype(ld: Loaded):
    """``(precision name, compute dtype name, whether it is 32-bit)`` of a loaded campaign; runs written
    before the precision policy existed (no ``precision`` in their summary) computed in float32."""
    from hrljax.errors import PrecisionError
    from hrljax.precision import FLOAT32, get_precision

    name = ld.summary.get("precision", FLOAT32.name)
    try:
        compute = np.dtype(get_precision(name).compute)
    except PrecisionError:
        return name, "an unknown dtype", False
    return name, compute.name, compute.itemsize <= 4


def _no_learning_note(k, ld: Loaded) -> str:
    """Why a flat policy-gradient campaign may not learn at all here (read off its own records)."""
    sig = sigma_path(ld)
    sig_txt = "" if sig is None or len(sig) < 2 else (
        f" Its recorded distribution σ (mean |σ| over the weights) went from {sig[0]:.3f} after the first fit to "
        f"{sig[-1]:.3f} after the last, and the mean episode length from {ld.L[ld.ok, 0].mean():.0f} to "
        f"{ld.L[ld.ok, -1].mean():.0f} steps.")
    name, compute, bits32 = _fit_dtype(ld)
    head = (f"   *Where ours differ — {LABELS[k[0]]} does not learn.* Every failed episode has J = −100 "
            "(−1 per step and −100 for leaving the map add up to exactly −100 at γ = 0.99; a timeout gives "
            "−100 (1 − 0.99^5000)), so a batch in which no episode reached the gate carries no information. "
            "This campaign "
            f"computed its learner's statistics in {compute} (precision `{name}`).")
    if bits32:
        return (head + " In float32 the baseline-corrected returns of such a batch are not exactly 0 (rounding at "
                "~1e-5), and the adaptive step (eq. 5.2) normalises any non-zero gradient to length √ε (its λ floor "
                "of 1e-8 is below float32 rounding, while it is far above float64 rounding in the 2018 numpy code). "
                "The parameters therefore random-walk by √ε per fit while nothing reaches the gate, the turning "
                f"actions saturate and the ship leaves the map sooner.{sig_txt} This is a numerical difference of "
                "a 32-bit run, not a setting; it is reported, not tuned away (`--precision float64` computes the "
                "learners' statistics in float64, as the 2018 code did).")
    return (head + " At that precision the rounding noise of an all-failing batch lies far below the adaptive "
            "step's λ floor of 1e-8, so the float32 mechanism (rounding noise normalised to a step of length √ε) "
            f"does not explain it.{sig_txt} The cause is not established by this report; it is reported, not "
            "tuned away.")


def _statements(loaded: Dict[str, Loaded]) -> List[str]:
    """The section checking each claim of the thesis's §5.4–5.5 against the mean curves."""
    main = {(ld.campaign.algorithm, ld.campaign.domain): ld for ld in loaded.values() if not ld.campaign.comparison}
    st = {k: curve_stats(v) for k, v in main.items()}
    st = {k: v for k, v in st.items() if v.get("n", 0) > 0}

    out = ["## The thesis's statements, read against our curves", "",
           "Each claim of §5.4–5.5 is turned into a check on the mean curves of the campaigns above "
           "(`t90` = first epoch at which the mean J has made 90 % of its total change from epoch 0 to the "
           "last epoch; `final` = mean J at the last epoch ± 95 %; `failing` = share of experiments whose "
           "last evaluation failed every episode, J ≤ −99). The thresholds are ours and stated with each check; "
           "the settings were not tuned to make the checks pass.", ""]
    for check in _CHECKS:
        out += check(main, st)
    return out


def _t90(st: dict, k) -> float:
    v = st[k]["t90"]
    return math.inf if v is None else v


def _n(main: dict, st: dict, k) -> str:
    """Name the sample size where experiments were excluded."""
    total = main[k].J.shape[0]
    return "" if st[k]["n"] == total else f" (over the {st[k]['n']} of {total} experiments that did not diverge)"


def _t90s(st: dict, k) -> str:
    v = st[k]["t90"]
    return "never" if v is None else str(v)


def _check_flat_pg_slow(main: dict, st: dict) -> List[str]:
    """Claim 1. *Flat PGPE and GPOMDP converge much more slowly than the others.*"""
    out: List[str] = []
    keys_pg, keys_bb = [("gpomdp", "small"), ("pgpe", "small")], [("reps", "small"), ("rwr", "small")]
    if all(k in st for k in keys_pg + keys_bb):
        learned = all(st[k]["t90"] is not None for k in keys_pg)
        slow = learned and max(_t90(st, k) for k in keys_bb) < min(_t90(st, k) for k in keys_pg)
        nums = ", ".join(f"{LABELS[k[0]]}{_n(main, st, k)} t90 {_t90s(st, k)}, final {_fmt(st[k]['final'], st[k]['final_h'])}, "
                         f"last-5-epoch change {st[k]['last5']:+.1f}" for k in keys_pg + keys_bb)
        out += [f"1. *Flat PGPE and GPOMDP converge much more slowly than the others* (check: both flat "
                f"policy-gradient curves improve, and reach t90 later than both REPS and RWR) — {_verdict(slow)}. "
                f"{nums}.", ""]
        for k in keys_pg:
            if st[k]["t90"] is None:
                out += [_no_learning_note(k, main[k]), ""]
    else:
        out += [f"1. *Flat PGPE and GPOMDP converge slowly* — {_verdict(None)}.", ""]
    return out


def _check_black_box_premature(main: dict, st: dict) -> List[str]:
    """Claim 2. *REPS and RWR find the gate fast but converge prematurely.*"""
    out: List[str] = []
    keys_bb = [("reps", "small"), ("rwr", "small")]
    ref = ("h-pgpe", "small")
    if all(k in st for k in keys_bb):
        parts, ok, misses = [], True, []
        for k in keys_bb:
            fast = st[k]["t90"] is not None and st[k]["t90"] <= 5
            plateau = abs(st[k]["last5"]) < 2.0
            below = ref in st and st[k]["final"] < st[ref]["final"] - 5.0
            sig = sigma_path(main[k])
            sig_txt = ""
            if sig is not None and len(sig) > 1:
                sig_txt = f", distribution σ (mean over weights) {sig[0]:.3f} after the first fit → {sig[-1]:.3f} after the last"
            ok &= fast and plateau and (below or ref not in st)
            parts.append(f"{LABELS[k[0]]}{_n(main, st, k)}: t90 {_t90s(st, k)}, last-5-epoch change {st[k]['last5']:+.1f}, final "
                         f"{_fmt(st[k]['final'], st[k]['final_h'])}{sig_txt}")
            missed = [what for what, held in (("is not fast (t90 > 5)", fast), ("has no plateau", plateau)) if not held]
            if not (below or ref not in st):
                missed.append(f"plateaus only {st[ref]['final'] - st[k]['final']:.1f} below H-PGPE's final J (threshold 5)")
            if missed:
                misses.append(f"{LABELS[k[0]]} " + " and ".join(missed))
        out += [f"2. *REPS and RWR find the gate fast but converge prematurely* (check: t90 ≤ 5, a plateau "
                f"(|last-5-epoch change| < 2) below H-PGPE's final J by more than 5) — {_verdict(ok)}. "
                + "; ".join(parts) + ".", ""]
        if misses:
            out += [f"   *Where ours differ:* {'; '.join(misses)}. Both converge within a few epochs and their "
                    "distributions' σ collapse, as the thesis describes; whether the plateau counts as premature "
                    "depends on how far below the hierarchical agents it lies, which varies with the random "
                    f"streams of the run. {_thesis_margins(keys_bb, ref)}", ""]
    else:
        out += [f"2. *REPS and RWR fast with premature convergence* — {_verdict(None)}.", ""]
    return out


def _check_hierarchical_steep(main: dict, st: dict) -> List[str]:
    """Claim 3. *H-PGPE and H-PI learn steeply and stably, ending near J ≈ −60.*"""
    out: List[str] = []
    keys_h = [("h-pgpe", "small"), ("h-pi", "small")]
    if all(k in st for k in keys_h):
        parts, ok, misses = [], True, []
        for k in keys_h:
            near = -70.0 <= st[k]["final"] <= -50.0
            steep = st[k]["t90"] is not None and st[k]["t90"] <= 10
            stable = st[k]["max_drop_after_t90"] is not None and st[k]["max_drop_after_t90"] < 5.0
            ok &= near and steep and stable
            drop = st[k]["max_drop_after_t90"]
            parts.append(f"{LABELS[k[0]]}: final {_fmt(st[k]['final'], st[k]['final_h'])}, t90 {_t90s(st, k)}, largest "
                         f"fall of the mean after t90 {'—' if drop is None else f'{drop:.1f}'}")
            missed = [what for what, held in (("ends outside [−70, −50]", near), ("is not steep (t90 > 10)", steep),
                                              ("falls back after t90", stable)) if not held]
            if missed:
                misses.append(f"{LABELS[k[0]]} " + " and ".join(missed))
        out += [f"3. *H-PGPE and H-PI learn steeply and stably, ending near J ≈ −60 on the small domain* (check: "
                f"final mean in [−70, −50], t90 ≤ 10, the mean never falls more than 5 below its running maximum "
                f"after t90) — {_verdict(ok)}. " + "; ".join(parts) + ".", ""]
        if misses:
            out += [f"   *Where ours differ:* {'; '.join(misses)}. The threshold is ours; "
                    f"{_thesis_t90s(keys_h)}", ""]
    else:
        out += [f"3. *H-PGPE and H-PI steep and stable near −60* — {_verdict(None)}.", ""]
    return out


def _check_h_gpomdp_worse(main: dict, st: dict) -> List[str]:
    """Claim 4. *H-GPOMDP does much worse than H-PGPE and sometimes fails to learn.*"""
    out: List[str] = []
    ref = ("h-pgpe", "small")
    k = ("h-gpomdp", "small")
    if k in st and ref in st:
        worse = st[k]["final"] + st[k]["final_h"] < st[ref]["final"] - st[ref]["final_h"]
        fails = st[k]["failing"] > 0
        out += [f"4. *H-GPOMDP does much worse than H-PGPE and sometimes fails to learn* (check: its final "
                f"95 % interval lies below H-PGPE's, and some experiments still fail every episode at the end) — "
                f"{_verdict(worse and fails)}. H-GPOMDP final {_fmt(st[k]['final'], st[k]['final_h'])}, failing "
                f"{100 * st[k]['failing']:.0f} %; H-PGPE final {_fmt(st[ref]['final'], st[ref]['final_h'])}, failing "
                f"{100 * st[ref]['failing']:.0f} %. {_tail_sentence(st[k]['L_tail'])}", ""]
    else:
        out += [f"4. *H-GPOMDP worse and sometimes failing* — {_verdict(None)}.", ""]
    return out


def _check_integral_action(main: dict, st: dict) -> List[str]:
    """Claim 5. *Adding the integral action does not change the learning performance much.*"""
    out: List[str] = []
    keys_h = [("h-pgpe", "small"), ("h-pi", "small")]
    if all(kk in st for kk in keys_h):
        a, b = st[keys_h[0]], st[keys_h[1]]
        similar = abs(a["final"] - b["final"]) <= 5.0
        out += [f"5. *Adding the integral action does not change the learning performance much* (check: final "
                f"means within 5; note that in the thesis runs the integral input is identically 0, its error "
                f"accumulator having no alarm connection, "
                f"and so it is here) — {_verdict(similar)}. H-PGPE {_fmt(a['final'], a['final_h'])}, H-PI "
                f"{_fmt(b['final'], b['final_h'])}.", ""]
    else:
        out += [f"5. *The integral action changes little* — {_verdict(None)}.", ""]
    return out


def _check_regular_less_steep(main: dict, st: dict) -> List[str]:
    """Claim 6. *Regular-domain curves are slightly less steep than the small-domain ones.*"""
    out: List[str] = []
    pairs = [(("h-pgpe", "small"), ("h-pgpe", "regular")), (("h-pi", "small"), ("h-pi", "regular"))]
    pairs = [p for p in pairs if p[0] in st and p[1] in st]
    if pairs:
        parts, ok = [], True
        for s_k, r_k in pairs:
            ps, pr = st[s_k]["progress_at_5"], st[r_k]["progress_at_5"]
            less = ps is not None and pr is not None and pr < ps
            ok &= less
            parts.append(f"{LABELS[s_k[0]]}: share of the total change made by epoch 5 — small "
                         f"{'—' if ps is None else f'{100 * ps:.0f} %'}, regular {'—' if pr is None else f'{100 * pr:.0f} %'}"
                         f" (t90 {_t90s(st, s_k)} vs {_t90s(st, r_k)}; final {st[r_k]['final']:.1f} on the regular domain)")
        out += [f"6. *Regular-domain curves are slightly less steep than the small-domain ones* (check: a smaller "
                f"share of the total change of mean J by epoch 5) — {_verdict(ok)}. " + "; ".join(parts) + ".", ""]
    else:
        out += [f"6. *Regular-domain curves less steep* — {_verdict(None)}.", ""]
    return out


_CHECKS = (_check_flat_pg_slow, _check_black_box_premature, _check_hierarchical_steep, _check_h_gpomdp_worse, _check_integral_action, _check_regular_less_steep)


def _preset_section(loaded: Dict[str, Loaded], figs: Dict[str, str]) -> List[str]:
    out = ["## Thesis-era options vs the corrected maths", "",
           "The `thesis` preset reproduces the code behind the thesis figures: the reversed-"
           "discount reward accumulator with a high-level γ of 0.99 and the 2018 GPOMDP estimator, whose "
           "steps all use the full-episode score. The `corrected` preset uses the forward-discounted accumulator "
           "with γ_H = 1 (the high level's return is then the env's discounted return) and the textbook "
           "GPOMDP estimator; everything else (diagrams, settings, nautical heading) is the same.", ""]
    found = False
    for alg, dom in COMPARED:
        pair = sorted([ld for ld in loaded.values() if (ld.campaign.algorithm, ld.campaign.domain) == (alg, dom)],
                      key=lambda x: x.campaign.preset != "thesis")
        if len({ld.campaign.preset for ld in pair}) < 2:
            continue
        found = True
        stats = [curve_stats(ld) for ld in pair]
        if any(s.get("n", 0) == 0 for s in stats):
            continue
        e = min(s["epochs"] for s in stats)
        pts = _points(e)
        out.append(f"### {LABELS[alg]} ({dom})")
        out.append("")
        out.append("| preset | " + " | ".join(f"J @ {p}" for p in pts) + " | t90 |")
        out.append("|---|" + "---|" * (len(pts) + 1))
        for ld, s in zip(pair, stats):
            out.append(f"| `{ld.campaign.preset}` | " + " | ".join(_fmt(s["J"][p], s["Jh"][p]) for p in pts)
                       + f" | {'—' if s['t90'] is None else s['t90']} |")
        a, b = stats
        diff = b["J"][e] - a["J"][e]
        half = math.sqrt(a["Jh"][e] ** 2 + b["Jh"][e] ** 2)
        out.append("")
        out.append(f"Final J, corrected − thesis: {diff:+.1f} (± {half:.1f}, a conservative 95 % half-width: "
                   f"the root sum of squares of the two).")
        out.append("")
        if f"presets-{alg}" in figs:
            out += [f"![presets {alg}]({figs[f'presets-{alg}']})", ""]
    if not found:
        out += ["(Run both presets — the `*-corrected` / `*-thesis` campaigns — to fill this section.)", ""]
    return out


def _thesis_t90s(keys) -> str:
    """The epochs at which the thesis's own mean curves of ``keys`` make 90 % of their change."""
    from hrljax.experiments.thesis_reference import thesis_curves

    try:
        t90s = [f"{LABELS[a]} {epochs_to_90(np.asarray(thesis_curves(d, 'J', a)[0]))}" for a, d in keys]
    except KeyError:
        return ""
    return f"the thesis's own curves reach t90 at epoch: {', '.join(t90s)}."


def _thesis_margins(keys, ref) -> str:
    """How far below ``ref``'s final J the thesis's own curves of ``keys`` end."""
    from hrljax.experiments.thesis_reference import thesis_curves

    try:
        r = thesis_curves(ref[1], "J", ref[0])[0][-1]
        gaps = [f"{LABELS[a]} {r - thesis_curves(d, 'J', a)[0][-1]:.1f}" for a, d in keys]
    except KeyError:
        return ""
    return f"The thesis's own curves end below H-PGPE's final J by: {', '.join(gaps)}."


def _thesis_section(loaded: Dict[str, Loaded]) -> List[str]:
    """Each thesis-preset campaign against the thesis's own curves (:mod:`hrljax.experiments.thesis_reference`)."""
    rows = []
    for ld in loaded.values():
        c = ld.campaign
        if c.preset != "thesis" or ld.J.shape[1] != POINTS:
            continue
        try:
            r = compare_to_thesis(ld.J[ld.ok], ld.L[ld.ok], c.domain, c.algorithm)
        except KeyError:
            continue
        rows.append(f"| {c.name} | {_fit_dtype(ld)[0]} | {r['final_J']:.1f} ± {r['final_J_half_width']:.1f} | "
                    f"{r['thesis_final_J']:.1f} ± {r['thesis_final_J_half_width']:.1f} | {r['final_J_gap']:+.1f} | "
                    f"{r['J_points_inside']}/{r['points']} | {r['final_L_thesis_convention']:.1f} | "
                    f"{r['thesis_final_L']:.1f} | {r['L_points_inside']}/{r['points']} |")
    if not rows:
        return []
    return ["## Against the thesis's curves", "",
            "The thesis's own curves (mean and 95 % band of each evaluation point over its 100 experiments) were "
            "read from the plot files of its code (`hrljax/experiments/thesis_curves.json`). A point is *inside* "
            "when our mean lies within the thesis's band widened by ours (|ours − thesis| ≤ both half-widths); "
            "L is compared in the thesis's convention (episode length − 1). Only full 25-epoch runs are compared.",
            "", "| campaign | precision | final J | thesis | gap | J points inside | final L − 1 | thesis | "
            "L points inside |", "|---|---|---|---|---|---|---|---|---|", *rows, ""]


def write_report(loaded: Dict[str, Loaded], figs: Dict[str, str], out: str, notes: Sequence[str] = ()) -> str:
    """Write ``out/REPORT.md`` from the loaded campaigns and figures; returns its path."""
    lines = ["# Thesis chapter 5, reproduced with hrljax", ""]
    lines.append("Regenerate everything with `python scripts/reproduce_thesis.py --out DIR` (DIR = this "
                 "directory; add `--resume` to continue an interrupted run, `--report-only` to redraw). Curves are means over the "
                 "experiments with 95 % Student-t bands (t_{0.975, n−1} · SEM); J is the mean over an evaluation's "
                 "episodes of the env's discounted return (γ = 0.99), L the mean episode length in env steps "
                 "(the thesis plots L − 1). Epoch 0 is the evaluation before any learning. Evaluations "
                 "sample the stochastic policies, as in the thesis.")
    lines.append("")
    for n in notes:
        lines += [n, ""]
    lines += _run_time_section(loaded)
    lines += _thesis_section(loaded)
    lines += _statements(loaded)
    lines += _figure_sections(figs)
    lines += _preset_section(loaded, figs)
    lines += ["## Campaigns", ""]
    for ld in loaded.values():
        lines += _campaign_table(ld)
    path = os.path.join(out, "REPORT.md")
    from hrljax.checkpoint import _atomic_write

    _atomic_write(path, lambda f: f.write("\n".join(lines).encode()))
    return path


def _run_time_section(loaded: Dict[str, Loaded]) -> List[str]:
    """Wall and compile time of every campaign, the jax versions, the diverged experiments."""
    lines: List[str] = []
    total = sum(ld.summary.get("wall_s", 0.0) for ld in loaded.values())
    comp = sum(ld.summary.get("compile_s", 0.0) for ld in loaded.values())
    lines += ["## Run time", "", "| campaign | experiments | epochs | precision | wall [s] | compile [s] | env steps / s "
              "| diverged |", "|---|---|---|---|---|---|---|---|"]
    for ld in loaded.values():
        s = ld.summary
        lines.append(f"| {ld.campaign.name} | {s.get('experiments')} | {s.get('epochs')} | {_fit_dtype(ld)[0]} | "
                     f"{s.get('wall_s', 0):.1f} | {s.get('compile_s', 0):.1f} | {s.get('lane_steps_per_s', 0):,.0f} | "
                     f"{len(s.get('diverged', []))} |")
    lines += [f"| **total** | | | | **{total:.1f}** ({total / 60:.1f} min) | {comp:.1f} | | |", ""]
    versions = sorted({(ld.summary["jax"], ld.summary.get("jaxlib", "?")) for ld in loaded.values() if "jax" in ld.summary})
    if versions:
        lines += ["Computed with " + "; ".join(f"jax {a} / jaxlib {b}" for a, b in versions) + " (bit-for-bit "
                  "equality of two runs holds for the same versions and precision; float32 and float64 runs of "
                  "the same seed draw different random numbers and are not comparable experiment by experiment).", ""]
    div = {ld.campaign.name: ld.summary.get("diverged", []) for ld in loaded.values() if ld.summary.get("diverged")}
    if div:
        lines += ["**Diverged experiments** (NaN/inf parameters or returns) are listed per campaign, in "
                  "`summary.json` (`diverged`), and excluded from every mean, band, figure and check: "
                  + "; ".join(f"{k}: {', '.join(map(str, v))}" for k, v in div.items()) + ".", ""]
    else:
        lines += ["No experiment diverged (no NaN/inf parameters or returns in any campaign).", ""]
    return lines


def _figure_sections(figs: Dict[str, str]) -> List[str]:
    """The learning-curve, trajectory and high-level-policy figures that were drawn."""
    lines: List[str] = []
    figure_titles = [("5.5", "J, flat vs hierarchical (small)"), ("5.6", "L, flat (small)"),
                     ("5.7", "L, flat vs hierarchical (small)"), ("5.8", "J, hierarchical variants (small)"),
                     ("5.9", "L, hierarchical variants (small)"), ("5.20", "J, regular domain"),
                     ("5.21", "L, regular domain")]
    lines += ["## Learning curves", ""]
    for fid, t in figure_titles:
        if fid in figs:
            lines += [f"**Fig. {fid}** — {t}", "", f"![Fig. {fid}]({figs[fid]})", ""]
    traj = [(fid, k) for k, fid in TRAJECTORY_FIGS.items() if fid in figs]
    par = [(fid, k) for k, fid in PARAM_FIGS.items() if fid in figs]
    lines += ["## Trajectories", ""]
    if traj:
        lines += ["The last evaluation episodes (5 on the small domain, 10 on the regular one) of one experiment "
                  "(the thesis's #25, or the last one when fewer ran) after epochs 0, 3, 12 and 24, every 4th "
                  "(small) / 10th (regular) step.", ""]
        for fid, (alg, dom) in traj:
            lines += [f"**Fig. {fid}** — {LABELS[alg]} ({dom})", "", f"![Fig. {fid}]({figs[fid]})", ""]
    else:
        lines += ["(No trajectories recorded: the runner's recording hook is not available.)", ""]
    lines += ["## High-level policy", ""]
    if par:
        lines += ["Mean reference point of the high-level Gaussian after every fit and its ±2σ regions (width "
                  "4σx, height 4σy) at the first, middle and last fit, averaged over the (non-diverged) "
                  "experiments.", ""]
        for fid, (alg, dom) in par:
            lines += [f"**Fig. {fid}** — {LABELS[alg]} ({dom})", "", f"![Fig. {fid}]({figs[fid]})", ""]
    else:
        lines += ["(No high-level parameters recorded.)", ""]
    return lines


def build_report(out: str, preset: str = "thesis", notes: Sequence[str] = ()) -> str:
    """Load every known campaign present in ``out`` (whatever its precision, read from its
    ``summary.json``); write the figures and REPORT.md."""
    known = campaigns(preset) + [c for c in campaigns(other_preset(preset)) if c.comparison]
    loaded: Dict[str, Loaded] = {}
    for c in known:
        if c.name in loaded:
            continue
        ld = load_campaign(c, out)
        if ld is not None:
            loaded[c.name] = ld
    figs = make_figures(loaded, out, preset)
    return write_report(loaded, figs, out, notes)
