"""Learning curves with Student-t confidence bands (thesis Fig. 5.5–5.9, 5.20–5.21)."""
from __future__ import annotations

import math
from typing import Optional, Sequence

import numpy as np


def t_quantile(p: float, df: int) -> float:
    """Quantile of Student's t distribution with ``df`` degrees of freedom (``0.5 < p < 1``).

    Bisection on ``F(x) = 1/2 + integral_0^x f(u) du``, the density
    ``f(u) = Gamma((df+1)/2) / (sqrt(df pi) Gamma(df/2)) (1 + u^2/df)^(-(df+1)/2)`` integrated
    with Simpson's rule (accurate to ~1e-8 for the quantiles used here).
    """
    if not 0.5 < p < 1.0:
        raise ValueError(f"t_quantile needs 0.5 < p < 1, got {p}")
    if df < 1:
        raise ValueError(f"t_quantile needs df >= 1, got {df}")
    log_c = math.lgamma((df + 1) / 2) - math.lgamma(df / 2) - 0.5 * math.log(df * math.pi)

    def cdf(x: float) -> float:
        u = np.linspace(0.0, x, 4001)
        f = np.exp(log_c - (df + 1) / 2 * np.log1p(u * u / df))
        h = x / 4000
        return 0.5 + h / 3 * (f[0] + f[-1] + 4 * f[1:-1:2].sum() + 2 * f[2:-1:2].sum())

    lo, hi = 0.0, 1.0
    while cdf(hi) < p:
        hi *= 2.0
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if cdf(mid) < p else (lo, mid)
    return 0.5 * (lo + hi)


def mean_and_ci(values: np.ndarray, confidence: float = 0.95):
    """Mean over experiments (axis 0) and the Student-t half-width ``t_{(1+c)/2, n-1} * SEM``.

    With one experiment the half-width is 0. Rows containing NaN/inf are excluded.
    """
    values = np.asarray(values, dtype=float)
    keep = np.all(np.isfinite(values), axis=1)
    values = values[keep]
    n = values.shape[0]
    if n == 0:
        nan = np.full(values.shape[1], np.nan)
        return nan, nan
    mean = values.mean(axis=0)
    if n < 2:
        return mean, np.zeros_like(mean)
    sem = values.std(axis=0, ddof=1) / math.sqrt(n)
    return mean, t_quantile(0.5 + confidence / 2, n - 1) * sem


def plot_curves(curves: dict, ylabel: str, path: Optional[str] = None, title: str = "", ax=None,
                xlabel: str = "epoch", confidence: float = 0.95, x: Optional[dict] = None):
    """Plot ``{label: values [experiments, points]}`` as means with confidence bands, against the
    point index, or against ``x[label]`` (``[points]``, e.g. env steps spent) when given; into
    ``ax``, or into a new figure saved to ``path`` (made outside pyplot: the session's backend is
    left alone)."""
    own = ax is None
    if own:
        from matplotlib.figure import Figure

        fig = Figure(figsize=(6, 4))
        ax = fig.subplots()
    for label, values in curves.items():
        values = np.asarray(values)
        mean, half = mean_and_ci(values, confidence)
        xs = np.arange(values.shape[1]) if x is None else np.asarray(x[label])
        line, = ax.plot(xs, mean, label=f"{label} (n={values.shape[0]})")
        ax.fill_between(xs, mean - half, mean + half, color=line.get_color(), alpha=0.25, linewidth=0)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    if title:
        ax.set_title(title, fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    if own:
        fig.tight_layout()
        if path is not None:
            fig.savefig(path, dpi=120)
    return ax


def plot_run(J: np.ndarray, L: np.ndarray, label: str, out_dir: str, names: Sequence[str] = ("J.png", "L.png")):
    """The two figures of a run: J and L per evaluation point with 95 % bands."""
    import os

    plot_curves({label: J}, "J (discounted return, γ = 0.99)", os.path.join(out_dir, names[0]),
                title=f"{label}: mean J, 95 % Student-t band")
    plot_curves({label: L}, "episode length (env steps)", os.path.join(out_dir, names[1]),
                title=f"{label}: mean episode length, 95 % Student-t band")
