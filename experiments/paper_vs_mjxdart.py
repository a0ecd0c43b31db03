"""The seed paper's pipeline against mjxdart's, on the same boards, both simulated in full MJX.

* paper: Eq. (2) against the ballistic (vacuum) flight model with the paper preset's limits and the
  paper's release box, no ramp-room rows and no drag aim-off; the cheapest feasible start (or the least
  violating one) is thrown with the paper's configuration-space linear ramp (`paper_linear`: constant
  acceleration up to the release, constant deceleration after it), its endpoint search up to a joint
  limit or a self-collision and the 0.3 m follow-through cap (trajectory.linear_endpoints); the opening
  is commanded rollout.RELEASE_DELAY before the release; no refinement.
* mjxdart: `search.solve_throw` with its defaults (the `mjxdart throw` main job).

Boards face the robot at 1.5 m height, x 1.8-2.4 m, y -0.5-0.3 m (20 by default; the seed paper's
default board among them). Each board's row is appended to `paper_vs_mjxdart_<device>.jsonl` as soon
as it exists, and a rerun skips the boards already there (interrupt it freely). Then the figure:
error distributions of both pipelines and their hits on a drawn board.

    python experiments/paper_vs_mjxdart.py [--boards 20] [--starts 256] [--out experiments/results]
"""

from __future__ import annotations

import argparse
import itertools
import pathlib
import time

import jax
import jax.numpy as jnp
import numpy as np

from mjxdart.io import journal
from mjxdart.optim import search
from mjxdart.physics import board as board_mod
from mjxdart.physics import collision, flight, kinematics, rollout
from mjxdart.physics import drag as drag_mod
from mjxdart.physics import scene as scene_mod
from mjxdart.planning import release, trajectory
from mjxdart.planning.limits import get_limits
from mjxdart.runtime.process import configure_process

configure_process()  # the XLA:CPU flag and full matmul precision for this script (mjxdart.runtime.process)

FOLLOW_CAP = 0.3  # m of tool travel after the release (the paper's proposed cap)
GRID = list(itertools.product((2.0, 1.8, 2.2, 2.4), (-0.3, -0.5, -0.1, 0.1, 0.3)))


def boards(n: int):
    """The first n board centres of the grid (the default board first)."""
    return [(x, y, 1.5) for x, y in GRID[:n]]


class PaperPipeline:
    """Ballistic Eq. (2) + configuration-space linear ramp + one MJX rollout, compiled once."""

    def __init__(self, scene, n_starts: int):
        self.scene, self.n_starts = scene, n_starts
        self.chain, self.body = kinematics.chain_from_scene(scene), flight.dart_body_from_scene(scene)
        self.limits = get_limits("paper")
        self.problem = jax.tree.map(jnp.asarray, release.ReleaseProblem.from_limits(self.limits))
        self.solver = release.make_solver(self.chain, self.body)
        checker = collision.build_checker(scene)
        clear = lambda q: collision.self_clearance(checker, q)  # noqa: E731
        chain, lim = self.chain, jnp.asarray(self.limits.position, jnp.float32)

        def endpoints(z):
            speed = jnp.linalg.norm(kinematics.tool_velocity(chain, z[:7], z[7:])[0])
            return trajectory.linear_endpoints(z[:7], z[7:], lim, clear, speed, FOLLOW_CAP)

        self.endpoints = jax.jit(endpoints)
        self.drag = drag_mod.WeathervaneDrag()
        self._sim = {}

    def throw(self, key, centre) -> dict:
        board = jax.tree.map(jnp.asarray, board_mod.board_at(centre))
        target = release.ReleaseTarget(board, jnp.zeros(2))
        res = self.solver(self.problem, target, release.starts(key, self.problem, self.chain, target, self.n_starts))
        mv = np.nan_to_num(np.asarray(res.max_violation), nan=np.inf)
        feas = np.nonzero(mv <= 1e-5)[0]
        j = int(feas[np.argmin(np.asarray(res.cost)[feas])]) if len(feas) else int(np.argmin(mv))
        z = jnp.asarray(res.z[j], jnp.float32)
        t_up, t_down = (max(float(t), 1e-3) for t in self.endpoints(z))
        params = trajectory.ThrowParams(z[:7], z[7:], jnp.float32(t_up), jnp.float32(0.0), jnp.float32(t_down),
                                        jnp.float32(rollout.RELEASE_DELAY))  # fmt: skip
        horizon = float(np.ceil((t_up + 0.02) / 0.1) * 0.1)  # release segment, rounded: few compiles
        cfg = search.rollout_config(horizon, "paper_linear", self.scene.timestep)
        if cfg not in self._sim:
            self._sim[cfg] = rollout.throw_program(self.scene, self.chain, cfg)
        widen = lambda t: jax.tree.map(lambda x: jnp.asarray(x)[None], t)  # noqa: E731
        r = jax.tree.map(lambda x: x[0], self._sim[cfg](widen(params), widen(board), self.drag))
        rep = rollout.ramp_limit_report(self.scene, params, self.limits, "paper_linear")
        return dict(nlp_feasible=bool(len(feas)), nlp_violation=float(mv[j]), t_up=t_up, t_down=t_down,
                    **_outcome(r, rep))  # fmt: skip


def _outcome(r, rep) -> dict:
    err = float(r.error)
    return dict(
        error_mm=err * 1e3 if np.isfinite(err) else None,
        hit_board_m=[float(x) for x in np.asarray(r.hit_board)] if np.isfinite(err) else None,
        on_board=bool(~np.asarray(r.missed_board)),
        flags=[k for k in ("contact_after_release", "torque_saturated", "not_released", "diverged") if bool(getattr(r, k))],
        limits_violated=list(rep.violated),
    )


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--boards", type=int, default=20)
    ap.add_argument("--starts", type=int, default=256)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default="experiments/results")
    args = ap.parse_args(argv)
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    tag = "gpu" if jax.default_backend() == "gpu" else "cpu"
    rows_path = out / f"paper_vs_mjxdart_{tag}.jsonl"
    done = {tuple(r["board"]) for r in journal.read(rows_path)}
    scene = scene_mod.load_scene()
    paper = PaperPipeline(scene, args.starts)
    options = search.SearchOptions(n_starts=args.starts, kind="trapezoid", physics_substeps=1)  # the 1 ms search
    limits = get_limits("paper")
    for i, centre in enumerate(boards(args.boards)):
        if tuple(centre) in done:
            continue
        key = jax.random.fold_in(jax.random.PRNGKey(args.seed), i)
        t = time.perf_counter()
        row = {"board": list(centre), "device": jax.devices()[0].device_kind, "paper": paper.throw(key, centre)}
        row["paper"]["wall_s"] = time.perf_counter() - t
        t = time.perf_counter()
        plan, r, stats = search.solve_throw(key, board_mod.board_at(centre), limits, options, paper.drag, scene, lambda s: None)
        row["mjxdart"] = dict(**_outcome(r, plan.limit_report), rollouts=stats["rollouts"], wall_s=time.perf_counter() - t)
        journal.append(rows_path, row)  # one line per board: an interrupted run keeps every finished board
        print(f"board {centre}: paper {row['paper']['error_mm']} mm, mjxdart {row['mjxdart']['error_mm']} mm", flush=True)
    figure(rows_path, out.parent / "figures" / f"paper_vs_mjxdart_{tag}.png")


def figure(rows_path: pathlib.Path, png: pathlib.Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from mjxdart.figures import plots

    rows = journal.read(rows_path)
    err = lambda r, name: np.inf if r[name]["error_mm"] is None else r[name]["error_mm"]  # noqa: E731
    plots.plot_sweep_heatmap(
        png.with_name(png.stem + "_sweep.png"), np.array([r["board"] for r in rows]),
        {"paper: ballistic Eq. (2) + linear ramp": [err(r, "paper") for r in rows],
         "mjxdart: drag NLP + trapezoid + closed loop": [err(r, "mjxdart") for r in rows]},
        title=f"simulated radial error (full MJX), {len(rows)} boards facing the robot at 1.5 m; {rows[0]['device']}",
    )  # fmt: skip
    with plt.rc_context(plots.STYLE):
        fig, (ax0, ax1) = plt.subplots(1, 2, figsize=(11, 4.6))
        for name, colour in (("paper", "tab:red"), ("mjxdart", "tab:blue")):
            e = np.array([r[name]["error_mm"] if r[name]["error_mm"] is not None else np.inf for r in rows])
            s = np.sort(e)
            ax0.step(np.where(np.isfinite(s), s, 1e4), np.arange(1, len(s) + 1) / len(s), where="post", color=colour,
                     label=f"{name}: median {np.median(e):.1f} mm, on board {np.mean([r[name]['on_board'] for r in rows]):.0%}")  # fmt: skip
            hits = np.array([r[name]["hit_board_m"] for r in rows if r[name]["hit_board_m"] is not None]).reshape(-1, 2)
            ax1.plot(hits[:, 0] * 1e3, hits[:, 1] * 1e3, "o", ms=4, color=colour, label=name, zorder=5)
        ax0.set(xscale="log", xlabel="radial error, mm (simulated, full MJX)", ylabel="fraction of boards",
                title=f"{len(rows)} boards")  # fmt: skip
        ax0.legend(loc="lower right", fontsize=8)
        plots.draw_dartboard(ax1)
        ax1.legend(loc="upper right", fontsize=8)
        png.parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(png, dpi=120, bbox_inches="tight")
        plt.close(fig)


if __name__ == "__main__":
    main()
