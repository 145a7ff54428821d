"""The figure functions leave the session's matplotlib alone: they draw on figures made outside
pyplot, so a notebook's inline backend (or any other) is neither switched nor left with open figures."""
import matplotlib
import numpy as np
import pytest

from hrljax.figures import curves_figure, high_level_figure, trajectory_figure
from hrljax.plotting import plot_curves, plot_run


@pytest.fixture
def pdf_backend():
    """A backend other than Agg in force (the functions used to switch to Agg)."""
    import matplotlib.pyplot as plt

    before = matplotlib.get_backend()
    plt.switch_backend("pdf")
    yield plt
    plt.switch_backend(before)


def _is_png(path) -> bool:
    with open(path, "rb") as f:
        return f.read(8) == b"\x89PNG\r\n\x1a\n"


def test_figures_keep_the_backend_and_open_no_pyplot_figure(pdf_backend, tmp_path):
    plt = pdf_backend
    rng = np.random.default_rng(0)
    J, L = rng.normal(size=(5, 4)), rng.uniform(1, 9, size=(5, 4))
    traj = np.full((2, 3, 6, 4), np.nan)
    traj[:, :, :4, :2] = rng.uniform(0, 150, size=(2, 3, 4, 2))
    fits = np.concatenate([rng.uniform(50, 100, size=(5, 3, 2)), rng.uniform(1, 40, size=(5, 3, 2))], axis=2)
    paths = [curves_figure({"a": J, "b": J + 1}, "J", str(tmp_path / "c.png")),
             trajectory_figure(traj, [0, 2], 150.0, [100, 120], [120, 100], str(tmp_path / "t.png")),
             high_level_figure(fits, 150.0, [100, 120], [120, 100], str(tmp_path / "h.png"), initial=(75, 75, 40, 40))]
    plot_curves({"a": L}, "L", str(tmp_path / "p.png"))
    plot_run(J, L, "run", str(tmp_path))
    paths += [str(tmp_path / n) for n in ("p.png", "J.png", "L.png")]
    assert all(_is_png(p) for p in paths)
    assert matplotlib.get_backend() == "pdf"
    assert plt.get_fignums() == []
