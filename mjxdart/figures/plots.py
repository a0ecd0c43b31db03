"""Every figure mjxdart writes, in one style: a drawn regulation dartboard with the hit, joint
trajectories against the preset's limits. Host-side (numpy + matplotlib, Agg backend: no display).

All functions take plain arrays or a validated plan dict (mjxdart.io.plan_io.read_plan) and write a PNG
atomically (temp file, then rename); none imports jax or mujoco.
"""

from __future__ import annotations

import os
import pathlib

import numpy as np

from mjxdart.physics import board as board_mod

STYLE = {
    "figure.dpi": 110,
    "font.size": 9,
    "axes.grid": True,
    "grid.alpha": 0.3,
    "axes.spines.top": False,
    "axes.spines.right": False,
    "legend.frameon": False,
}
HIT_COLOUR = "#1f77b4"
LIMIT_COLOUR = "#d62728"
_BOARD_RED, _BOARD_GREEN, _BOARD_BLACK, _BOARD_CREAM = "#c8102e", "#00843d", "#1a1a1a", "#f3e5c0"


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    plt.rcParams.update(STYLE)
    return plt


def _save(fig, path) -> None:
    path = pathlib.Path(path)
    tmp = path.with_name(f".{path.stem}.partial{path.suffix}")
    fig.savefig(tmp, bbox_inches="tight")
    os.replace(tmp, path)


def draw_dartboard(ax, scale: float = 1e3) -> None:
    """Draws the regulation board in board coordinates (x right, y up; units of 1/scale m, default mm):
    20 sectors in the regulation order with alternating colours, treble and double rings, both bulls."""
    from matplotlib.patches import Circle, Wedge

    rings = [  # (outer radius, inner radius, colours of even / odd sectors)
        (board_mod.DOUBLE_OUTER_R, board_mod.DOUBLE_INNER_R, (_BOARD_RED, _BOARD_GREEN)),
        (board_mod.DOUBLE_INNER_R, board_mod.TREBLE_OUTER_R, (_BOARD_BLACK, _BOARD_CREAM)),
        (board_mod.TREBLE_OUTER_R, board_mod.TREBLE_INNER_R, (_BOARD_RED, _BOARD_GREEN)),
        (board_mod.TREBLE_INNER_R, board_mod.OUTER_BULL_R, (_BOARD_BLACK, _BOARD_CREAM)),
    ]
    ax.add_patch(Circle((0, 0), board_mod.BOARD_RADIUS * scale, color="#222222", zorder=0))
    for i, sector in enumerate(board_mod.SECTORS):
        # Sector i is centred i * 18 deg clockwise from the top; matplotlib angles run counter-clockwise from +x.
        centre = 90.0 - 18.0 * i
        for r_out, r_in, colours in rings:
            ax.add_patch(Wedge((0, 0), r_out * scale, centre - 9, centre + 9, width=(r_out - r_in) * scale,
                               color=colours[i % 2], lw=0.3, ec="#888888", zorder=1))  # fmt: skip
        r_label = 0.195 * scale
        a = np.radians(centre)
        ax.text(r_label * np.cos(a), r_label * np.sin(a), str(sector), color="white", ha="center", va="center",
                fontsize=7, zorder=2)  # fmt: skip
    ax.add_patch(Circle((0, 0), board_mod.OUTER_BULL_R * scale, color=_BOARD_GREEN, zorder=2))
    ax.add_patch(Circle((0, 0), board_mod.INNER_BULL_R * scale, color=_BOARD_RED, zorder=3))
    lim = board_mod.BOARD_RADIUS * scale * 1.05
    ax.set_xlim(-lim, lim)
    ax.set_ylim(-lim, lim)
    ax.set_aspect("equal")
    ax.grid(False)


def plot_hits(path, hits_board: np.ndarray, labels=None, title: str = "") -> None:
    """Hit points (n, 2) m in board coordinates on the drawn board; a miss outside the board is drawn
    at the edge as an arrow pointing where it went."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(4.6, 4.6))
    draw_dartboard(ax)
    hits = np.atleast_2d(np.asarray(hits_board, float)) * 1e3
    labels = labels or [None] * len(hits)
    edge = board_mod.BOARD_RADIUS * 1e3
    labelled_marker = False  # a legend only for labelled markers (a miss's label is in its arrow's box)
    for (x, y), label in zip(hits, labels, strict=True):
        if not np.all(np.isfinite([x, y])):
            continue
        r = float(np.hypot(x, y))
        if r <= edge:
            ax.plot(x, y, "x", color="white", ms=9, mew=2.5, zorder=5)
            ax.plot(x, y, "x", color=HIT_COLOUR, ms=8, mew=1.5, zorder=6, label=label)
            labelled_marker |= bool(label)
        else:
            u = np.array([x, y]) / r
            ax.annotate(f"{label + chr(10) if label else ''}{r:.0f} mm off", xy=u * edge * 0.99, xytext=u * edge * 0.45,
                        ha="center", va="center", arrowprops=dict(arrowstyle="->", color=HIT_COLOUR, lw=1.5),
                        fontsize=7, zorder=6, bbox=dict(boxstyle="round", fc="white", ec=HIT_COLOUR, alpha=0.9))  # fmt: skip
    ax.set_xlabel("board x, mm")
    ax.set_ylabel("board y, mm")
    ax.set_title(title)
    if labelled_marker:
        ax.legend(loc="lower right", fontsize=7)
    _save(fig, path)
    plt.close(fig)


def plot_joints(path, t: np.ndarray, q: np.ndarray, qd: np.ndarray, position_limit, velocity_limit,
                release_time: float | None = None, title: str = "") -> None:  # fmt: skip
    """Joint angles (N, 7) rad and speeds (N, 7) rad/s against time (N,) s with the limits drawn."""
    plt = _pyplot()
    fig, axes = plt.subplots(2, 7, figsize=(15, 4.2), sharex=True)
    for i in range(7):
        for row, (y, lim, unit) in enumerate([(q, position_limit, "rad"), (qd, velocity_limit, "rad/s")]):
            ax = axes[row, i]
            ax.plot(t, y[:, i], color=HIT_COLOUR, lw=1.2)
            ax.axhline(lim[i], color=LIMIT_COLOUR, lw=0.8, ls="--")
            ax.axhline(-lim[i], color=LIMIT_COLOUR, lw=0.8, ls="--")
            if release_time is not None:
                ax.axvline(release_time, color="k", lw=0.6, alpha=0.5)
            if row == 0:
                ax.set_title(f"J{i + 1}")
            if i == 0:
                ax.set_ylabel(("q" if row == 0 else "qd") + f", {unit}")
            if row == 1:
                ax.set_xlabel("t, s")
    fig.suptitle(title or "joint trajectories (dashed: limits; vertical: release)")
    _save(fig, path)
    plt.close(fig)


def plot_sweep_heatmap(path, centres: np.ndarray, panels: dict, title: str = "", unit: str = "mm",
                       vmin: float = 0.1, vmax: float = 3000.0, missing_labels: dict | None = None) -> None:  # fmt: skip
    """Board sweeps: one panel per entry of `panels` (name -> (n,) values, e.g. radial error in mm; NaN or
    inf = no value, drawn grey and labelled missing_labels[name], default "miss"), over the board
    centres (n, 2+) m laid out on their (x, y) grid (x away from the robot, y to its left). Log colour
    scale from vmin to vmax; each cell is annotated with its value."""
    from matplotlib.colors import LogNorm

    plt = _pyplot()
    c = np.asarray(centres, float)[:, :2]
    xs, ys = np.unique(c[:, 0]), np.unique(c[:, 1])
    fig, axes = plt.subplots(1, len(panels), figsize=(1.2 + 4.4 * len(panels), 1.5 + 0.75 * len(xs)), squeeze=False)
    norm = LogNorm(vmin=vmin, vmax=vmax)
    im = None
    for ax, (name, values) in zip(axes[0], panels.items(), strict=True):
        grid = np.full((len(xs), len(ys)), np.nan)
        for (x, y), v in zip(c, np.asarray(values, float), strict=True):
            grid[np.searchsorted(xs, x), np.searchsorted(ys, y)] = v if np.isfinite(v) else np.nan
        ax.set_facecolor("#d0d0d0")
        im = ax.imshow(np.clip(grid, vmin, vmax), origin="lower", cmap="viridis", norm=norm, aspect="auto",
                       extent=(-0.5, len(ys) - 0.5, -0.5, len(xs) - 0.5))  # fmt: skip
        for i in range(len(xs)):
            for j in range(len(ys)):
                inside = any(np.isclose(c[:, 0], xs[i]) & np.isclose(c[:, 1], ys[j]))
                v = grid[i, j]
                missing = (missing_labels or {}).get(name, "miss")
                text = (missing if inside else "") if not np.isfinite(v) else (f"{v:.2g}" if v < 10 else f"{v:.0f}")
                ax.text(j, i, text, ha="center", va="center", fontsize=7,
                        color="white" if np.isfinite(v) and norm(v) < 0.6 else "black")  # fmt: skip
        ax.set_xticks(range(len(ys)), [f"{y:+.1f}" for y in ys])
        ax.set_yticks(range(len(xs)), [f"{x:.1f}" for x in xs])
        ax.set_xlabel("board centre y, m")
        if ax is axes[0, 0]:
            ax.set_ylabel("board centre x (distance), m")
        ax.set_title(name, fontsize=8)
        ax.grid(False)
    fig.colorbar(im, ax=axes[0].tolist(), label=unit, shrink=0.9)
    if title:
        fig.suptitle(title, y=1.02)
    _save(fig, path)
    plt.close(fig)


def plot_paper_diagnostics(path, t_after: np.ndarray, path_error: np.ndarray, t: np.ndarray, slip_angle: np.ndarray,
                           slip_translation: np.ndarray, open_time: float, title: str = "") -> None:  # fmt: skip
    """The seed paper's Figs. 5-7 for one throw: (5) distance between the predicted and the simulated
    dart path after the planned release (t_after (n,) s, path_error (n,) m); (6) angle between the
    dart and its grasp pose (slip_angle (N,) rad) and (7) translation of the dart in the grasp
    (slip_translation (N,) m) during the ramp (t (N,) s), with the opening command marked."""
    plt = _pyplot()
    fig, ax = plt.subplots(1, 3, figsize=(14, 3.8))
    ax[0].plot(t_after, np.asarray(path_error) * 100, color=HIT_COLOUR)
    ax[0].set(xlabel="time after the planned release, s", ylabel="predicted vs simulated dart path, cm",
              title="Fig. 5 analogue: flight prediction")  # fmt: skip
    ax[1].plot(t, np.degrees(slip_angle), color=HIT_COLOUR)
    ax[1].set(xlabel="time, s", ylabel="dart vs grasp angle, deg", title="Fig. 6 analogue: grasp rotation")
    ax[2].plot(t, np.asarray(slip_translation) * 1e3, color=HIT_COLOUR)
    ax[2].set(xlabel="time, s", ylabel="dart vs grasp translation, mm", title="Fig. 7 analogue: grasp slip")
    for a in ax[1:]:
        a.axvline(open_time, color=LIMIT_COLOUR, ls=":", lw=1, label="opening commanded")
        a.legend(fontsize=8)
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    _save(fig, path)
    plt.close(fig)
