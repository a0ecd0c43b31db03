"""Full-throw throughput: MJX batched rollouts against C MuJoCo `mujoco.rollout` on all CPU cores.

The work: `mjxdart.physics.rollout.reference_throw` (a fixed, limit-respecting throw: 0.3 s ramp, WSG
release, up to 0.46 s of full scene, then the dart-only RK4 flight to the board). MJX runs whole
throws (full scene + flight + scoring); the baseline runs the SAME command series for the SAME number
of full-scene steps in `mujoco.rollout` (threads = all cores), without drag (rollout has no per-step
callback; the held dart's drag is negligible) and without the flight phase, so the ratio is if
anything flattering to the baseline. "The same number": the steps MJX ran, i.e. the batch's largest
`ThrowResult.scene_steps` (the batch steps in lockstep until every throw's pads are
rollout.WATCH_DISTANCE clear after its handoff, RolloutConfig.stop_after_handoff), or the full 460
with --no-stop (the program before that change: both in one command with --variants stop no-stop).
Compile time is reported separately; runs are timed after `block_until_ready`, median of repeats.
The measuring is mjxdart.runs.bench's (as `mjxdart bench`); this script keeps the repo's results file.

With --throw default-plan the work is the main job's default throw instead
(experiments/results/default_plan_cpu.json: trapezoid ramp, 584 full-scene steps at most, the
torque-limited fast release), each lane's release velocity perturbed by 1 % as for the reference.

With --ls-iterations N [M ...] the scene's constraint-solver line search is capped at each N in turn
(scene.with_solver_options; the scene has 3, 8 until 2026-12-18): MJX and the C baseline run the capped model, and the
rows say which (solver_iterations, ls_iterations columns). With --tolerance T [U ...] likewise for
the solver's stopping tolerance (the scene has 1e-4 since f88d270, MuJoCo's default is 1e-8; solver_tolerance column).
With --newton mjx lazy the program steps with mjx.step, then with mjxdart.physics.newton.step (the default:
one Hessian factorization fewer per step, the same iterates; newton column), in one process.
With --integrator euler implicitfast the full model integrates with each in turn (scene.with_integrator;
the scene's own is Euler since 2026-12-25, implicitfast before; integrator column), MJX and C alike.
With --plan PLAN.json the work is that plan's throw, at --physics-substeps N physics steps per control
period (default: the plan's own), e.g. the converged 1.25 m plan at 1/8 ms.
With --handoffs fine/10 1/2 the full scene after each throw's handoff steps at the physics step with
the handoff at 10 mm pad clearance (the program before 2026-12-25), then at the control period with
the handoff at 2 mm (RolloutConfig.watch_substeps and clear_distance, the defaults since; columns
watch_substeps and clear_distance_m); the baseline steps as MJX does from the batch's earliest handoff
(mjxdart.runs.bench), and physics_steps_per_s counts the steps the lockstep batch ran.
With --stragglers off 2/16 the batch runs each step's Newton iterations until its slowest lane stops
(the program before 2026-12-25), then two together and the lanes still running in rounds of 1/16 of
the batch (RolloutConfig.solver_stragglers, the default since; mjxdart.runtime.straggler_loop;
solver_stragglers column).
With --flight-loop scan stop the program's dart-only flight runs its whole horizon, then ends at the
board crossing (the default; flight_loop column), in one process (with --newton: every pair).

Run: python benchmarks/throughput.py [--batches 256 1024 ...] [--repeats 3] [--variants stop no-stop]
[--throw reference|default-plan] [--ls-iterations 8 3] [--tolerance 1e-8 1e-4] [--newton mjx lazy]
[--flight-loop scan stop] [--plan PLAN.json] [--physics-substeps N] [--integrator euler implicitfast]
Appends one row per batch and variant to benchmarks/results.csv (date, commit, device kind, ...).
"""

from __future__ import annotations

import argparse
import dataclasses
import pathlib

import jax

from mjxdart.io import plan_io
from mjxdart.io.results_file import append_rows, git_commit
from mjxdart.physics import rollout
from mjxdart.physics import scene as scene_mod
from mjxdart.runs import bench
from mjxdart.runtime.process import configure_process

configure_process()  # the XLA:CPU flag and full matmul precision for this script (mjxdart.runtime.process)

RESULTS = pathlib.Path(__file__).resolve().parent / "results.csv"
DEFAULT_PLAN = pathlib.Path(__file__).resolve().parent.parent / "experiments" / "results" / "default_plan_cpu.json"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--batches", type=int, nargs="+", default=None)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--baseline-batch", type=int, default=4096, help="largest C MuJoCo batch timed (default 4096)")
    ap.add_argument("--out", default=str(RESULTS))
    ap.add_argument("--variants", nargs="+", choices=("stop", "no-stop"), default=["stop"],
                    help="stop: the full-scene phase ends after the handoffs (the default program); "
                         "no-stop: every throw runs all its steps")
    ap.add_argument("--throw", choices=("reference", "default-plan"), default="reference",
                    help="reference: rollout.reference_throw (460 steps); default-plan: the main job's plan "
                         "(experiments/results/default_plan_cpu.json, 584 steps)")  # fmt: skip
    ap.add_argument("--plan", default=None, help="benchmark this plan.json's throw instead of --throw's")
    ap.add_argument("--physics-substeps", type=int, default=None,
                    help="physics steps per control period (default: the plan's own; 1 for the reference throw)")
    ap.add_argument("--ls-iterations", type=int, nargs="+", default=None,
                    help="the constraint solver's line-search caps to run (default: the scene's own)")
    ap.add_argument("--tolerance", type=float, nargs="+", default=None,
                    help="the constraint solver's stopping tolerances to run (default: the scene's own)")
    ap.add_argument("--integrator", nargs="+", choices=tuple(scene_mod.INTEGRATORS), default=None,
                    help="the full model's integrators to run, in turn (default: the scene's own, Euler)")
    ap.add_argument("--newton", nargs="+", choices=("lazy", "mjx"), default=["lazy"],
                    help="the full-scene step: lazy (mjxdart.physics.newton.step, the default) and/or mjx (mjx.step)")
    ap.add_argument("--flight-loop", nargs="+", choices=("stop", "scan"), default=["stop"],
                    help="the dart-only flight: stop at the board crossing (the default) and/or scan its whole horizon")
    ap.add_argument("--handoffs", nargs="+", default=[f"1/{rollout.CLEAR_DISTANCE * 1e3:g}"],
                    help="WATCH/CLEAR_MM pairs to run in turn: physics steps per control period after the "
                         "handoff (RolloutConfig.watch_substeps; 'fine': the physics step) and the pad "
                         "clearance of the handoff in mm (RolloutConfig.clear_distance); before 2026-12-25 "
                         f"the program ran fine/10; default 1/{rollout.CLEAR_DISTANCE * 1e3:g}")
    ap.add_argument("--stragglers", nargs="+", default=[bench.stragglers_label(rollout.RolloutConfig().solver_stragglers)],
                    help="how the batch runs each step's Newton iterations (RolloutConfig.solver_stragglers), "
                         "each in turn: 'off' (every lane until the slowest stops) or LOCKSTEP/ROUNDS[@MIN_LANES] "
                         "(LOCKSTEP iterations together, then rounds of 1/ROUNDS of the batch: the lanes still "
                         "running); default: the program's own, "
                         f"{bench.stragglers_label(rollout.RolloutConfig().solver_stragglers)}")
    args = ap.parse_args()
    try:
        policies = [bench.parse_stragglers(label) for label in args.stragglers]
    except ValueError as e:
        ap.error(f"--stragglers: {e}")
    try:
        handoffs = [(None if w == "fine" else int(w), float(c) * 1e-3) for w, c in (h.split("/") for h in args.handoffs)]
    except ValueError:
        ap.error(f"--handoffs: {args.handoffs}, allowed WATCH/CLEAR_MM pairs (WATCH an integer >= 1 or 'fine')")
    batches = args.batches or bench.default_batches(jax.devices()[0])
    if jax.devices()[0].platform != "gpu" and args.batches is None:
        batches = [16, 64]
    base_scene, chain = bench.load_scene_and_chain()
    caps = args.ls_iterations or [int(base_scene.mj_model.opt.ls_iterations)]
    tols = args.tolerance or [float(base_scene.mj_model.opt.tolerance)]
    try:
        scenes = [scene_mod.with_solver_options(base_scene, ls_iterations=n, tolerance=t) for n in caps for t in tols]
    except ValueError as e:
        ap.error(f"--ls-iterations / --tolerance: {e}")
    if args.integrator:
        scenes = [scene_mod.with_integrator(s, name) for name in args.integrator for s in scenes]
    commit = git_commit()  # before any row is appended: the results file itself would make the tree dirty
    for scene in scenes:
        for variant in args.variants:
            stop = variant != "no-stop"
            if args.plan is not None:
                work = bench.plan_work(scene, chain, plan_io.read_plan(args.plan), args.plan, stop, args.physics_substeps)
            elif args.throw == "reference":
                work = bench.reference_work(scene, chain, stop, args.physics_substeps or 1)
            else:
                work = bench.plan_work(scene, chain, plan_io.read_plan(DEFAULT_PLAN), "default-plan", stop,
                                       args.physics_substeps)
            combos = [(n, f, h, p) for n in args.newton for f in args.flight_loop for h in handoffs for p in policies]
            for newton, loop, (watch, clear), policy in combos:
                try:
                    cfg = dataclasses.replace(work.cfg, lazy_newton=newton == "lazy", flight_stop_at_crossing=loop == "stop",
                                              watch_substeps=watch, clear_distance=clear, solver_stragglers=policy)  # fmt: skip
                except ValueError as e:
                    ap.error(f"--handoffs: {e}")
                w = dataclasses.replace(work, cfg=cfg)
                rows = bench.run(bench.Bench(scene, chain, w), batches, jax.random.PRNGKey(0), args.repeats,
                                 args.baseline_batch, commit=commit, on_row=lambda r: print(r, flush=True))  # fmt: skip
                append_rows(pathlib.Path(args.out), rows)
                print(f"appended {len(rows)} rows to {args.out}")


if __name__ == "__main__":
    main()
