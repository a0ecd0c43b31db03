"""Which of the search's lanes to harden: every accurate clean lane of one board's search under
execution noise, the screen's ranking (robust.screen: the timing error on Gauss-Hermite nodes) against
fresh test draws, and what robust.harden_plan keeps with the screen (RobustOptions.screen_lanes: the
screen's lane hardened too where it is not the kept one, the better run kept) against without it.

The search keeps the lane with the smallest noise-free error among its clean ones (search._best_lane),
but a lane's error under noise depends on how its release state turns a timing or speed error into
a miss, which the noise-free error does not see. This script measures how much that choice matters.

  PYTHONPATH=. python experiments/robust_lanes.py [--board 2.0 -0.3 1.5] [--timing 0.001] [--velocity 0]
      [--test 256] [--seed 0] [--starts 512] [--candidates 16] [--lanes-within-tol 4]

--lanes-within-tol is the search's SearchOptions.lanes_within_tol: 4 (search.ROBUST_LANES) is what
`throw --robust-*` searches with, 1 the search without hardening (it stops at its first clean lane
within 1 mm, often with one or two accurate lanes: then there is nothing to screen and only the
hardening from the kept lane runs).

Results: one line per run appended to experiments/results/robust_lanes_<cpu|gpu>.jsonl; figure
experiments/figures/robust_lanes_<tag>_t<ms>_v<rel>_s<seed>_n<lanes-within-tol>.png.

--screens N [N ...] compares screens instead (no hardening): the same lanes ranked on N equal-mass
timing nodes (RobustOptions.screen_nodes = N; 0: the generations' 8 Gauss-Hermite nodes), each
against the lanes' test fitness: the lane each picks, its test fitness, the test-best lane, Spearman's
rank correlation. One line per run in experiments/results/robust_screens_<tag>.jsonl, and every
lane's test-draw errors in experiments/results/robust_screens_<tag>_s<seed>.npz.
"""

from __future__ import annotations

import argparse
import dataclasses
import pathlib
import subprocess
import sys
import time

import jax
import numpy as np

from mjxdart.io import journal
from mjxdart.optim import robust, search
from mjxdart.physics import board as board_mod
from mjxdart.physics import drag as drag_mod
from mjxdart.physics import rollout
from mjxdart.physics import scene as scene_mod
from mjxdart.planning.limits import get_limits
from mjxdart.runtime import compile_cache
from mjxdart.runtime.process import configure_process

configure_process()  # the XLA:CPU flag and full matmul precision for this script (mjxdart.runtime.process)

ROOT = pathlib.Path(__file__).resolve().parent.parent


def stats(err_m, flagged, fitness_m) -> dict:
    """One throw's test draws: radial errors (n,) m (non-finite: lost), flagged (n,) bool (servo
    saturation or recontact), and its robust fitness m (robust.fitness: mean error + PENALTY x the
    flagged share) -> summary in mm."""
    e = np.asarray(err_m, np.float64) * 1e3
    fin = np.isfinite(e)
    return {"fitness_mm": round(float(fitness_m) * 1e3, 2) if np.isfinite(fitness_m) else None,
            "mean_mm": round(float(e.mean()), 2) if fin.all() else None, "median_mm": round(float(np.median(e)), 2),
            "p90_mm": round(float(np.percentile(e, 90)), 2), "within_5mm": int(np.sum(e <= 5.0)), "lost": int(np.sum(~fin)),
            "flagged": int(np.sum(flagged)), "n": int(len(e))}  # fmt: skip


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--board", nargs=3, type=float, default=list(board_mod.DEFAULT_CENTRE), metavar=("X", "Y", "Z"))
    ap.add_argument("--preset", default="paper")
    ap.add_argument("--timing", type=float, default=1e-3, help="gripper-opening timing noise std, s")
    ap.add_argument("--velocity", type=float, default=0.0, help="relative joint-velocity noise std")
    ap.add_argument("--test", type=int, default=256, help="fresh draws on which every lane and both hardenings are compared")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--starts", type=int, default=512)
    ap.add_argument("--candidates", type=int, default=16)
    ap.add_argument("--lanes-within-tol", type=int, default=search.ROBUST_LANES)
    ap.add_argument("--screens", nargs="+", type=int, default=None, metavar="N",
                    help="compare lane screens on N equal-mass timing nodes (0: 8 Gauss-Hermite) instead of hardening")
    ap.add_argument("--out", default=str(ROOT / "experiments" / "results"))
    args = ap.parse_args(argv)
    compile_cache.enable(compile_cache.cache_dir())
    t_all = time.perf_counter()
    log = lambda s: print(f"[{time.strftime('%H:%M:%S')}] {s}", flush=True)  # noqa: E731
    scene, drag = scene_mod.load_scene(), drag_mod.WeathervaneDrag()
    board = board_mod.board_at(tuple(args.board))
    options = search.SearchOptions(n_starts=args.starts, candidates=args.candidates, lanes_within_tol=args.lanes_within_tol,
                                   kind="trapezoid", physics_substeps=1)  # the 1 ms search this study measured
    key = jax.random.PRNGKey(args.seed)
    plan, result, st = search.solve_throw(key, board, get_limits(args.preset), options, drag, scene, log)
    lanes = st.get("lanes")
    if lanes is None:
        raise SystemExit("the search kept no lanes (not a closed-loop method)")
    noise = rollout.ThrowNoise(release_timing=args.timing, joint_velocity=args.velocity)
    setting = robust.plan_setting(plan, scene, drag)
    opts = robust.RobustOptions()
    width = opts.width
    noisy = lambda p, b, k: setting.program(p, b, k, noise)  # noqa: E731
    k_harden = jax.random.fold_in(key, 1)  # the key `mjxdart throw --robust-*` hardens with
    test_keys = jax.random.split(jax.random.fold_in(key, 99), args.test)

    def test(params_batched):  # (P,) throws -> errors (P, test) m, flagged (P, test), fitness (P,) m on the test draws
        f, res = robust.evaluate_throws(noisy, params_batched, setting.board, test_keys, opts, setting.limit_excess, width)
        n = int(np.shape(params_batched.q_release)[0])
        err = np.where(np.asarray(res.valid), np.asarray(res.error, np.float64), np.inf).reshape(n, args.test)
        bad = (np.asarray(res.torque_saturated) | np.asarray(res.contact_after_release)).reshape(n, args.test)
        return err, bad, f

    if args.screens is not None:
        return compare_screens(args, result, lanes, noise, setting, opts, noisy, k_harden, test, log, t_all)
    # C: `throw --robust-*`: the lanes screened and, where the screen picks another lane, that one
    # hardened too with the same key, the better of the two kept on their common validation draws
    # (robust.better_of); A: `throw --robust-no-screen`: the search's kept lane hardened alone.
    hardened, screened = {}, None
    for name, screen_on in (("C: the screen's lane hardened too, the better kept", True), ("A: the kept lane hardened", False)):
        ro = dataclasses.replace(opts, screen_lanes=screen_on)
        p_h, r_h, info = robust.harden_plan(plan, result, noise, k_harden, ro, scene, drag, log, lanes, setting)
        screened = screened or info.get("screen")  # the ranking harden_plan made (C's run)
        err, bad, fit = test(rollout.widen(p_h.params, 1))
        hardened[name] = {"choice": info["choice"], "nominal_error_mm": float(r_h.error) * 1e3,
                          "test": stats(err[0], bad[0], fit[0]),
                          "validation_fitness_mm": {k: v * 1e3 for k, v in info["validation"].items()},
                          "rollouts": int(info["rollouts"]), "wall_s": round(info["wall_s"], 1), "errors": err[0]}  # fmt: skip
        log(f"{name}: kept the {info['choice']}, noise-free {float(r_h.error) * 1e3:.2f} mm, "
            f"test {hardened[name]['test']} ({info['wall_s']:.0f} s)")  # fmt: skip
    hardened = dict(sorted(hardened.items()))  # A, then C
    if screened is None:  # one accurate clean lane: only the kept one to test
        log(f"fewer than two lanes to compare (eligible {np.asarray(lanes['eligible']).astype(int)})")
        chosen = int(lanes["chosen"])
        screened = {"lanes": [chosen], "fitness_m": [np.nan], "picked": chosen, "chosen": chosen}
    idx = np.asarray(screened["lanes"], int)
    t = time.perf_counter()
    lane_err, lane_bad, lane_fit = test(robust._one(lanes["params"], idx))
    log(f"{len(idx)} lanes x {args.test} test draws in {time.perf_counter() - t:.0f} s")
    tag = "gpu" if jax.default_backend() == "gpu" else "cpu"
    row = run_fields(args, result) | {
        "search_wall_s": round(st["wall_s"], 1),
        "lanes": [int(i) for i in idx], "chosen": int(screened["chosen"]), "picked": int(screened["picked"]),
        "lane_nominal_error_mm": [round(float(lanes["error"][i]) * 1e3, 3) for i in idx],
        "lane_screen_fitness_mm": [round(float(f) * 1e3, 3) if np.isfinite(f) else None for f in screened["fitness_m"]],
        "lane_test": [stats(e, f, ft) for e, f, ft in zip(lane_err, lane_bad, lane_fit, strict=True)],
        "hardened": {k: {kk: vv for kk, vv in v.items() if kk != "errors"} for k, v in hardened.items()},
        "wall_s": round(time.perf_counter() - t_all, 1),
    }  # fmt: skip
    res_dir = pathlib.Path(args.out)
    res_dir.mkdir(parents=True, exist_ok=True)
    path = res_dir / f"robust_lanes_{tag}.jsonl"
    journal.append(path, row)
    png = ROOT / "experiments" / "figures" / f"robust_lanes_{tag}_t{args.timing * 1e3:g}ms_v{args.velocity:g}_s{args.seed}_n{args.lanes_within_tol}.png"
    figure(row, lane_err, hardened, png)
    log(f"wrote {path} and {png} ({row['wall_s']:.0f} s)")
    return 0


def run_fields(args, result) -> dict:
    """The fields every row starts with: when, which commit and device, the board, search and noise."""
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, cwd=ROOT).stdout.strip()
    return {"date": time.strftime("%Y-%m-%d"), "commit": commit, "device": jax.devices()[0].device_kind,
            "board": args.board, "preset": args.preset, "seed": args.seed, "starts": args.starts,
            "candidates": args.candidates, "lanes_within_tol": args.lanes_within_tol,
            "noise": {"release_timing_s": args.timing, "joint_velocity": args.velocity}, "test_draws": args.test,
            "search_error_mm": float(result.error) * 1e3}  # fmt: skip


def spearman(a, b) -> float:
    """Spearman's rank correlation of two (n,) arrays (ties broken by order; inf ranks last)."""
    ra, rb = (np.argsort(np.argsort(np.asarray(x, np.float64), kind="stable")) for x in (a, b))
    return float(np.corrcoef(ra, rb)[0, 1])


def compare_screens(args, result, lanes, noise, setting, opts, noisy, k_harden, test, log, t_all) -> int:
    """--screens: the lanes ranked by each screen (harden_plan's key), against their test fitness."""
    chosen = int(lanes["chosen"])
    idx = robust.screened_lanes(lanes)
    if len(idx) < 2:
        raise SystemExit(f"fewer than two lanes to compare (eligible {np.asarray(lanes['eligible']).astype(int)})")
    t = time.perf_counter()
    lane_err, lane_bad, lane_fit = test(robust._one(lanes["params"], idx))
    log(f"{len(idx)} lanes x {args.test} test draws in {time.perf_counter() - t:.0f} s")
    best = int(idx[np.argmin(lane_fit)])
    screens = {}
    for n in args.screens:
        ro = dataclasses.replace(opts, screen_nodes=n)
        t = time.perf_counter()
        sc = robust.screen(noisy, lanes, setting.board, jax.random.fold_in(k_harden, 2), ro, setting.limit_excess,
                           robust.timing_quadrature(setting.program, noise, ro), opts.width)  # fmt: skip
        assert list(sc["lanes"]) == list(idx)
        pick = list(idx).index(sc["picked"])
        name = f"{n} equal-mass nodes" if n else f"{opts.samples} Gauss-Hermite nodes"
        screens[name] = {"nodes": n, "picked": sc["picked"], "picked_test_fitness_mm": round(float(lane_fit[pick]) * 1e3, 2),
                         "spearman": round(spearman(sc["fitness"], lane_fit), 3), "rollouts": int(sc["rollouts"]),
                         "wall_s": round(time.perf_counter() - t, 1),
                         "fitness_mm": [round(float(f) * 1e3, 2) for f in sc["fitness"]]}  # fmt: skip
        log(f"screen on {name}: picked #{sc['picked']} (test {lane_fit[pick] * 1e3:.1f} mm), "
            f"Spearman {screens[name]['spearman']:.2f}, {screens[name]['wall_s']:.0f} s")
    tag = "gpu" if jax.default_backend() == "gpu" else "cpu"
    row = run_fields(args, result) | {
        "lanes": [int(i) for i in idx], "chosen": chosen,
        "test_best": best, "chosen_test_fitness_mm": round(float(lane_fit[list(idx).index(chosen)]) * 1e3, 2),
        "best_test_fitness_mm": round(float(lane_fit.min()) * 1e3, 2),
        "lane_test": [stats(e, f, ft) for e, f, ft in zip(lane_err, lane_bad, lane_fit, strict=True)],
        "screens": screens, "wall_s": round(time.perf_counter() - t_all, 1),
    }  # fmt: skip
    res_dir = pathlib.Path(args.out)
    res_dir.mkdir(parents=True, exist_ok=True)
    path = res_dir / f"robust_screens_{tag}.jsonl"
    journal.append(path, row)
    np.savez_compressed(res_dir / f"robust_screens_{tag}_s{args.seed}.npz", lanes=idx, errors_m=lane_err, flagged=lane_bad,
                        fitness_m=lane_fit)  # fmt: skip
    log(f"wrote {path} ({row['wall_s']:.0f} s)")
    return 0


def figure(row: dict, lane_err: np.ndarray, hardened: dict, png: pathlib.Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import matplotlib.ticker

    png.parent.mkdir(parents=True, exist_ok=True)
    fig, (a, b) = plt.subplots(1, 2, figsize=(10.5, 4))
    mean = np.array([t["fitness_mm"] if t["fitness_mm"] is not None else np.nan for t in row["lane_test"]], float)
    screen = np.array([np.nan if f is None else f for f in row["lane_screen_fitness_mm"]], float)
    for i, lane in enumerate(row["lanes"]):
        mark = "*" if lane == row["picked"] else ("D" if lane == row["chosen"] else "o")
        a.scatter(screen[i], mean[i], marker=mark, s=90 if mark != "o" else 30, color="C3" if mark == "*" else "C0")
        a.annotate(f"#{lane}", (screen[i], mean[i]), fontsize=7, xytext=(3, 3), textcoords="offset points")
    both = np.concatenate([screen, mean])
    lim = [np.nanmin(both) * 0.8, np.nanmax(both) * 1.25]
    a.plot(lim, lim, "k:", lw=0.8)
    a.set_xscale("log")
    a.set_yscale("log")  # flagged lanes sit near 0.5 m, accurate ones near 10 mm
    for axis in (a.xaxis, a.yaxis):
        axis.set_minor_formatter(matplotlib.ticker.NullFormatter())
    a.set_xlabel("screen: fitness on 8 timing nodes, mm")
    a.set_ylabel(f"fitness (mean error + 1 m x flagged share) over {row['test_draws']} test draws, mm", fontsize=8)
    a.set_title("lanes of the search (D kept by the search, * picked by the screen)", fontsize=9)
    curves = {"search's lane": lane_err[row["lanes"].index(row["chosen"])], "screened lane": lane_err[row["lanes"].index(row["picked"])]}
    curves.update({f"hardened {k[:1]}": v["errors"] for k, v in hardened.items()})
    for name, e in curves.items():
        e = np.sort(np.where(np.isfinite(e), e, 10.0)) * 1e3
        b.step(e, np.arange(1, len(e) + 1) / len(e), where="post", label=f"{name} (mean error {e.mean():.1f} mm)")
    b.set_xscale("log")
    b.set_xlabel("radial error under noise, mm")
    b.set_ylabel("share of test draws")
    nz = row["noise"]
    b.set_title(f"timing std {nz['release_timing_s'] * 1e3:g} ms, velocity {nz['joint_velocity']:g}", fontsize=9)
    b.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(png, dpi=120)
    plt.close(fig)


if __name__ == "__main__":
    sys.exit(main())
