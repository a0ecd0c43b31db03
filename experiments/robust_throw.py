"""Hardening a throw against execution noise: robust CMA-ES (mjxdart.optim.robust) on a saved plan, judged
on noise draws that neither the search nor the pick saw.

The nominal plan (default: the `mjxdart throw` main job's plan of 3ddcfcc, 0.35 mm from the bull in
full MJX) lands a median 18 mm off under 1 ms (std) of gripper-timing noise (README). This script
runs `robust.harden` on it (q_release, v_release, open_lead; the ramp times kept), then simulates the
plan and the hardened throw on the same `--test` fresh draws (a paired comparison: the same noise
for both) and without noise, and writes the distributions, the search history and a figure.

  PYTHONPATH=. python experiments/robust_throw.py [--plan P] [--timing 0.001] [--velocity 0]
      [--objective mean|cvar] [--generations 10] [--samples 8] [--popsize 8] [--test 256]
      [--node-rule gauss-hermite|equal-mass]

Results: one line per run appended to experiments/results/robust_throw_<cpu|gpu>.jsonl; figure
experiments/figures/robust_throw_<tag>_<objective>_t<ms>_v<rel>_s<seed>_g<generations>[_rand|_em].png (_rand:
--random-timing, the figures of before 2026-12-17's quadrature were renamed so; _em: --node-rule equal-mass).
"""

from __future__ import annotations

import argparse
import pathlib
import subprocess
import sys
import time

import jax
import numpy as np

from mjxdart.io import journal, plan_io
from mjxdart.optim import robust, search
from mjxdart.physics import drag as drag_mod
from mjxdart.physics import kinematics, rollout
from mjxdart.physics import scene as scene_mod
from mjxdart.planning.limits import get_limits
from mjxdart.runtime import compile_cache
from mjxdart.runtime.process import configure_process

configure_process()  # the XLA:CPU flag and full matmul precision for this script (mjxdart.runtime.process)

ROOT = pathlib.Path(__file__).resolve().parent.parent

DEFAULT_PLAN = ROOT / "experiments" / "results" / "robust_plan_nominal.json"


def stats(err_m: np.ndarray) -> dict:
    e = np.asarray(err_m, np.float64) * 1e3
    fin = e[np.isfinite(e)]
    pct = lambda q: None if len(fin) == 0 else round(float(np.percentile(e, q, method="inverted_cdf")), 2)  # noqa: E731
    return {"median_mm": pct(50), "p90_mm": pct(90), "max_mm": None if len(fin) < len(e) else round(float(e.max()), 2),
            "mean_mm": None if len(fin) < len(e) else round(float(e.mean()), 2), "lost": int(len(e) - len(fin)),
            "within_5mm": int(np.sum(e <= 5.0)), "n": int(len(e))}  # fmt: skip


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--plan", default=str(DEFAULT_PLAN))
    ap.add_argument("--timing", type=float, default=1e-3, help="gripper-opening timing noise std, s")
    ap.add_argument("--velocity", type=float, default=0.0, help="relative joint-velocity noise std")
    ap.add_argument("--objective", choices=robust.OBJECTIVES, default="mean")
    ap.add_argument("--generations", type=int, default=10)
    ap.add_argument("--samples", type=int, default=8)
    ap.add_argument("--popsize", type=int, default=8)
    ap.add_argument("--validation", type=int, default=72)
    ap.add_argument("--test", type=int, default=256, help="fresh draws on which plan and result are compared")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--random-timing", action="store_true",
                    help="the generations draw the timing error at random (before 2026-12-17) instead of on "
                         "Gauss-Hermite nodes (RobustOptions.timing_quadrature)")  # fmt: skip
    ap.add_argument("--node-rule", choices=robust.NODE_RULES, default=robust.RobustOptions.node_rule,
                    help="the generations' timing nodes (RobustOptions.node_rule)")
    ap.add_argument("--out", default=str(ROOT / "experiments" / "results"))
    args = ap.parse_args(argv)
    compile_cache.enable(compile_cache.cache_dir())
    t_all = time.perf_counter()
    d = plan_io.read_plan(args.plan)
    scene = scene_mod.load_scene()
    chain = kinematics.chain_from_scene(scene)
    params, cfg, board = rollout.throw_from_plan(d)
    drag = drag_mod.WeathervaneDrag()
    kind, pos_lim = cfg.trajectory.kind, cfg.trajectory.position_limit
    v_max = np.asarray(d["release_problem"]["v_max"], np.float64)
    # the limits the search planned against: the preset with the release NLP's speed bound (search.first_rollout)
    plan_limits = search.planning_limits(get_limits(d["limits_preset"]), v_max)
    limit_excess = rollout.batched_limit_excess(scene, plan_limits, kind, pos_lim)
    noise = rollout.ThrowNoise(release_timing=args.timing, joint_velocity=args.velocity)
    program = robust.noisy_program(scene, chain, cfg, drag)
    opts = robust.RobustOptions(samples=args.samples, popsize=args.popsize, generations=args.generations,
                                validation=args.validation, objective=args.objective,
                                timing_quadrature=not args.random_timing, node_rule=args.node_rule)  # fmt: skip
    width = opts.width
    k_search, k_test = jax.random.split(jax.random.PRNGKey(args.seed))
    test_keys = jax.random.split(k_test, args.test)
    log = lambda s: print(f"[{time.strftime('%H:%M:%S')}] {s}", flush=True)  # noqa: E731

    def draws(p, nz, keys):  # per-draw results of one throw
        X = robust._x_of(p)[None]
        _, res = robust.evaluate(lambda a, b, k: program(a, b, k, nz), p, X, board, keys, opts, None, width)
        return res

    excess0 = float(np.asarray(limit_excess(rollout.widen(params, 1)))[0])
    if excess0 > 0:
        raise SystemExit(f"the plan's ramp exceeds its limits by {excess0:.3g} (sum of ratio excesses): not a plan to harden")
    t = time.perf_counter()
    nominal0 = draws(params, rollout.ThrowNoise(), test_keys[:1])
    log(f"plan without noise: {float(nominal0.error[0]) * 1e3:.2f} mm (recorded {d['simulated']['error'] * 1e3:.2f} mm; "
        f"first call with its compile {time.perf_counter() - t:.0f} s)")  # fmt: skip
    t = time.perf_counter()
    before = draws(params, noise, test_keys)
    s_before = stats(before.error)
    log(f"plan under noise, {args.test} test draws: {s_before} ({time.perf_counter() - t:.0f} s)")
    out = robust.harden(lambda a, b, k: program(a, b, k, noise), params, board, k_search, opts, limit_excess, v_max, log,
                        robust.timing_quadrature(program, noise, opts))  # fmt: skip
    hard = out["params"]
    nominal1 = draws(hard, rollout.ThrowNoise(), test_keys[:1])
    after = draws(hard, noise, test_keys)
    s_after = stats(after.error)
    log(f"hardened ({out['choice']}) without noise: {float(nominal1.error[0]) * 1e3:.2f} mm; under noise: {s_after}")
    excess = np.asarray(limit_excess(rollout.widen(hard, 1)))[0]
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, cwd=ROOT).stdout.strip()
    tag = "gpu" if jax.default_backend() == "gpu" else "cpu"
    row = {
        "date": time.strftime("%Y-%m-%d"), "commit": commit, "device": jax.devices()[0].device_kind,
        "plan": str(pathlib.Path(args.plan).relative_to(ROOT) if pathlib.Path(args.plan).is_relative_to(ROOT) else args.plan),
        "noise": {"release_timing_s": args.timing, "joint_velocity": args.velocity},
        "options": {k: getattr(opts, k) for k in ("samples", "popsize", "generations", "validation", "objective", "alpha",
                                                  "sigma_q", "sigma_v", "sigma_lead", "timing_quadrature",
                                                  "node_rule")},
        "seed": args.seed, "choice": out["choice"], "validation_fitness_mm": {k: v * 1e3 for k, v in out["validation"].items()},
        "history": out["history"], "search_wall_s": round(out["wall_s"], 1),
        "plan_nominal_error_mm": float(nominal0.error[0]) * 1e3, "hardened_nominal_error_mm": float(nominal1.error[0]) * 1e3,
        "plan_test": s_before, "hardened_test": s_after,
        "hardened_limit_excess": float(excess),
        "hardened_flags_share": {k: float(np.mean(np.asarray(getattr(after, k)))) for k in ("torque_saturated", "contact_after_release")},
        "change": {"q_release_rad": (np.asarray(hard.q_release) - np.asarray(params.q_release)).round(5).tolist(),
                   "v_release_rad_s": (np.asarray(hard.v_release) - np.asarray(params.v_release)).round(5).tolist(),
                   "open_lead_s": float(hard.open_lead) - float(params.open_lead)},
        "hardened_params": {"q_release": np.asarray(hard.q_release).tolist(), "v_release": np.asarray(hard.v_release).tolist(),
                            "open_lead": float(hard.open_lead)},
        "wall_s": round(time.perf_counter() - t_all, 1),
    }  # fmt: skip
    res_dir = pathlib.Path(args.out)
    res_dir.mkdir(parents=True, exist_ok=True)
    path = res_dir / f"robust_throw_{tag}.jsonl"
    journal.append(path, row)  # one line per run
    name = (f"robust_throw_{tag}_{args.objective}_t{args.timing * 1e3:g}ms_v{args.velocity:g}_s{args.seed}_g{args.generations}"
            f"{'_rand' if args.random_timing else ''}{'_em' if args.node_rule == 'equal-mass' and not args.random_timing else ''}.png")  # fmt: skip
    figure(np.asarray(before.error) * 1e3, np.asarray(after.error) * 1e3, out["history"], args,
           ROOT / "experiments" / "figures" / name)  # fmt: skip
    log(f"wrote {path} ({row['wall_s']:.0f} s)")
    return 0


def figure(before_mm, after_mm, history, args, png: pathlib.Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    png.parent.mkdir(parents=True, exist_ok=True)
    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 3.8))
    for e, name in ((before_mm, "plan"), (after_mm, "hardened")):
        e = np.sort(np.where(np.isfinite(e), e, 1e4))
        a.step(e, np.arange(1, len(e) + 1) / len(e), where="post", label=f"{name} (median {np.median(e):.1f} mm)")
    a.set_xscale("log")
    a.set_xlabel("radial error under noise, mm")
    a.set_ylabel("share of test draws")
    a.set_title(f"{len(before_mm)} test draws, timing std {args.timing * 1e3:g} ms")
    a.legend()
    g = [h["generation"] for h in history]
    b.plot(g, [h["mean_fitness_m"] * 1e3 for h in history], "o-", label="CMA mean")
    b.plot(g, [h["best_member_m"] * 1e3 for h in history], "s--", label="best member")
    b.set_xlabel("generation")
    quad = not args.random_timing and args.timing > 0
    b.set_ylabel(f"{args.objective} error over {args.samples} {'timing nodes' if quad else 'draws'}, mm")
    b.set_title("robust CMA-ES (timing on Gauss-Hermite nodes)" if quad else "robust CMA-ES (each generation its own draws)")
    b.legend()
    fig.tight_layout()
    fig.savefig(png, dpi=120)
    plt.close(fig)


if __name__ == "__main__":
    sys.exit(main())
