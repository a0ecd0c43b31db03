"""Figures (mjxdart.figures.plots): the drawn board puts each sector where board.score says it is."""

import numpy as np
from PIL import Image

from mjxdart.figures import plots
from mjxdart.physics import board


def _pixel_colour_at(path, xy_mm):
    """RGB of the rendered board image at a board point (the axes span +-1.05 board radii)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    # the figure's own dpi = the saved one (plots.STYLE, set by any earlier plots call in the process,
    # has 110: transData would then map to another pixel grid than the 100 dpi file's)
    fig, ax = plt.subplots(figsize=(4, 4), dpi=100)
    plots.draw_dartboard(ax)
    ax.set_axis_off()
    fig.savefig(path, dpi=100)
    px = ax.transData.transform(np.atleast_2d(xy_mm))
    plt.close(fig)
    img = np.asarray(Image.open(path).convert("RGB"))
    h = img.shape[0]
    return [img[int(round(h - y)), int(round(x))] for x, y in px]


def test_drawn_board_matches_scoring(tmp_path):
    """Treble and double ring points are red for even sector positions (20 at the top) and green for odd;
    the inner bull is red, the outer bull green; points follow the scoring function's sectors."""
    pts, expect = [], []
    for i, sector in enumerate(board.SECTORS):
        a = np.radians(90.0 - 18.0 * i)
        for r in (0.103, 0.166):  # mid treble, mid double
            p = np.array([np.cos(a), np.sin(a)]) * r
            assert int(board.score(p)[1]) == int(sector)
            pts.append(p * 1e3)
            expect.append("red" if i % 2 == 0 else "green")
    pts += [np.zeros(2), np.array([0.0, 0.011e3])]
    expect += ["red", "green"]
    cols = _pixel_colour_at(tmp_path / "b.png", np.array(pts))
    for c, e in zip(cols, expect, strict=True):
        r, g, _ = (int(v) for v in c)
        assert (r > g + 60) if e == "red" else (g > r + 60), (c, e)


def test_hit_and_joint_figures_are_written(tmp_path):
    plots.plot_hits(tmp_path / "hit.png", np.array([[0.01, -0.02], [0.5, 0.4], [np.nan, np.nan]]), ["a", "b", "c"])
    t = np.linspace(0, 1, 50)
    q = np.sin(t)[:, None] * np.ones(7)
    plots.plot_joints(tmp_path / "j.png", t, q, np.cos(t)[:, None] * np.ones(7), np.full(7, 2.0), np.full(7, 3.0), 0.5)
    for f in ("hit.png", "j.png"):
        assert Image.open(tmp_path / f).size[0] > 300
    assert not list(tmp_path.glob(".*partial*"))


def test_a_labelled_miss_alone_draws_its_arrow_without_an_empty_legend(tmp_path):
    """A miss off the board carries its label in its arrow's box: no legend then, and no matplotlib
    warning about a legend without artists (a small-budget main job's miss raised one)."""
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        plots.plot_hits(tmp_path / "miss.png", np.array([[0.5, 0.4]]), ["simulated"])
    assert Image.open(tmp_path / "miss.png").size[0] > 300


def test_sweep_heatmap_puts_each_board_in_its_cell(tmp_path):
    """A 2 x 3 grid with one missing board and one miss (inf): the file is written, and each cell's
    colour orders like its value (small errors dark in viridis, large bright)."""
    centres = np.array([[1.8, -0.3, 1.5], [1.8, 0.0, 1.5], [1.8, 0.3, 1.5], [2.2, -0.3, 1.5], [2.2, 0.0, 1.5]])
    values = np.array([0.2, 5.0, 200.0, 2000.0, np.inf])
    path = tmp_path / "sweep.png"
    plots.plot_sweep_heatmap(path, centres, {"errors": values}, title="test")
    img = np.asarray(Image.open(path).convert("RGB")).astype(float)
    assert img.shape[0] > 100 and img.shape[1] > 100
    assert not list(tmp_path.glob(".*partial*"))
    import matplotlib
    from matplotlib.colors import LogNorm

    norm, cmap = LogNorm(vmin=0.1, vmax=3000.0), matplotlib.colormaps["viridis"]
    panel = img[:, : int(0.62 * img.shape[1])]  # left of the colour bar
    for v in (0.2, 200.0, 2000.0):  # each finite board's colour is in its panel
        want = np.array(cmap(norm(v))[:3]) * 255
        assert np.min(np.linalg.norm(panel - want, axis=2)) < 12, v
    unused = np.array(cmap(norm(20.0))[:3]) * 255  # no board has 20 mm: its colour is only in the bar
    assert np.min(np.linalg.norm(panel - unused, axis=2)) > 12


def test_paper_diagnostics_figure_is_written(tmp_path):
    t = np.linspace(0, 0.4, 400)
    path = tmp_path / "paper.png"
    plots.plot_paper_diagnostics(path, t[:200], 0.01 * t[:200], t, 0.01 * np.sin(t), 1e-4 * t, 0.3, title="x")
    with Image.open(path) as im:
        assert im.size[0] > 800
    assert not list(tmp_path.glob(".*partial*"))
