"""The thesis's own curves, for comparing a reproduction against them.

``thesis_curves.json`` (next to this module) holds the curves of the thesis's figures, read from the original
code's plot files: the 2018 repository (github.com/idilsuerdenlig/hierarchical_thesis, commit eb0f251, "thesis
pdf committed") keeps every J and L figure of chapter 5 as a matplotlib2tikz export (src/graphs/small/*.tex for
the small domain, src/graphs/big/*.tex for the regular one). Each export draws, per algorithm, one error bar per
evaluation point (epoch 0 = before learning, then after each of the 25 epochs); the JSON stores each bar's
midpoint as the mean and half its length as the 95 % half-width. The midpoints equal the exported mean lines to
~1e-12, and an algorithm drawn in several figures has identical bars in all of them.

How the thesis computed those bars (src/graphs/small.py / big.py, ``get_mean_and_confidence``): the mean over
its 100 experiments of each experiment's per-evaluation average, and a Student-t interval
``t_{0.975, n-1} * SEM`` with ``SEM = std(ddof=1) / sqrt(n)`` (scipy's ``t.interval(0.95, n-1, scale=sem)``;
t = 1.984 for n = 100, not the normal 1.96). Its episode length counts the non-last steps of an episode, i.e.
episode length - 1; hrljax records the episode length in env steps, so :func:`compare_to_thesis` subtracts one.
"""
from __future__ import annotations

import json
import math
from functools import lru_cache
from pathlib import Path

import numpy as np

__all__ = ["ALGORITHM_NAMES", "DOMAINS", "METRICS", "POINTS", "compare_to_thesis", "confidence_half_width",
           "student_t_975", "thesis_curves"]

_DATA = Path(__file__).with_name("thesis_curves.json")

#: hrljax algorithm name -> the thesis's name for it.
ALGORITHM_NAMES = {"gpomdp": "GPOMDP", "pgpe": "PGPE", "reps": "REPS", "rwr": "RWR",
                   "h-gpomdp": "H-GPOMDP", "h-pgpe": "H-PGPE", "h-pi": "H-PI"}
DOMAINS = ("small", "regular")
METRICS = ("J", "L")
#: evaluation points per curve: epoch 0 (before learning) and after each of the 25 epochs.
POINTS = 26


@lru_cache(maxsize=1)
def _load() -> dict:
    with open(_DATA, encoding="utf-8") as f:
        return json.load(f)


def _thesis_name(algorithm: str) -> str:
    key = algorithm.strip().lower()
    if key in ALGORITHM_NAMES:
        return ALGORITHM_NAMES[key]
    for thesis in ALGORITHM_NAMES.values():  # the thesis's own spelling is accepted too
        if key == thesis.lower():
            return thesis
    raise KeyError(f"unknown algorithm {algorithm!r}; expected one of {sorted(ALGORITHM_NAMES)}")


def thesis_curves(domain: str, metric: str, algorithm: str) -> tuple[np.ndarray, np.ndarray]:
    """The thesis's curve of ``metric`` ('J' or 'L') for ``algorithm`` on ``domain`` ('small' or 'regular').

    Returns ``(mean, half_width)``, two float arrays of :data:`POINTS` values (epoch 0..25): the mean over the
    thesis's 100 experiments and the half-width of its 95 % Student-t interval. L is in the thesis's convention
    (non-last steps: episode length - 1). Algorithm names are hrljax's ('gpomdp', 'pgpe', 'reps', 'rwr',
    'h-gpomdp', 'h-pgpe', 'h-pi'); the thesis's spelling ('H-PGPE', ...) is accepted too. Raises KeyError when
    the thesis has no such curve (the regular domain was only run with H-PGPE and H-PI).
    """
    data = _load()
    if domain not in DOMAINS:
        raise KeyError(f"unknown domain {domain!r}; the thesis's figures cover {list(DOMAINS)}")
    if metric not in METRICS:
        raise KeyError(f"unknown metric {metric!r}; expected one of {list(METRICS)}")
    name = _thesis_name(algorithm)
    curves = data[domain][metric]
    if name not in curves:
        have = [k for k, v in ALGORITHM_NAMES.items() if v in curves]
        raise KeyError(f"the thesis has no {metric} curve for {algorithm!r} ({name}) on the {domain} domain; "
                       f"it has {have}")
    c = curves[name]
    return np.asarray(c["mean"], dtype=float), np.asarray(c["half_width"], dtype=float)


def _t_two_sided_mass(t: float, dof: int) -> float:
    """P(|T| <= t) for Student's t with integer ``dof`` (Abramowitz & Stegun 26.7.3-4, finite series)."""
    theta = math.atan(t / math.sqrt(dof))
    s, c = math.sin(theta), math.cos(theta)
    c2 = c * c
    if dof % 2 == 1:
        total, term = 0.0, c  # cos + 2/3 cos^3 + (2*4)/(3*5) cos^5 + ... up to cos^(dof-2)
        for k in range(1, (dof - 1) // 2 + 1):
            total += term
            term *= c2 * (2 * k) / (2 * k + 1)
        return 2.0 / math.pi * (theta + s * total) if dof > 1 else 2.0 * theta / math.pi
    total, term = 0.0, 1.0  # 1 + 1/2 cos^2 + (1*3)/(2*4) cos^4 + ... up to cos^(dof-2)
    for k in range(1, dof // 2 + 1):
        total += term
        term *= c2 * (2 * k - 1) / (2 * k)
    return s * total


@lru_cache(maxsize=None)
def student_t_975(dof: int) -> float:
    """The 0.975 quantile of Student's t with ``dof`` degrees of freedom (1.984 for 99), scipy-free."""
    if dof < 1:
        raise ValueError(f"degrees of freedom must be >= 1, got {dof}")
    lo, hi = 0.0, 1.0
    while _t_two_sided_mass(hi, dof) < 0.95:
        hi *= 2.0
    for _ in range(200):  # bisection to float precision
        mid = 0.5 * (lo + hi)
        if _t_two_sided_mass(mid, dof) < 0.95:
            lo = mid
        else:
            hi = mid
        if hi - lo <= 1e-15 * hi:
            break
    return 0.5 * (lo + hi)


def confidence_half_width(x: np.ndarray) -> np.ndarray:
    """The thesis's 95 % half-width over axis 0: ``t_{0.975, n-1} * std(ddof=1) / sqrt(n)``; 0 when n < 2."""
    x = np.asarray(x, dtype=float)
    n = x.shape[0]
    if n < 2:
        return np.zeros(x.shape[1:], dtype=float)
    return student_t_975(n - 1) * x.std(axis=0, ddof=1) / math.sqrt(n)


def _finite_rows(x: np.ndarray, what: str) -> np.ndarray:
    x = np.asarray(x, dtype=float)
    if x.ndim != 2 or x.shape[1] != POINTS:
        raise ValueError(f"{what} must be [experiments, {POINTS}], got shape {x.shape}")
    return x[np.isfinite(x).all(axis=1)]


def compare_to_thesis(J: np.ndarray, L: np.ndarray, domain: str, algorithm: str, atol: float = 1e-3) -> dict:
    """Compare a reproduction's J and L curves ([experiments, 26] each) with the thesis's.

    Our curve is the mean over the experiments whose row is entirely finite (rows with a NaN/inf are dropped,
    separately for J and L), with the thesis's own half-width formula, ``t_{0.975, n-1} * std(ddof=1) /
    sqrt(n)`` (Student t, as the thesis's ``get_mean_and_confidence``; not 1.96). L is hrljax's episode length in
    env steps and is converted to the thesis's convention (L - 1, the non-last steps) before comparing.

    A point is *inside* when our mean lies within the thesis's 95 % interval widened by our own 95 % half-width:
    ``|ours - thesis| <= thesis_hw + our_hw + atol``, i.e. the two intervals overlap. ``atol`` (default 1e-3) only
    absorbs float32 rounding where both half-widths are 0 (e.g. every episode failing at J = -100 gives a float32
    mean of -100.0000076).

    Returns plain floats/ints: final (epoch-25) means of ours and the thesis's, their gaps (ours - thesis), the
    number of inside points per metric out of ``points``, and the number of experiments used.
    """
    thesis_J, thesis_J_hw = thesis_curves(domain, "J", algorithm)
    thesis_L, thesis_L_hw = thesis_curves(domain, "L", algorithm)
    J = _finite_rows(J, "J")
    L = _finite_rows(L, "L") - 1.0
    out = {"algorithm": algorithm, "domain": domain, "points": POINTS}
    for name, ours, thesis, thesis_hw in (("J", J, thesis_J, thesis_J_hw), ("L", L, thesis_L, thesis_L_hw)):
        n = ours.shape[0]
        mean = ours.mean(axis=0) if n else np.full(POINTS, np.nan)
        hw = confidence_half_width(ours)
        inside = np.abs(mean - thesis) <= thesis_hw + hw + atol
        suffix = "_thesis_convention" if name == "L" else ""
        out.update({
            f"experiments_{name}": int(n),
            f"final_{name}{suffix}": float(mean[-1]),
            f"final_{name}_half_width": float(hw[-1]),
            f"thesis_final_{name}": float(thesis[-1]),
            f"thesis_final_{name}_half_width": float(thesis_hw[-1]),
            f"final_{name}_gap": float(mean[-1] - thesis[-1]),
            f"{name}_points_inside": int(inside.sum()),
        })
    return out
