"""The thesis's chapter-5 figures from recorded arrays.

* :func:`curves_figure` — mean J or L per epoch with 95 % Student-t bands, several campaigns on
  one axis (Fig. 5.5–5.9, 5.20–5.21), via :func:`hrljax.plotting.plot_curves`;
* :func:`trajectory_figure` — the last evaluation episodes of one experiment after chosen epochs,
  drawn on the map with the gate (Fig. 5.10–5.16, 5.22–5.23);
* :func:`high_level_figure` — the high-level policy's mean reference point over fits (left, a 3-D
  path: fit, mu_x, mu_y) and its ±2σ ellipses (width 4σ_x, height 4σ_y) at the first, middle and
  last fit (right), both averaged over experiments (Fig. 5.17–5.19, 5.24–5.25).

Every function takes plain numpy arrays and writes one PNG; nothing here runs an experiment.
"""
from __future__ import annotations

from typing import Mapping, Optional, Sequence

import numpy as np


def _figure(figsize):
    """A figure outside pyplot: drawing and saving it neither switches nor uses the session's
    backend (a notebook keeps its inline figures), and nothing needs closing."""
    from matplotlib.figure import Figure

    return Figure(figsize=figsize)


def curves_figure(curves: Mapping[str, np.ndarray], ylabel: str, path: str, title: str = "") -> str:
    """``{label: values [experiments, points]}`` (rows to average only) -> one PNG at ``path``."""
    from hrljax.plotting import plot_curves

    plot_curves(dict(curves), ylabel, path, title=title)
    return path


def _draw_map(ax, field: float, gate_start, gate_end):
    ax.plot([0, field, field, 0, 0], [0, 0, field, field, 0], color="grey", linewidth=1.0)
    ax.plot([gate_start[0], gate_end[0]], [gate_start[1], gate_end[1]], color="black", linewidth=4.0,
            solid_capstyle="butt", label="gate", zorder=5)
    pad = 0.05 * field
    ax.set_xlim(-pad, field + pad)
    ax.set_ylim(-pad, field + pad)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")


def trajectory_figure(trajectories: np.ndarray, points: Sequence[int], field: float, gate_start, gate_end,
                      path: str, title: str = "") -> str:
    """Trajectories ``[len(points), episodes, samples, obs]`` (NaN-padded; obs[0:2] = x, y).

    One panel per evaluation point (``points[k]`` = the epoch after which that evaluation ran;
    0 = before learning), each episode a line from its start (dot) to its end (cross).
    """
    trajectories = np.asarray(trajectories, dtype=float)
    n = len(points)
    cols = min(n, 4)
    rows = int(np.ceil(n / cols)) if n else 1
    fig = _figure((max(3.6 * cols, 7.0), 3.6 * rows + 0.6))
    axes = fig.subplots(rows, cols, squeeze=False)
    for k, point in enumerate(points):
        ax = axes[k // cols][k % cols]
        _draw_map(ax, field, gate_start, gate_end)
        for e, ep in enumerate(trajectories[k]):
            keep = np.all(np.isfinite(ep[:, :2]), axis=1)
            xy = ep[keep, :2]
            if len(xy) == 0:
                continue
            line, = ax.plot(xy[:, 0], xy[:, 1], linewidth=1.0, alpha=0.9)
            ax.plot(xy[0, 0], xy[0, 1], "o", color=line.get_color(), markersize=3)
            ax.plot(xy[-1, 0], xy[-1, 1], "x", color=line.get_color(), markersize=5)
        ax.set_title(f"epoch {point}" + (" (before learning)" if point == 0 else ""), fontsize=9)
    for k in range(n, rows * cols):
        axes[k // cols][k % cols].axis("off")
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    return path


def mean_fit_path(fits: np.ndarray) -> np.ndarray:
    """``[experiments, fits, d]`` NaN-padded -> ``[fits, d]``: mean over the experiments that have
    that fit (the thesis NaN-pads the histories to equal length and averages)."""
    fits = np.asarray(fits, dtype=float)
    if fits.size == 0:
        return np.zeros((0, fits.shape[-1] if fits.ndim == 3 else 0))
    count = np.sum(np.isfinite(fits), axis=0)
    total = np.nansum(fits, axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = np.where(count > 0, total / np.maximum(count, 1), np.nan)
    keep = np.any(np.isfinite(mean), axis=1)
    return mean[: (np.flatnonzero(keep)[-1] + 1) if keep.any() else 0]


def high_level_figure(fits: np.ndarray, field: float, gate_start, gate_end, path: str, title: str = "",
                      initial: Optional[Sequence[float]] = None) -> str:
    """High-level parameters ``[experiments, fits, 4]`` = (mu_x, mu_y, sigma_x, sigma_y) after each fit.

    Left: the mean path over fits (3-D: fit index, mu_x, mu_y). Right: the map with the gate and
    the ±2σ ellipses (width 4|σ_x|, height 4|σ_y|) of the mean distribution at the first (green),
    middle (blue) and last (red) fit; ``initial`` (mu_x, mu_y, sigma_x, sigma_y) adds the initial
    distribution dashed.
    """
    from matplotlib.patches import Ellipse

    mean = mean_fit_path(fits)
    fig = _figure((10, 4.6))
    ax3 = fig.add_subplot(1, 2, 1, projection="3d")
    ax = fig.add_subplot(1, 2, 2)
    _draw_map(ax, field, gate_start, gate_end)
    if len(mean):
        idx = np.arange(1, len(mean) + 1)
        ax3.plot(idx, mean[:, 0], mean[:, 1], color="tab:blue")
        ax3.scatter([idx[0]], [mean[0, 0]], [mean[0, 1]], color="tab:green", s=12)
        ax3.scatter([idx[-1]], [mean[-1, 0]], [mean[-1, 1]], color="tab:red", s=12)
        picks = [("first fit", 0, "tab:green"), ("middle fit", (len(mean) - 1) // 2, "tab:blue"),
                 ("last fit", len(mean) - 1, "tab:red")]
        if initial is not None:
            mx, my, sx, sy = initial
            ax.add_patch(Ellipse((mx, my), 4 * abs(sx), 4 * abs(sy), fill=False, linestyle="--",
                                 edgecolor="grey", label="initial"))
        for label, i, color in picks:
            mx, my, sx, sy = mean[i, :4]
            if not np.all(np.isfinite([mx, my, sx, sy])):
                continue
            ax.add_patch(Ellipse((mx, my), 4 * abs(sx), 4 * abs(sy), fill=False, edgecolor=color, linewidth=1.5,
                                 label=f"{label} ({i + 1}): σ = ({abs(sx):.1f}, {abs(sy):.1f})"))
            ax.plot(mx, my, "+", color=color)
        ax.plot(mean[:, 0], mean[:, 1], color="black", linewidth=0.8, alpha=0.6, label="mean path")
        shown = [mean[i, :4] for _, i, _ in picks] + ([np.asarray(initial, float)] if initial is not None else [])
        shown = np.array([v for v in shown if np.all(np.isfinite(v))])
        if len(shown):
            pad = 0.05 * field
            lo_x = min(-pad, float(np.min(shown[:, 0] - 2 * np.abs(shown[:, 2]))))
            hi_x = max(field + pad, float(np.max(shown[:, 0] + 2 * np.abs(shown[:, 2]))))
            lo_y = min(-pad, float(np.min(shown[:, 1] - 2 * np.abs(shown[:, 3]))))
            hi_y = max(field + pad, float(np.max(shown[:, 1] + 2 * np.abs(shown[:, 3]))))
            ax.set_xlim(lo_x, hi_x)
            ax.set_ylim(lo_y, hi_y)
    ax3.set_xlabel("fit")
    ax3.set_ylabel("μx")
    ax3.set_zlabel("μy")
    ax3.set_title("mean of the high-level policy", fontsize=9)
    ax.set_title("±2σ regions of the reference point", fontsize=9)
    ax.legend(fontsize=7, loc="lower right")
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    return path
