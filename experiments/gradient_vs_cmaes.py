"""Gradient refinement vs CMA-ES vs random search over full MJX rollouts, on the same targets.

For each board, `search.first_rollout` gives k candidate throws and their first batched rollout (release
NLP, drag aim-off, trapezoid ramps, grasp, WSG release, drag flight). From that same starting point:

* gauss-newton: the closed loop of `mjxdart throw` (search._refine_gauss_newton): each lane's release
  joint velocities take the damped Gauss-Newton step on its SIMULATED miss, with the Jacobian of the
  differentiable drag flight predictor (forward mode, 7 tangents; the MJX rollout is not
  differentiated); one batched rollout of the k lanes per iteration.
* cmaes: search._refine_cmaes, CMA-ES over (release joint velocities, gripper-open time) with one
  population member per rollout, k rollouts per generation.
* random: the same k rollouts per generation drawn from a fixed Gaussian around the best first-rollout
  lane (CMA-ES's initial distribution, never adapted), best kept.

Every rollout each method runs is recorded (`sim` is wrapped): best error and best CLEAN error (no servo
saturation, no finger recontact, planned ramp within every limit) against rollouts and wall time. The gradient the chosen path uses is
checked against finite differences: (a) the predictor's forward-mode Jacobian against central
differences of the same predictor in float64; (b) against central differences of the full MJX rollout
at several steps (what the contact release and the servos make of it); (c) the hit's sensitivity to the
gripper-open time, which the predictor cannot see.

One JSON line per board in experiments/results/gradient_vs_cmaes_<device>.jsonl (mjxdart.io.journal: a
rerun skips finished boards), then the figure experiments/figures/gradient_vs_cmaes_<device>.png.

    python experiments/gradient_vs_cmaes.py [--boards 4] [--generations 16] [--starts 256] [--candidates 8]
"""

from __future__ import annotations

import argparse
import dataclasses
import pathlib
import time

import jax
import jax.numpy as jnp
import numpy as np

from mjxdart.io import journal
from mjxdart.optim import search
from mjxdart.physics import board as board_mod
from mjxdart.physics import drag as drag_mod
from mjxdart.physics import flight, rollout
from mjxdart.planning.limits import get_limits
from mjxdart.runtime.process import configure_process

configure_process()  # the XLA:CPU flag and full matmul precision for this script (mjxdart.runtime.process)

GRID = [(2.0, -0.3), (1.8, -0.1), (2.2, -0.5), (2.4, 0.1), (1.8, 0.3), (2.2, 0.1), (2.0, 0.3), (2.4, -0.3)]
FD_STEPS = (0.003, 0.01, 0.03)  # rad/s, central differences of the full rollout
FD_OPEN = 0.001  # s, central difference of the gripper-open time


class Recorder:
    """Wraps a batched sim: every call's wall time, errors and clean mask (no servo saturation, no
    recontact, planned ramp within every limit), for one method. The limit check is timed out."""

    def __init__(self, sim, excess):
        self.sim, self.excess, self.t0, self.calls, self.paused = sim, excess, time.perf_counter(), [], 0.0

    def __call__(self, p, b):
        r = self.sim(p, b)
        err = np.asarray(r.error, np.float64)
        t = time.perf_counter()
        ok = np.asarray(self.excess(p)) <= 0
        self.paused += time.perf_counter() - t
        clean = ~np.asarray(r.torque_saturated) & ~np.asarray(r.contact_after_release) & np.asarray(r.valid) & ok
        self.calls.append((time.perf_counter() - self.t0 - self.paused, err, clean))
        return r

    def trace(self, first) -> dict:
        """Running best (all / clean) after each batch, starting from the first rollout `first`."""
        err0, clean0 = first
        best, best_clean = np.nanmin(np.where(np.isfinite(err0), err0, np.inf)), np.min(np.where(clean0, err0, np.inf))
        out = dict(rollouts=[len(err0)], wall_s=[0.0], best_mm=[best * 1e3], best_clean_mm=[best_clean * 1e3])
        n = len(err0)
        for t, err, clean in self.calls:
            n += len(err)
            best = min(best, np.min(np.where(np.isfinite(err), err, np.inf)))
            best_clean = min(best_clean, np.min(np.where(clean & np.isfinite(err), err, np.inf)))
            out["rollouts"].append(n)
            out["wall_s"].append(round(t, 3))
            out["best_mm"].append(best * 1e3)
            out["best_clean_mm"].append(best_clean * 1e3)
        return {k: [None if not np.isfinite(x) else float(x) for x in v] for k, v in out.items()}


def random_search(c: search.Candidates, sim, generations: int, key) -> None:
    """k rollouts per generation from CMA-ES's initial distribution around the best first lane (no
    adaptation); the recorder keeps the best."""
    k = c.options.candidates
    fit = search._fitness(c.results)
    j = int(np.argmin(fit))
    Z = jnp.concatenate([c.params_k.q_release[j : j + 1], c.params_k.v_release[j : j + 1]], axis=1)
    sigma = float(search._cma_sigma(c.gn_step, Z, c.board_j, c.drag, c.results.hit_board[j : j + 1], c.problem_j.v_max)[0])
    base = jax.tree.map(lambda x: jnp.repeat(x[j : j + 1], k, axis=0), c.params_k)
    for _ in range(generations):
        key, sub = jax.random.split(key)
        x = sigma * jax.random.normal(sub, (k, 8), base.v_release.dtype)
        v = jnp.clip(base.v_release + x[:, :7], -c.problem_j.v_max, c.problem_j.v_max)
        lead = jnp.maximum(base.open_lead + search.CMA_OPEN_LEAD_UNIT * x[:, 7], 0.0)
        sim(base.replace(v_release=v, open_lead=lead), c.boards)


def gradient_checks(c: search.Candidates, body) -> dict:
    """Predictor Jacobian (the refinement's gradient path) vs finite differences, at the best first lane."""
    j = int(np.argmin(search._fitness(c.results)))
    q, v = c.params_k.q_release[j], c.params_k.v_release[j]
    J = np.asarray(jax.jacfwd(lambda v: search._predicted_hit(c.chain, body, c.drag, c.board_j, q, v))(v), np.float64)
    with jax.enable_x64(True):
        cast = lambda t: jax.tree.map(lambda x: jnp.asarray(x, jnp.float64), t)  # noqa: E731
        chain64, body64, drag64, board64 = cast(c.chain), cast(body), cast(c.drag), cast(c.board_j)
        q64, v64 = jnp.asarray(q, jnp.float64), jnp.asarray(v, jnp.float64)
        hit = jax.jit(lambda v: search._predicted_hit(chain64, body64, drag64, board64, q64, v))
        h = 1e-5
        J_fd = np.stack([(np.asarray(hit(v64.at[i].add(h))) - np.asarray(hit(v64.at[i].add(-h)))) / (2 * h)
                         for i in range(7)], axis=1)  # fmt: skip
    out = dict(lane=j, jac_predictor=J.tolist(),
               predictor_fd_rel_error=float(np.linalg.norm(J - J_fd) / np.linalg.norm(J_fd)))  # fmt: skip
    # (b) the full rollout, central differences in v (7 joints x 2 signs) and in the gripper-open time
    k = c.options.candidates
    lane = jax.tree.map(lambda x: x[j], c.params_k)
    rows = []
    for h in FD_STEPS:
        for i in range(7):
            for s in (1.0, -1.0):
                rows.append(lane.replace(v_release=lane.v_release.at[i].add(s * h)))
    for s in (1.0, -1.0):
        rows.append(lane.replace(open_lead=lane.open_lead + s * FD_OPEN))
    pad = (-len(rows)) % k
    rows += [lane] * pad
    hits = []
    for b in range(0, len(rows), k):
        batch = jax.tree.map(lambda *xs: jnp.stack(xs), *rows[b : b + k])
        hits.append(np.asarray(c.sim(batch, c.boards).hit_board, np.float64))
    hits = np.concatenate(hits)
    sims = {}
    for n, h in enumerate(FD_STEPS):
        block = hits[n * 14 : (n + 1) * 14]
        Js = np.stack([(block[2 * i] - block[2 * i + 1]) / (2 * h) for i in range(7)], axis=1)
        sims[str(h)] = dict(jac=Js.tolist(), rel_diff_to_predictor=float(np.linalg.norm(J - Js) / np.linalg.norm(Js)),
                            column_cosines=[float(np.dot(J[:, i], Js[:, i]) / (np.linalg.norm(J[:, i]) * np.linalg.norm(Js[:, i]) + 1e-30))
                                            for i in range(7)])  # fmt: skip
    o = len(FD_STEPS) * 14
    out["jac_rollout_fd"] = sims
    out["d_hit_d_open_lead_m_per_s"] = ((hits[o] - hits[o + 1]) / (2 * FD_OPEN)).tolist()
    return out


def run_board(centre, key, args, limits, drag, scene) -> dict:
    options = search.SearchOptions(n_starts=args.starts, candidates=args.candidates, refine_iterations=args.generations,
                                   tol=args.tol, kind="trapezoid", physics_substeps=1)  # the 1 ms search; fmt: skip
    t = time.perf_counter()
    c = search.first_rollout(key, board_mod.board_at(centre), limits, options, drag, scene, lambda s: None)
    row = dict(board=list(centre), device=jax.devices()[0].device_kind, candidates=options.candidates,
               first_rollout_s=round(time.perf_counter() - t, 2), generations=args.generations, tol_mm=args.tol * 1e3)  # fmt: skip
    excess = rollout.batched_limit_excess(c.scene, c.plan_limits, options.kind, c.position_limit)
    first = (np.asarray(c.results.error, np.float64),
             ~np.asarray(c.results.torque_saturated) & ~np.asarray(c.results.contact_after_release)
             & (np.asarray(excess(c.params_k)) <= 0))  # fmt: skip
    body = flight.dart_body_from_scene(scene)
    for name in ("gauss-newton", "cmaes", "random"):
        rec = Recorder(c.sim, excess)
        cc = dataclasses.replace(c, sim=rec, stats=dict(rollouts=0))
        if name == "random":
            random_search(cc, rec, args.generations, jax.random.fold_in(key, 7))
        else:
            search.refine(cc, lambda s: None, method=name)
        row[name] = rec.trace(first)
        print(f"  {name}: best {row[name]['best_mm'][-1]} mm, clean {row[name]['best_clean_mm'][-1]} mm after "
              f"{row[name]['rollouts'][-1]} rollouts, {row[name]['wall_s'][-1]} s", flush=True)  # fmt: skip
    row["gradient_check"] = gradient_checks(c, body)
    return row


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--boards", type=int, default=4)
    ap.add_argument("--generations", type=int, default=16, help="batched rollouts per method after the first")
    ap.add_argument("--starts", type=int, default=256)
    ap.add_argument("--candidates", type=int, default=8)
    ap.add_argument("--tol", type=float, default=2e-4, help="stop a method below this clean error, m")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default="experiments/results")
    args = ap.parse_args(argv)
    from mjxdart.physics import scene as scene_mod

    out = pathlib.Path(args.out)
    tag = "gpu" if jax.default_backend() == "gpu" else "cpu"
    rows_path = out / f"gradient_vs_cmaes_{tag}.jsonl"
    done = {tuple(r["board"]) for r in journal.read(rows_path)}
    scene, limits, drag = scene_mod.load_scene(), get_limits("paper"), drag_mod.WeathervaneDrag()
    for i, (x, y) in enumerate(GRID[: args.boards]):
        centre = (x, y, 1.5)
        if centre in done:
            continue
        print(f"board {centre}", flush=True)
        row = run_board(centre, jax.random.fold_in(jax.random.PRNGKey(args.seed), i), args, limits, drag, scene)
        journal.append(rows_path, row)
    figure(journal.read(rows_path), out.parent / "figures" / f"gradient_vs_cmaes_{tag}.png")


def figure(rows, png: pathlib.Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from mjxdart.figures import plots

    colours = {"gauss-newton": "tab:blue", "cmaes": "tab:orange", "random": "tab:grey"}
    with plt.rc_context(plots.STYLE):
        fig, axes = plt.subplots(1, 3, figsize=(15, 4.4))
        for name, colour in colours.items():
            for n, r in enumerate(rows):
                tr = r[name]
                for key, ls in (("best_mm", "-"), ("best_clean_mm", "--")):
                    e = np.array([np.nan if x is None else x for x in tr[key]])
                    lab = (name if key == "best_mm" else f"{name}, clean only") if n == 0 else None
                    axes[0].plot(tr["rollouts"], e, ls, color=colour, alpha=0.8, label=lab)
                    axes[1].plot(np.array(tr["wall_s"]) + 1e-3, e, ls, color=colour, alpha=0.8, label=lab)
        for ax, xl in zip(axes[:2], ("rollouts (full MJX throws)", "wall time after the first rollout, s"), strict=True):
            ax.set(yscale="log", xlabel=xl, ylabel="best simulated radial error so far, mm")
            ax.axhline(1.0, color="k", lw=0.6, ls=":")
            ax.legend(fontsize=7)
        axes[1].set_xscale("log")
        steps = [float(h) for h in rows[0]["gradient_check"]["jac_rollout_fd"]]
        for r in rows:
            g = r["gradient_check"]
            axes[2].plot(steps, [g["jac_rollout_fd"][str(h)]["rel_diff_to_predictor"] for h in steps], "o-",
                         color="tab:blue", alpha=0.7)  # fmt: skip
            axes[2].plot([steps[0]], [max(g["predictor_fd_rel_error"], 1e-8)], "s", color="tab:green", alpha=0.7)
        axes[2].set(xscale="log", yscale="log", xlabel="finite-difference step in v_r, rad/s",
                    ylabel="relative difference of d hit / d v_r",
                    title="predictor Jacobian vs FD of: full rollout (o), predictor in f64 (s)")  # fmt: skip
        axes[2].set_xticks(steps, [f"{h:g}" for h in steps])
        axes[2].minorticks_off()
        fig.suptitle(f"{len(rows)} boards, {rows[0]['candidates']} rollouts per batch, {rows[0]['device']}")
        png.parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(png, dpi=120, bbox_inches="tight")
        plt.close(fig)


if __name__ == "__main__":
    main()
