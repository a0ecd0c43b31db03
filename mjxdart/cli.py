"""The `mjxdart` command line: throw, sweep, simulate, render, bench, scene.

Every command validates its options on the host before any jit and exits with code 2 and a one-line
message naming the field, the value and what is allowed (no traceback) on bad input.
"""

from __future__ import annotations

import argparse
import json
import math
import pathlib
import sys
import textwrap
import time

from mjxdart import modes as _modes
from mjxdart.io import plan_io as _plan_io
from mjxdart.runtime.progress import progress_bar


class UserError(ValueError):
    """Bad user input: printed as one line, exit code 2."""


def _output_dir(path, flag: str = "--out") -> pathlib.Path:
    """The output directory `path`, made now (before any long work) and checked writable; else
    UserError naming the flag."""
    import tempfile

    out = pathlib.Path(path)
    if out.exists() and not out.is_dir():
        raise UserError(f"{flag}: {str(out)!r} exists and is not a directory")
    try:
        out.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=out, prefix=".mjxdart-write-test-"):
            pass
    except OSError as e:
        raise UserError(f"{flag}: {str(out)!r} cannot be created or written ({e.strerror or e})") from None
    return out


def _finite_floats(values, name: str, n: int) -> list[float]:
    if values is None or len(values) != n:
        raise UserError(f"{name}: expected {n} numbers")
    out = []
    for v in values:
        try:
            f = float(v)
        except ValueError:
            raise UserError(f"{name}: {v!r} is not a number") from None
        if not math.isfinite(f):
            raise UserError(f"{name}: {v!r} must be finite")
        out.append(f)
    return out


def validate_board(centre: list[float]) -> list[float]:
    """A board centre the arm could face: in front of the base (x >= 0.5 m), <= 10 m, 0-3 m high."""
    x, y, z = _finite_floats(centre, "--board", 3)
    problem = _plan_io.board_centre_problem(x, y, z)
    if problem:
        raise UserError(f"--board: {problem}")
    return [x, y, z]


def _ranged(name: str, cast, lo, hi):
    """argparse type: `cast` the text and require lo <= value <= hi (finite), naming the option on failure."""

    def parse(text: str):
        try:
            v = cast(text)
        except ValueError:
            raise argparse.ArgumentTypeError(
                f"{name}: {text!r} is not {'an integer' if cast is int else 'a number'}"
            ) from None
        if not (math.isfinite(v) and lo <= v <= hi):
            raise argparse.ArgumentTypeError(f"{name}: {v}, allowed {lo} .. {hi}")
        return v

    return parse


def _positive_int(name: str, lo: int, hi: int):
    return _ranged(name, int, lo, hi)


def _bounded_float(name: str, lo: float, hi: float):
    return _ranged(name, float, lo, hi)


def _summary(plan, result, stats, board_centre) -> dict:
    from mjxdart.physics import board as board_mod
    from mjxdart.physics import rollout

    hit = [float(v) for v in result.hit_board]
    return {
        "target_m": board_centre,
        "hit_board_m": hit,
        "error_mm": float(result.error) * 1e3,
        "score": board_mod.describe(int(result.points), int(result.sector), int(result.ring)),
        "method": f"release NLP (drag aim-off) + {plan.kind} ramp + MJX rollout + {stats.get('method', 'aim-off')} refinement",
        "release_nlp": plan.release.status,
        "flags": {k: bool(getattr(result, k)) for k in rollout.FLAGS},
        "limits_violated": list(plan.limit_report.violated),
        "rollouts": stats["rollouts"],
        "nlp_solves": stats["nlp_solves"],
        "wall_s": round(stats["wall_s"], 1),
        "device": stats["device"],
    }


def _cmd_throw(args: argparse.Namespace) -> int:
    run, options, noise, ropts = _settings(args)
    centre = validate_board(args.board)
    from mjxdart.planning import limits as limits_mod

    try:
        limits = limits_mod.get_limits(args.preset)
    except ValueError as e:
        raise UserError(f"--preset: {e}") from None
    out = _output_dir(args.out)  # now, not after a search of minutes
    import jax

    from mjxdart.planning import nlp_processes, release

    # On a CPU the release NLP is split over processes: its workers start now, so their imports overlap
    # this process's tracing instead of delaying the NLP (none on an accelerator: cpu_parts is 1).
    nlp_processes.warm_up(release.cpu_parts(options.n_starts) - 1)
    from mjxdart.io import plan_io
    from mjxdart.optim import search
    from mjxdart.physics import board as board_mod
    from mjxdart.physics import drag as drag_mod
    from mjxdart.physics import scene as scene_mod

    log = _logger(args)
    board = board_mod.board_at(centre)
    scene = scene_mod.load_scene()
    _check_reference_step(args.reference_step, scene)
    drag = drag_mod.WeathervaneDrag()
    plan, result, stats = search.solve_throw(jax.random.PRNGKey(args.seed), board, limits, options, drag, scene, log)
    robust_info = None
    if noise is not None:  # harden the found throw against execution noise
        from mjxdart.optim import robust

        log(f"hardening the throw against noise (timing std {args.robust_timing:g} s, velocity {args.robust_velocity:g})")
        nominal = float(result.error)
        plan, result, info = robust.harden_plan(plan, result, noise, jax.random.fold_in(jax.random.PRNGKey(args.seed), 1),
                                                ropts, scene, drag, log, stats.get("lanes"))  # fmt: skip
        stats["wall_s"] += info["wall_s"]
        stats["rollouts"] += info["rollouts"]
        robust_info = robust.report(info, ropts, nominal)
    out.mkdir(parents=True, exist_ok=True)
    plan_io.write_plan(out / "plan.json", plan, result, scene, drag)
    _write_config(out, "throw", dict(run, board=centre), options, ropts)
    summary = _summary(plan, result, stats, centre)
    summary["plan"] = str(out / "plan.json")
    if robust_info is not None:
        summary["robust"] = robust_info
    check = _convergence(out / "plan.json", args, log)
    if check is not None:
        from mjxdart.reference import convergence

        summary["convergence"] = convergence.finite_json(check)
        summary["flags"]["unconverged"] = not check["converged"]
        summary["converged_error_mm"] = check["converged_error_m"] * 1e3 if math.isfinite(check["converged_error_m"]) else None
        summary["pad_sensitivity_mm"] = convergence.pad_sensitivity_mm(check)
    plan_io.atomic_write_text(out / "summary.json", json.dumps(summary, indent=1))
    if args.reference_step is not None:  # the saved plan against the finer step (C MuJoCo float64)
        log(f"checking the plan at a {args.reference_step:g} s step (C MuJoCo float64)")
        summary["reference"] = _reference_hits(out / "plan.json", scene, args.reference_step, quiet=True)
        plan_io.atomic_write_text(out / "summary.json", json.dumps(summary, indent=1))
    summary["figures"] = _throw_figures(out, plan, result, scene, limits)
    if args.json:
        print(json.dumps(summary))
    else:
        print(
            f"target {centre} m | hit ({summary['hit_board_m'][0] * 1e3:+.1f}, {summary['hit_board_m'][1] * 1e3:+.1f}) mm"
            f" | error {summary['error_mm']:.1f} mm at the search's {scene.timestep / options.physics_substeps * 1e3:g} ms"
            f" physics step | {summary['score']}\n"
            f"NLP: {plan.release.feasible_fraction:.0%} of starts feasible | {stats['rollouts']} rollouts, "
            f"{stats['wall_s']:.0f} s on {stats['device']}"
        )
        if check is not None:
            from mjxdart.reference import convergence

            print(convergence.describe(check))
        bad = [k for k, v in summary["flags"].items() if v] + summary["limits_violated"]
        if bad:
            print(f"flags: {', '.join(bad)}")
        if plan.release.feasible_fraction == 0:  # no NLP start feasible (release_nlp is the kept lane's)
            print(textwrap.fill(NO_RELEASE_HINT.format(kind=options.kind, preset=args.preset), width=120))
        ref = summary.get("reference")
        if ref is not None:
            h = ref["reference_hit_board_m"]
            print(f"at a {ref['reference_step_s']:g} s step (C MuJoCo float64): hit ({h[0] * 1e3:+.1f}, {h[1] * 1e3:+.1f}) mm"
                  f" | error {ref['reference_error_mm']:.1f} mm | {ref['reference_score']}"
                  f" | {ref['step_shift_mm']:.1f} mm from the same run at the scene's step")  # fmt: skip
        rb = summary.get("robust")
        if rb is not None:
            v = {k: "a miss" if x is None else f"{x:.1f} mm" for k, x in rb["validation_fitness_mm"].items()}
            nf = "a miss" if rb["search_error_mm"] is None else f"{rb['search_error_mm']:.1f} mm"
            print(f"robust ({rb['objective']} error over {rb['validation_draws']} noise draws): plan {v['plan']} -> "
                  f"kept the {rb['choice']} ({v[rb['choice']]}); noise-free {nf} -> {summary['error_mm']:.1f} mm")  # fmt: skip
        print(f"plan: {out / 'plan.json'}")
    return 0


def _throw_figures(out, plan, result, scene, limits) -> list[str]:
    """hit.png (the hit on a drawn board) and joints.png (the whole ramp against the limits)."""
    import numpy as np

    from mjxdart.figures import plots
    from mjxdart.physics import kinematics
    from mjxdart.planning import trajectory

    steps = int(np.ceil((0.04 + float(trajectory.duration(plan.params, plan.kind))) / plan.dt))
    cfg = trajectory.TrajectoryConfig(kind=plan.kind, dt=plan.dt, steps=steps, position_limit=plan.position_limit)
    tp = trajectory.make_plan(plan.params, cfg, chain=kinematics.chain_from_scene(scene))
    plots.plot_joints(out / "joints.png", np.asarray(tp.t), np.asarray(tp.q), np.asarray(tp.qd), limits.position,
                      np.asarray(plan.problem.v_max), float(tp.release_time), title=f"{plan.kind} ramp, preset {limits.name}")  # fmt: skip
    err = float(result.error)
    plots.plot_hits(out / "hit.png", np.stack([np.asarray(result.hit_board), np.asarray(plan.release.hit_board)]),
                    ["simulated (full MJX)", "predicted (rigid release + drag)"],
                    title=f"error {err * 1e3:.1f} mm" if np.isfinite(err) else "miss")  # fmt: skip
    return [str(out / "hit.png"), str(out / "joints.png")]


def _cmd_sweep(args: argparse.Namespace) -> int:
    """`mjxdart sweep`: the throw search for a grid (or a file) of board centres (mjxdart.runs.sweep)."""
    import dataclasses

    from mjxdart.planning import limits as limits_mod
    from mjxdart.runs import sweep

    try:
        centres = sweep.read_boards_file(args.boards) if args.boards else sweep.grid(args.x, args.y, args.z)
        limits_mod.get_limits(args.preset)
    except sweep.SweepError as e:
        raise UserError(str(e)) from None
    except ValueError as e:
        raise UserError(f"--preset: {e}") from None
    shard, shards = _parse_shard(args.shard)
    if args.workers > 1 and args.shard is not None:
        raise UserError("--workers: give --workers N or --shard I/N, not both")
    if args.engine != "ray" and (args.address is not None or args.deterministic):
        raise UserError(f"{'--address' if args.address is not None else '--deterministic'}: only with --engine ray")
    if args.engine == "ray" and args.shard is not None:
        raise UserError("--shard: the Ray engine hands boards out itself; give --workers N, not --shard")
    if args.slurm is not None:  # a dry run: the job-array script, nothing solved or written
        argv = _without_option(_without_option(_without_option(args._argv, "--slurm"), "--out"), "--workers")
        print("\n".join(sweep.slurm_commands(argv, args.slurm, args.out)))
        return 0
    out = _output_dir(args.out)

    run, options, noise, ropts = _settings(args)
    spec = {"centres": centres.tolist(), "preset": args.preset, "seed": args.seed, "options": {k: v for k, v in dataclasses.asdict(options).items() if k != "verbose"}}
    if noise is not None:  # only then: a sweep without hardening keeps the spec it always had
        spec["robust"] = {"noise": dataclasses.asdict(noise), "options": ropts.spec()}
    out.mkdir(parents=True, exist_ok=True)
    try:
        sweep.write_spec(out, spec)
        _write_config(out, "sweep", {k: v for k, v in run.items() if k != "board"}, options, ropts)
    except sweep.SweepError as e:
        raise UserError(str(e)) from None
    log = _logger(args, sys.stderr, quiet=False)
    quiet = (lambda s: None) if args.json else log
    if args.engine == "ray":
        from mjxdart.runs import ray_engine

        solver = sweep.SearchSolver(args.preset, options, args.seed, noise=noise, robust_options=ropts,
                                    check_substeps=None if args.no_check else args.check_substeps)  # fmt: skip
        try:
            info = ray_engine.run_sweep(centres, out, solver, workers=max(args.workers, 1), address=args.address,
                                        deterministic=args.deterministic, progress=quiet)  # fmt: skip
        except sweep.SweepError as e:
            raise UserError(str(e)) from None
        for w in info["workers"]:
            quiet(f"ray worker {w['number']}: {w['boards']} boards, busy {w['busy_s']:.0f} of {w['alive_s']:.0f} s "
                  f"(idle {w['idle_share'] * 100:.0f} %)")  # fmt: skip
        rc = 0
    elif args.workers > 1:
        rc = sweep.spawn_workers(_without_option(args._argv, "--workers"), args.workers, quiet)
        if rc != 0:
            print(f"mjxdart sweep: a worker failed (exit {rc}); finished boards are kept, rerun to resume", file=sys.stderr)
    else:
        solver = sweep.SearchSolver(args.preset, options, args.seed, progress=quiet, noise=noise, robust_options=ropts,
                                    check_substeps=None if args.no_check else args.check_substeps)  # fmt: skip
        sweep.run_shard(centres, out, solver, shard, shards, progress=quiet)
        rc = 0
    summary = sweep.write_summary(centres, out)
    if args.json:
        print(json.dumps(summary))
    else:
        med = summary["error_mm_median"]
        print(f"sweep: {summary['done']} of {summary['boards']} boards done, {summary['hit_board']} on the board, "
              f"{summary['within_goal_clean']} clean within {summary['goal_mm']:g} mm in the converged physics "
              f"({summary['converged']} converged, {summary['checked']} checked"
              + ("" if summary["converged_error_mm_median"] is None else
                 f"; converged hit median {summary['converged_error_mm_median']:.1f} mm, p90 {summary['converged_error_mm_p90']:.1f}")
              + ")"
              + ("" if summary.get("pad_sensitivity_mm_median") is None else
                 f"; 2x softer pads move the hits {summary['pad_sensitivity_mm_median']:.1f} mm (median), "
                 f"{summary['pad_insensitive']} of {summary['converged']} under {summary['goal_mm']:g} mm")
              + ("" if med is None else f"; at the search's step median {med:.1f} mm, p90 {summary['error_mm_p90']:.1f}, "
                 f"max {summary['error_mm_max']:.1f}")
              + f"; {summary['rollouts_total']} rollouts, {summary['wall_s_total']:.0f} s of solves on {', '.join(summary['devices'])}")  # fmt: skip
        if summary.get("robust_boards"):
            nm = summary["noisy_error_mm_median"]
            print(f"hardened: {summary['robust_boards']} boards, {summary['robust_objective']} error under the noise: median "
                  f"{'-' if nm is None else f'{nm:.1f} mm'}; {summary['robust_kept_plan']} kept the search's plan")  # fmt: skip
        print(f"results: {out / sweep.SUMMARY_FILE}" + "".join(f", {f}" for f in summary["figures"]))
    return rc


def _parse_shard(text: str | None) -> tuple[int, int]:
    """--shard I/N (1 <= I <= N <= 4096) -> (I - 1, N); None -> (0, 1)."""
    if text is None:
        return 0, 1
    try:
        i, n = (int(v) for v in text.split("/"))
    except ValueError:
        raise UserError(f"--shard: {text!r}, expected I/N (e.g. 2/4)") from None
    if not 1 <= i <= n <= 4096:
        raise UserError(f"--shard: {text!r}, allowed I/N with 1 <= I <= N <= 4096")
    return i - 1, n


def _without_option(argv: list[str], name: str) -> list[str]:
    """argv less `name VALUE` / `name=VALUE` (a worker's command line: the parent's less --workers)."""
    out, skip = [], False
    for a in argv:
        if skip:
            skip = False
        elif a == name:
            skip = True
        elif not a.startswith(name + "="):
            out.append(a)
    if "sweep" in out:  # the subcommand itself (spawn_workers adds it back)
        out.remove("sweep")
    return out


def _cmd_simulate(args: argparse.Namespace) -> int:
    from mjxdart.io import plan_io

    try:
        d = plan_io.read_plan(args.plan)
    except plan_io.PlanError as e:
        raise UserError(str(e)) from None
    if args.out is not None:
        _output_dir(args.out)
    import jax
    import numpy as np

    from mjxdart.physics import board as board_mod
    from mjxdart.physics import drag as drag_mod
    from mjxdart.physics import kinematics, rollout

    scene = _plan_scene(d)
    chain = kinematics.chain_from_scene(scene)
    params, cfg, board = rollout.throw_from_plan(d)
    drag = drag_mod.from_plan(d)  # the plan's own drag model and parameters (validated by read_plan)
    noise = None
    key = None
    if args.noise_timing or args.noise_velocity:
        noise = rollout.ThrowNoise(release_timing=args.noise_timing, joint_velocity=args.noise_velocity)
        key = jax.random.PRNGKey(args.seed)
    if args.reference_step is not None and noise is not None:
        raise UserError("--reference-step: runs the plan as saved, not with --noise-timing or --noise-velocity")
    _check_reference_step(args.reference_step, scene)
    horizon = rollout.plan_horizon(d)  # None: a static scan of the plan's steps
    du = rollout.stored_commands_error(d, scene, chain, cfg, params)
    if du > rollout.COMMANDS_TOL:
        print(f"simulate: note: the plan's stored commands or initial state differ from the ones this mjxdart derives "
              f"from its parameters (max {du:.2g}): another version wrote it, or it was edited; this re-simulation "
              f"runs this version's commands, so it does not reproduce the recorded throw (the converged check and "
              f"`mjxdart render` replay the stored ones in C MuJoCo)", file=sys.stderr)  # fmt: skip
    if args.samples > 1:
        if noise is None:
            raise UserError("--samples: more than 1 needs --noise-timing or --noise-velocity (without noise every "
                            "sample is the same throw)")  # fmt: skip
        return _simulate_samples(args, d, scene, chain, cfg, params, board, drag, noise, horizon)
    extra = () if horizon is None else (horizon,)  # a traced argument, as in the search's program
    if noise is not None:
        one = lambda p, b, n=None: rollout.simulate_throw(scene, chain, cfg, p, b, drag, key, noise, n_steps=n)  # noqa: E731
        r = jax.jit(one)(params, board, *extra)
    else:  # the search's own program at the recorded vmap width: a replay is exact even for a chaotic
        r = rollout.simulate_plan(d, scene, drag)  # (slipping, saturated) throw that other widths round apart
    out = {
        "hit_board_m": [float(v) for v in r.hit_board],
        "error_mm": float(r.error) * 1e3,
        "score": board_mod.describe(int(r.points), int(r.sector), int(r.ring)),
        "recorded_hit_board_m": d.get("simulated", {}).get("hit_board"),
    }
    out["commands_match_plan"] = bool(du <= rollout.COMMANDS_TOL)
    rec = out["recorded_hit_board_m"]
    if rec is not None and noise is None:  # a plan whose commands are not the ones its parameters give is not
        #   the throw that was recorded, whatever its hit: it does not reproduce
        same_hit = bool(np.allclose(out["hit_board_m"], rec, atol=1e-4))
        out["reproduces_recorded_hit"] = same_hit and out["commands_match_plan"]
    if args.reference_step is not None:
        out.update(_reference_hits(args.plan, scene, args.reference_step, quiet=args.json))
    if noise is None and not args.no_check:  # the plan exactly as recorded, at finer physics steps
        from mjxdart.reference import convergence

        log = (lambda s: None) if args.json else (lambda s: print(f"simulate: {s}", file=sys.stderr, flush=True))
        check = convergence.check_plan(d, args.check_substeps, progress=log)
        out["convergence"] = convergence.finite_json(check)
        out["converged"] = check["converged"]
        if not args.json:
            print(convergence.describe(check), file=sys.stderr)
    if args.out is not None:
        hits = [out["hit_board_m"]] + ([rec] if rec is not None else [])
        labels = ["re-simulated"] + (["recorded"] if rec is not None else [])
        if "reference_hit_board_m" in out:
            hits, labels = hits + [out["reference_hit_board_m"]], labels + [f"C float64 at {out['reference_step_s']:g} s"]
        out["files"] = _write_simulate_files(args.out, out, np.asarray(hits, float), labels, f"{pathlib.Path(args.plan).name}")
    print(json.dumps(out) if args.json else "\n".join(f"{k}: {v}" for k, v in out.items()))
    reproduced = out.get("reproduces_recorded_hit", noise is not None)  # noise draws: nothing to reproduce
    if args.strict and (not reproduced or not out.get("converged", True)):
        why = "does not reproduce its recorded hit" if not reproduced else "has an unconverged hit"
        print(f"mjxdart simulate: --strict: the plan {why}", file=sys.stderr)
        return 1
    return 0


def _plan_scene(d: dict):
    """The bundled scene a validated plan names (plan_io.read_plan checked scene.file), checked
    against the plan's actuators and state sizes (plan_io.check_scene); UserError if they differ."""
    from mjxdart.physics import scene as scene_mod

    name = d["scene"]["file"]
    scene = scene_mod.load_scene(None if name == scene_mod.DEFAULT_SCENE else str(scene_mod.SCENE_DIR / name))
    try:
        _plan_io.check_scene(d, scene)
    except _plan_io.PlanError as e:
        raise UserError(str(e)) from None
    return scene


def _write_simulate_files(out_dir, report: dict, hits, labels, title: str, arrays: dict | None = None) -> list[str]:
    """`simulate --out DIR`: simulate.json (the printed report), hits.png (the hits on the board) and,
    for noise draws, samples.npz (`arrays`: one row per draw). Returns the files written."""
    from mjxdart.figures import plots
    from mjxdart.io import plan_io

    out = pathlib.Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    files = [str(out / "simulate.json"), str(out / "hits.png")]
    if arrays is not None:
        import numpy as np

        tmp = out / "samples.tmp.npz"
        np.savez(tmp, **arrays)
        tmp.replace(out / "samples.npz")  # atomic: a killed run leaves the old file or the new one
        files.append(str(out / "samples.npz"))
    plots.plot_hits(out / "hits.png", hits, labels=labels, title=title)
    plan_io.atomic_write_text(out / "simulate.json", json.dumps(dict(report, files=files), indent=1))
    return files


def _check_reference_step(step: float | None, scene) -> None:
    """--reference-step (already within 1e-5 .. 1e-3 s) must not be coarser than the scene's step."""
    if step is not None and step > scene.timestep:
        raise UserError(f"--reference-step: {step:g} s, allowed 1e-05 .. {scene.timestep:g} s (the scene's step)")


def _reference_hits(plan_path, scene, step: float, quiet: bool) -> dict:
    """`--reference-step`: the plan file in C MuJoCo float64 at the scene's step and at `step` (s)."""
    import numpy as np

    from mjxdart.physics import board as board_mod
    from mjxdart.reference import c_reference

    log = (lambda msg: None) if quiet else (lambda msg: print(f"[simulate] {msg}", file=sys.stderr, flush=True))
    try:
        coarse, fine = c_reference.plan_hits_float64(plan_path, (scene.timestep, step), progress=log)
    except RuntimeError as e:
        raise UserError(f"--reference-step: {e}") from None
    return {
        "c_float64_hit_board_m": coarse["hit_board_m"],
        "reference_step_s": step,
        "reference_hit_board_m": fine["hit_board_m"],
        "reference_error_mm": fine["error_m"] * 1e3,
        "reference_score": board_mod.describe(fine["points"], fine["sector"], fine["ring"]),
        "step_shift_mm": float(np.linalg.norm(np.subtract(fine["hit_board_m"], coarse["hit_board_m"]))) * 1e3,
    }


def _simulate_samples(args, d, scene, chain, cfg, params, board, drag, noise, horizon) -> int:
    """`simulate --samples N`: N noise draws of one plan (keys split from --seed), batched, in chunks
    that fit the device; prints the error distribution and the score counts."""
    import collections

    import jax
    import numpy as np

    from mjxdart.physics import board as board_mod
    from mjxdart.physics import rollout
    from mjxdart.runtime import chunking

    n = args.samples
    keys = jax.random.split(jax.random.PRNGKey(args.seed), n)

    def many(k):  # a batch of noise draws of the one throw
        n = k.shape[0]
        return rollout.simulate_throws(scene, chain, cfg, rollout.widen(params, n), rollout.widen(board, n), drag, k, noise,
                                       n_steps=horizon)  # fmt: skip

    many = jax.jit(many)
    # Chunks: what fits the device, at most 4096; on the CPU at most 64 (a 256-wide batch of this
    # program sat mostly idle without progress for minutes on the 2-core dev machine; 64 runs in ~20 s).
    cap = 64 if jax.devices()[0].platform == "cpu" else 4096
    chunk = int(min(n, cap, chunking.chunk_size(n, rollout.BYTES_PER_THROW)))
    progress = None if args.json else progress_bar("noise draws")
    r = chunking.map_in_chunks(many, chunk, keys, progress=progress)
    err = np.asarray(r.error, np.float64) * 1e3
    finite = lambda x: float(x) if np.isfinite(x) else None  # noqa: E731 (a miss or a diverged draw: inf)
    pct = lambda q: finite(np.percentile(err, q, method="inverted_cdf"))  # noqa: E731
    scores = collections.Counter(board_mod.describe(int(p), int(s), int(g))
                                 for p, s, g in zip(np.asarray(r.points), np.asarray(r.sector), np.asarray(r.ring), strict=True))  # fmt: skip
    out = {
        "samples": n,
        "noise": {"release_timing_s": args.noise_timing, "joint_velocity": args.noise_velocity, "seed": args.seed},
        "error_mm": {"median": pct(50), "p90": pct(90), "max": finite(np.max(err)), "min": finite(np.min(err))},
        "on_board_fraction": float(np.mean(~np.asarray(r.missed_board))),
        "scores": dict(scores.most_common(6)),
        "recorded_hit_board_m": d.get("simulated", {}).get("hit_board"),
    }
    if args.out is not None:
        arrays = {"hit_board_m": np.asarray(r.hit_board, np.float64), "error_m": np.asarray(r.error, np.float64),
                  "points": np.asarray(r.points), "seed": np.asarray(args.seed)}  # fmt: skip
        arrays.update({f: np.asarray(getattr(r, f)) for f in rollout.FLAGS})
        noise_txt = ", ".join(f"{k} {v:g}" for k, v in (("timing std s", args.noise_timing), ("velocity std", args.noise_velocity)) if v)
        out["files"] = _write_simulate_files(args.out, out, arrays["hit_board_m"], None, f"{n} noise draws ({noise_txt})", arrays)
    print(json.dumps(out) if args.json else "\n".join(f"{k}: {v}" for k, v in out.items()))
    return 0


def _cmd_render(args: argparse.Namespace) -> int:
    import os
    import pathlib

    os.environ.setdefault("MUJOCO_GL", "egl")  # main() set it before mujoco's import; here for direct callers
    from mjxdart.io import plan_io

    out = pathlib.Path(args.output)
    if out.suffix.lower() not in (".mp4", ".gif", ".html"):
        raise UserError(f"-o/--output: {args.output!r}, allowed a file name ending in .mp4, .gif or .html")
    if args.out is not None:  # the contract's --out DIR: the -o file name inside it
        if out.name != args.output:
            raise UserError(f"--out: with --out DIR, -o/--output is a file name inside it, not {args.output!r}")
        out = _output_dir(args.out) / out.name
    elif not out.parent.exists():
        raise UserError(f"-o/--output: directory {str(out.parent)!r} does not exist")
    try:
        d = plan_io.read_plan(args.plan)
    except plan_io.PlanError as e:
        raise UserError(str(e)) from None
    from mjxdart.figures import render

    scene = _plan_scene(d)
    log = lambda msg: print(f"[render] {msg}", file=sys.stderr)  # noqa: E731
    out.parent.mkdir(parents=True, exist_ok=True)
    try:
        rep = render.replay(scene, d, fps=args.fps, max_time=args.max_time, progress=log)
    except ValueError as e:
        raise UserError(str(e)) from None
    sim = d.get("simulated", {})
    err = sim.get("error")
    caption = (
        f"target {tuple(round(float(c), 2) for c in d['board']['centre'])} m | "
        f"plan error {'n/a' if err is None else f'{float(err) * 1e3:.1f} mm'} | {sim.get('score', 'n/a')}"
    )
    if out.suffix.lower() == ".html":  # the browser replay: no GL needed
        from mjxdart.figures import html_replay

        html_replay.write_html(out, html_replay.replay_data(scene, rep, d, caption, args.fps))
        n_frames = len(rep.t)
    else:
        log(f"rendering {len(rep.t)} frames at {args.width}x{args.height} per view")
        frames = render.render_frames(scene, rep, caption, args.width, args.height, plan=d)
        render.write_video(out, frames, args.fps)
        n_frames = len(frames)
    info = {"output": str(out), "frames": int(n_frames), "fps": args.fps,
            "replay_hit_board_m": [float(x) for x in rep.hit_board], "hit_time_s": float(rep.hit_time)}  # fmt: skip
    print(json.dumps(info) if args.json else "\n".join(f"{k}: {v}" for k, v in info.items()))
    return 0


def _cmd_bench(args: argparse.Namespace) -> int:
    plan_d = None
    if args.plan is not None:
        from mjxdart.io import plan_io

        try:
            plan_d = plan_io.read_plan(args.plan)
        except plan_io.PlanError as e:
            raise UserError(str(e)) from None
    out = _output_dir(args.out)
    import jax

    from mjxdart.io.results_file import append_rows, git_commit
    from mjxdart.runs import bench

    log = _logger(args)
    device = jax.devices()[0]
    batches = args.batches or bench.default_batches(device, args.phase)
    scene, chain = bench.load_scene_and_chain()
    stop = not args.no_stop
    if args.physics_substeps is not None and args.phase == "flight":
        raise UserError("--physics-substeps: the full-scene phase's; --phase flight has none")
    work = (bench.reference_work(scene, chain, stop, args.physics_substeps or 1) if plan_d is None
            else bench.plan_work(scene, chain, plan_d, args.plan, stop, args.physics_substeps))  # fmt: skip
    out.mkdir(parents=True, exist_ok=True)
    flight_only = args.phase == "flight"
    csv_path = out / ("bench_flight.csv" if flight_only else "bench.csv")
    runner = bench.FlightBench(scene, chain, work) if flight_only else bench.Bench(scene, chain, work)
    what = "its dart-only flight" if flight_only else f"{len(work.ctrl)} full-scene steps at most"
    log(f"{work.name} throw, {what}, on {device.device_kind}; rows go to {csv_path}")
    rows = bench.run(runner, batches, jax.random.PRNGKey(args.seed), args.repeats, args.baseline_batch, args.threads,
                     git_commit(), on_row=lambda r: append_rows(csv_path, [r]), log=log)  # fmt: skip
    if not rows:
        raise UserError(f"--batches: the smallest batch, {min(batches)}, does not fit in device memory")
    summary = {"device": device.device_kind, "throw": work.name, "phase": args.phase, "rows": rows, "csv": str(csv_path)}
    _plan_io.atomic_write_text(out / ("bench_flight.json" if flight_only else "bench.json"), json.dumps(summary, indent=1))
    if args.json:
        print(json.dumps(summary))
        return 0
    rate = "rk4_steps_per_s" if flight_only else "full_scene_steps_per_s"
    print(f"{'batch':>7} {'compile s':>9} {'throws/s':>12} {'steps/s':>9} {'C MuJoCo/s':>11} {'ratio':>6} {'XLA MB/throw':>12}")
    for r in rows:
        mb = f"{r['xla_bytes_per_throw'] / 1e6:.3f}" if r["xla_bytes_per_throw"] != "" else "-"
        print(f"{r['batch']:>7} {r['compile_s']:>9.1f} {r['throws_per_s']:>12,.0f} {r[rate] / 1e6:>8.2f}M"
              f" {r['c_mujoco_throws_per_s']:>11,.0f} {r['ratio_vs_c_mujoco']:>5.2f}x {mb:>12}")  # fmt: skip
    best = max(rows, key=lambda r: r["throws_per_s"])
    print(f"best: {best['throws_per_s'] * 60:,.0f} {'flights' if flight_only else 'full throws'} per minute at batch "
          f"{best['batch']} on {device.device_kind}; C MuJoCo on {best['c_mujoco_threads']} threads: "
          f"{best['c_mujoco_throws_per_s'] * 60:,.0f}")  # fmt: skip
    return 0


def _cmd_scene(args: argparse.Namespace) -> int:
    import mujoco
    import numpy as np

    from mjxdart.physics import scene as scene_mod

    try:
        s = scene_mod.load_scene(args.scene)
    except (FileNotFoundError, ValueError) as e:
        raise UserError(f"--scene: {e}") from None
    d = mujoco.MjData(s.mj_model)
    mujoco.mj_kinematics(s.mj_model, d)
    info = {
        "scene": str(s.path),
        "timestep_s": s.timestep,
        "nq": int(s.mj_model.nq),
        "nu": int(s.mj_model.nu),
        "flange_at_zero_m": np.round(d.site_xpos[s.index.flange_site], 6).tolist(),
        "board_centre_m": np.round(d.xpos[s.index.board_body], 6).tolist(),
    }
    print(json.dumps(info, indent=2) if args.json else "\n".join(f"{k}: {v}" for k, v in info.items()))
    return 0


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors (the usage is one `--help` away)."""

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {message}\n")


THROW_METHODS = _modes.METHODS  # jax-free: the parser is built before jax starts


def _add_search_options(p: argparse.ArgumentParser, seed_help: str) -> None:
    """The search's options, shared by `throw` and `sweep` (declared once). Each maps to a field of
    search.SearchOptions (SEARCH_FLAGS); --config FILE.toml sets any field, these flags override it."""
    p.add_argument("--config", default=None, metavar="FILE.toml",
                   help="run configuration: [run], [search] (every SearchOptions field), [robust] (every RobustOptions "
                        "field); flags given on the command line override it. Each run writes its resolved "
                        "config.toml, which repeats the run (mjxdart.io.config)")  # fmt: skip
    p.add_argument("--preset", default="paper", help="limits preset: paper, paper_strict, iiwa14, iiwa7 (default paper)")
    p.add_argument("--speed-limit", type=_bounded_float("--speed-limit", 0.1, 20.0), default=6.5,
                   help="joint-speed bound of the release NLP, rad/s (default 6.5: the paper's 5 is infeasible)")  # fmt: skip
    p.add_argument("--kind", choices=list(_modes.KINDS), default="unloaded",
                   help="ramp kind (mjxdart.planning.trajectory; default unloaded: the pads carry no load while they open)")  # fmt: skip
    p.add_argument("--starts", type=_positive_int("--starts", 1, 1_000_000), default=512,
                   help="NLP multi-starts (default 512: search.SearchOptions.n_starts)")  # fmt: skip
    p.add_argument("--candidates", type=_positive_int("--candidates", 1, 4096), default=16,
                   help="release states simulated and refined side by side (default 16)")  # fmt: skip
    p.add_argument("--method", choices=list(THROW_METHODS), default="auto",
                   help="closed-loop refinement on the simulated miss: gauss-newton (predictor Jacobian), "
                        "aim-off (NLP re-aim), cmaes (CMA-ES over rollouts), auto (gauss-newton, then "
                        "cmaes if no clean lane is within 1 mm); default auto")  # fmt: skip
    p.add_argument("--refine", type=_positive_int("--refine", 0, 100), default=12, help="closed-loop iterations (CMA-ES: generations; default 12)")
    p.add_argument("--stall", type=_positive_int("--stall", 0, 100), default=3,
                   help="stop the Gauss-Newton loop when its best accepted lane gains < 10 %% in this many "
                        "iterations (0: off; default 3)")  # fmt: skip
    p.add_argument("--seed", type=_positive_int("--seed", 0, 2**31 - 1), default=0, help=seed_help)


DEFAULT_THROW_BOARD = (1.25, -0.3, 1.2)  # m: `mjxdart throw`'s board, where the converged release is in reach
#   (0.65 mm at 1/32 ms, docs/converged-physics.md); mjxdart.physics.board.DEFAULT_CENTRE stays the seed paper's board
NO_RELEASE_HINT = (
    "no NLP start met Eq. (2) and the '{kind}' kind's rows within the '{preset}' limits on this board, so the "
    "throw above comes from the least violating ones. With kind 'unloaded' (the pads unloaded while they open, the "
    "release that converges) boards up to 1.8 m out at 1.0-1.2 m high, and 2 m out at 1.0 m high, were in reach; the seed paper's board (2, -0.3, 1.5) m is "
    "not: its releases need more torque than the servos have (docs/converged-physics.md)"
)

# command-line flag dest -> (config table, field, value transform): what a flag sets when given (the board
# stays text here: validate_board checks it and names --board)
SEARCH_FLAGS = {
    "starts": ("search", "n_starts", None), "candidates": ("search", "candidates", None),
    "refine": ("search", "refine_iterations", None), "stall": ("search", "stall_iterations", None),
    "kind": ("search", "kind", None), "method": ("search", "method", None), "speed_limit": ("search", "speed_limit", None),
    "physics_substeps": ("search", "physics_substeps", None), "verbose": ("search", "verbose", None),
    "pad_screen": ("search", "pad_screen", None),
    "robust_samples": ("robust", "samples", None), "robust_generations": ("robust", "generations", None),
    "robust_no_screen": ("robust", "screen_lanes", lambda v: not v), "robust_screen_nodes": ("robust", "screen_nodes", None),
    "robust_node_rule": ("robust", "node_rule", None),
    "board": ("run", "board", list), "preset": ("run", "preset", None), "seed": ("run", "seed", None),
    "robust_timing": ("run", "robust_timing", None), "robust_velocity": ("run", "robust_velocity", None),
}  # fmt: skip


def _given(args: argparse.Namespace, dest: str) -> bool:
    """Whether the command line gave the flag of `dest` (--dest-with-dashes, or --flag=value)."""
    flag = "--" + dest.replace("_", "-")
    return any(t == flag or t.startswith(flag + "=") for t in getattr(args, "_argv", []))


def _settings(args: argparse.Namespace):
    """(run dict, SearchOptions, ThrowNoise | None, RobustOptions | None) of a throw or sweep: the
    --config file's tables (if any), the flags given on the command line over them, and the flags'
    defaults for the rest. args' run fields (board, preset, seed, robust_*) are set to the result."""
    from mjxdart.io import config
    from mjxdart.optim import search
    from mjxdart.physics import rollout

    tables = {"run": {}, "search": {}, "robust": {}}
    if args.config is not None:
        try:
            tables = config.read(args.config)
        except config.ConfigError as e:
            raise UserError(str(e) if str(e).startswith("--config") else f"--config {args.config}: {e}") from None
    for dest, (table, field, fn) in SEARCH_FLAGS.items():
        if not hasattr(args, dest):
            continue
        if _given(args, dest) or field not in tables[table]:
            v = getattr(args, dest)
            tables[table][field] = v if fn is None else fn(v)
    run = tables["run"]
    for k in ("board", "preset", "seed", "robust_timing", "robust_velocity"):
        if k in run:
            setattr(args, k, run[k])
    noise = ropts = None
    if run.get("robust_timing") or run.get("robust_velocity"):
        noise = rollout.ThrowNoise(release_timing=run["robust_timing"], joint_velocity=run["robust_velocity"])
        try:
            ropts = config.build("robust", tables["robust"])
        except config.ConfigError as e:
            raise UserError(f"--config: {e}" if args.config else str(e)) from None
    if "lanes_within_tol" not in tables["search"]:
        tables["search"]["lanes_within_tol"] = search.ROBUST_LANES if ropts is not None and ropts.screen_lanes else 1
    try:
        options = config.build("search", tables["search"])
    except config.ConfigError as e:
        raise UserError(f"--config: {e}" if args.config else str(e)) from None
    return run, options, noise, ropts


def _write_config(out: pathlib.Path, command: str, run: dict, options, ropts) -> pathlib.Path:
    """out/config.toml: the run's resolved configuration (`--config` it to repeat the run)."""
    from mjxdart.io import config

    path = out / "config.toml"
    config.write(path, run, options, ropts, header=f"mjxdart {command}: the resolved configuration of this run "
                                                    f"(mjxdart {command} --config {path.name} repeats it)")  # fmt: skip
    return path


def _add_check_options(p: argparse.ArgumentParser, what: str, search: bool = True) -> None:
    if search:
        p.add_argument("--verbose", action="store_true",
                       help="progress lines carry every lane's error array (default: the best lane and how many are within the goal)")  # fmt: skip
        p.add_argument("--physics-substeps", type=_positive_int("--physics-substeps", 1, 256), default=8,
                       help="physics steps per 1 ms control period in the search's rollouts (each command held "
                            "over them; default 8: 1/8 ms, where unloaded plans pass the converged check)")  # fmt: skip
        p.add_argument("--pad-screen", action="store_true",
                       help="choose the lanes the converged check replays by one more MJX rollout of every lane with "
                            "2x softer pads (SearchOptions.pad_screen; one more compile and rollout)")  # fmt: skip
    p.add_argument("--check-substeps", type=_positive_int("--check-substeps", 2, 256), default=16,
                   help=f"converged-physics check of {what} (mjxdart.reference.convergence: the stored commands held per control "
                        "period in C MuJoCo float64 at the plan's step, half of it and 1/N of the period): N "
                        "(default 16)")  # fmt: skip
    p.add_argument("--no-check", action="store_true", help=f"skip the converged-physics check of {what}")


def _convergence(plan_path, args, log) -> dict | None:
    """The converged-physics check of a written plan file (None with --no-check); the file is rewritten
    with the check in `simulated.convergence` and the flag `simulated.unconverged`."""
    if args.no_check:
        return None
    from mjxdart.io import plan_io
    from mjxdart.reference import convergence

    log("converged-physics check: the stored commands in C MuJoCo float64 at finer physics steps")
    return convergence.check_plan_file(plan_path, plan_io.read_plan(plan_path), args.check_substeps, progress=log)


def _add_robust_options(p: argparse.ArgumentParser, what: str) -> None:
    """--robust-timing/-velocity/-generations/-samples (throw: the throw; sweep: every board's throw)."""
    p.add_argument("--robust-timing", type=_bounded_float("--robust-timing", 0.0, 0.01), default=0.0,
                   help=f"after the search, harden {what} (mjxdart.optim.robust: CMA-ES on its mean error over noise "
                        "draws) against this gripper-timing noise std, s (default 0: off)")  # fmt: skip
    p.add_argument("--robust-velocity", type=_bounded_float("--robust-velocity", 0.0, 0.1), default=0.0,
                   help="... and this relative joint-velocity noise std (default 0)")  # fmt: skip
    p.add_argument("--robust-generations", type=_positive_int("--robust-generations", 1, 200), default=10,
                   help="robust CMA-ES generations (default 10)")  # fmt: skip
    p.add_argument("--robust-samples", type=_positive_int("--robust-samples", 1, 256), default=8,
                   help="noise draws per member and generation (default 8)")  # fmt: skip
    p.add_argument("--robust-screen-nodes", type=_positive_int("--robust-screen-nodes", 0, 256), default=32,
                   help="the lane screen ranks on this many equal-mass gripper-timing nodes (0: on the generations' "
                        "timing nodes; default 32)")  # fmt: skip
    p.add_argument("--robust-node-rule", choices=("gauss-hermite", "equal-mass"), default="gauss-hermite",
                   help="the generations' gripper-timing nodes: Gauss-Hermite quadrature or equal-mass slices "
                        "(default gauss-hermite)")  # fmt: skip
    p.add_argument("--robust-no-screen", action="store_true",
                   help="harden the search's kept throw as is, without first ranking its accurate clean lanes under the noise")  # fmt: skip


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="mjxdart", description="GPU-batched dart throwing with an iiwa 14 in MJX.",
                epilog="Compiled programs are kept in $MJXDART_CACHE_DIR (default ~/.cache/mjxdart/xla; "
                       "MJXDART_CACHE_DIR=off turns it off), so a second run skips most compiles.")  # fmt: skip
    p.add_argument("--debug", action="store_true",
                   help="show the Python traceback of an unexpected error (otherwise one line, exit 1)")
    sub = p.add_subparsers(dest="command", required=True)

    th = sub.add_parser("throw", help="find a throw that hits the board (the main job)")
    th.add_argument("--board", nargs=3, default=list(DEFAULT_THROW_BOARD), metavar=("X", "Y", "Z"),
                    help="board face centre, m (default 1.25 -0.3 1.2, inside the envelope the converged release "
                         "reaches; the seed paper's 2 -0.3 1.5 is beyond the iiwa's torques: docs/converged-physics.md)")  # fmt: skip
    _add_search_options(th, "the search's key is PRNGKey(seed)")
    th.add_argument("--reference-step", type=_bounded_float("--reference-step", 1e-5, 1e-3), default=None,
                    help="after the search, check the plan in plain C MuJoCo float64 at this finer step, s (as "
                         "`simulate --reference-step`; summary.json's `reference`)")  # fmt: skip
    _add_check_options(th, "the plan it writes")
    _add_robust_options(th, "the throw")
    th.add_argument("--out", default="out", help="output directory (default ./out)")
    th.add_argument("--json", action="store_true", help="print one JSON summary line")
    th.set_defaults(func=_cmd_throw)

    sw = sub.add_parser("sweep", help="the throw search for many board centres, over workers/GPUs, resumable")
    sw.add_argument("--x", nargs="+", default=[1.0, 1.4, 3], metavar="V",
                    help="board centre x, m: START or START STOP COUNT (default 1.0 1.4 3: inside the converged "
                         "envelope, docs/converged-physics.md)")  # fmt: skip
    sw.add_argument("--y", nargs="+", default=[-0.5, 0.1, 3], metavar="V", help="board centre y, m (default -0.5 0.1 3)")
    sw.add_argument("--z", nargs="+", default=[1.2], metavar="V", help="board centre z, m (default 1.2)")
    sw.add_argument("--boards", default=None, help="JSON file with a list of [x, y, z] board centres, m (instead of the grid)")
    _add_search_options(sw, "board i's key is fold_in(PRNGKey(seed), i), whatever shard solves it")
    _add_check_options(sw, "every board's plan")
    _add_robust_options(sw, "every board's throw")
    sw.add_argument("--workers", type=_positive_int("--workers", 1, 64), default=1,
                    help="worker processes, worker I on GPU I (CUDA_VISIBLE_DEVICES); default 1")  # fmt: skip
    sw.add_argument("--shard", default=None, metavar="I/N",
                    help="solve only piece I of N of the boards (one per host; the journals merge in --out)")  # fmt: skip
    sw.add_argument("--engine", choices=("process", "ray"), default="process",
                    help="process: --workers processes on this machine (default); ray: one Ray actor per worker, "
                         "boards handed out as workers free up (needs .[ray]; mjxdart.runs.ray_engine)")  # fmt: skip
    sw.add_argument("--address", default=None,
                    help="with --engine ray: a running cluster's address (default: start a local one)")
    sw.add_argument("--deterministic", action="store_true",
                    help="with --engine ray: fixed shards instead of load balancing, so every board gets the warm "
                         "start, and the result, it gets from --engine process with the same --workers")  # fmt: skip
    sw.add_argument("--slurm", type=_positive_int("--slurm", 1, 4096), default=None, metavar="TASKS",
                    help="print the Slurm job-array script that runs this sweep as TASKS shards, and exit (dry run)")
    sw.add_argument("--out", default="sweep", help="output directory; a rerun resumes it (default ./sweep)")
    sw.add_argument("--json", action="store_true", help="no progress; print one JSON summary line")
    sw.set_defaults(func=_cmd_sweep)

    si = sub.add_parser("simulate", help="re-simulate a saved plan.json")
    si.add_argument("plan")
    si.add_argument("--noise-timing", type=_bounded_float("--noise-timing", 0.0, 0.1), default=0.0,
                    help="release-timing noise std, s")  # fmt: skip
    si.add_argument("--noise-velocity", type=_bounded_float("--noise-velocity", 0.0, 0.5), default=0.0,
                    help="relative joint-velocity noise std")  # fmt: skip
    si.add_argument("--seed", type=_positive_int("--seed", 0, 2**31 - 1), default=0)
    si.add_argument("--samples", type=_positive_int("--samples", 1, 1_000_000), default=1,
                    help="noise draws, batched (needs noise; prints the error distribution)")  # fmt: skip
    si.add_argument("--reference-step", type=_bounded_float("--reference-step", 1e-5, 1e-3), default=None,
                    help="also run the plan in plain C MuJoCo float64 at the scene's step and at this finer step, "
                         "s, and report both hits (README: the release is not converged at 1 ms; 3.125e-5 "
                         "resolves the default plan to ~3 mm, ~45 s on a 2-core CPU)")  # fmt: skip
    _add_check_options(si, "the plan (without noise)", search=False)
    si.add_argument("--out", default=None,
                    help="also write simulate.json, hits.png (the hits on the board) and, with --samples, "
                         "samples.npz (every draw's hit, error, score and flags) to this directory")  # fmt: skip
    si.add_argument("--strict", action="store_true",
                    help="exit 1 unless the plan reproduces its recorded hit (its stored commands are the ones its "
                         "parameters give, the hit the same) and, with the check, its hit is converged")  # fmt: skip
    si.add_argument("--json", action="store_true")
    si.set_defaults(func=_cmd_simulate)

    re = sub.add_parser("render", help="render a saved plan.json to .mp4 or .gif (headless), or .html")
    re.add_argument("plan")
    re.add_argument("-o", "--output", default="throw.mp4",
                    help="output file: .mp4 or .gif (headless video) or .html (browser replay) (default throw.mp4)")
    re.add_argument("--fps", type=_bounded_float("--fps", 1.0, 240.0), default=60.0, help="frames per second of throw time")
    re.add_argument("--width", type=_positive_int("--width", 32, 1920), default=640, help="width of each of the two views, px")
    re.add_argument("--height", type=_positive_int("--height", 32, 1080), default=480, help="height, px")
    re.add_argument("--max-time", type=_bounded_float("--max-time", 0.1, 10.0), default=2.0, help="longest replay, s")
    re.add_argument("--out", default=None, help="write the -o file into this directory (made if missing)")
    re.add_argument("--json", action="store_true")
    re.set_defaults(func=_cmd_render)

    bn = sub.add_parser("bench", help="full throws/s: MJX batches against C MuJoCo mujoco.rollout on all cores")
    bn.add_argument("--batches", type=_positive_int("--batches", 1, 1 << 20), nargs="+", default=None,
                    help="batch sizes, run in ascending order up to the largest that fits (default 256 1024 4096 "
                         "8192 16384 on a GPU, 16 on a CPU; --phase flight: 4096 .. 262144, 256)")  # fmt: skip
    bn.add_argument("--plan", default=None, help="benchmark this plan.json's throw (default: rollout.reference_throw)")
    bn.add_argument("--phase", choices=("throw", "flight"), default="throw",
                    help="throw: whole throws (default); flight: the dart-only flight phase alone, from each "
                         "throw's rigid release state (rows in bench_flight.csv)")  # fmt: skip
    bn.add_argument("--no-stop", action="store_true",
                    help="run every throw's full scene for all its steps (default: stop after the handoff)")  # fmt: skip
    bn.add_argument("--physics-substeps", type=_positive_int("--physics-substeps", 1, 256), default=None,
                    help="physics steps per 1 ms control period, each command held over them, in MJX and in the "
                         "C baseline (default: 1, or the --plan's own)")  # fmt: skip
    bn.add_argument("--repeats", type=_positive_int("--repeats", 1, 100), default=3, help="timed runs per batch (median; default 3)")
    bn.add_argument("--baseline-batch", type=_positive_int("--baseline-batch", 1, 1 << 20), default=4096,
                    help="largest C MuJoCo batch timed; larger ones scale linearly (default 4096)")  # fmt: skip
    bn.add_argument("--threads", type=_positive_int("--threads", 1, 1024), default=None,
                    help="C MuJoCo threads (default: all cores)")  # fmt: skip
    bn.add_argument("--seed", type=_positive_int("--seed", 0, 2**31 - 1), default=0,
                    help="the lanes' release-velocity perturbations: fold_in(PRNGKey(seed), batch)")  # fmt: skip
    bn.add_argument("--out", default="bench", help="output directory: bench.csv (rows appended) and bench.json (default ./bench)")
    bn.add_argument("--json", action="store_true", help="no progress; print one JSON summary line")
    bn.set_defaults(func=_cmd_bench)

    sc = sub.add_parser("scene", help="load the scene and print a summary")
    sc.add_argument("--scene", default=None, help="MJCF file (default: the bundled scene)")
    sc.add_argument("--json", action="store_true", help="print JSON")
    sc.set_defaults(func=_cmd_scene)
    for command in sub.choices.values():  # --debug also after the command; SUPPRESS keeps one given before it
        command.add_argument("--debug", action="store_true", default=argparse.SUPPRESS, help=argparse.SUPPRESS)
    return p


def _logger(args, stream=None, quiet: bool | None = None):
    """The progress printer of a command: "[HH:MM:SS +ELAPSED s] message", one line each, flushed;
    silent under --json (quiet None) or when quiet is True."""
    t0 = time.perf_counter()
    if (getattr(args, "json", False) if quiet is None else quiet):
        return lambda s: None
    return lambda s: print(f"[{time.strftime('%H:%M:%S')} +{time.perf_counter() - t0:.0f} s] {s}", file=stream or sys.stdout, flush=True)


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)  # argparse errors exit 2 with a one-line message
    args._argv = list(sys.argv[1:] if argv is None else argv)
    from mjxdart.runtime.process import configure_process

    configure_process()  # the XLA:CPU flag and full matmul precision, for this process (not on import)
    if args.command == "render":  # headless GL, before mujoco's first import reads MUJOCO_GL; a user's choice is kept
        import os

        os.environ.setdefault("MUJOCO_GL", "egl")
    from mjxdart import _import_mjx_quietly

    _import_mjx_quietly()  # without Warp, mujoco.mjx's two "Failed to import warp" lines are dropped
    if args.command in ("throw", "sweep", "simulate", "render"):
        from mjxdart.runtime import compile_cache

        compile_cache.enable(compile_cache.cache_dir())
    try:
        return int(args.func(args))
    except UserError as e:
        print(f"mjxdart {args.command}: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"mjxdart {args.command}: interrupted; files already written are complete", file=sys.stderr)
        return 130
    except Exception as e:  # the last resort: no traceback reaches a user who did not ask for one
        if args.debug:
            raise
        msg = " ".join(str(e).split())[:300] or "(no message)"
        print(f"mjxdart {args.command}: unexpected error: {type(e).__name__}: {msg} (this is a bug in mjxdart or "
              f"an input it does not check; rerun as `mjxdart --debug {args.command} ...` for the traceback)",
              file=sys.stderr)  # fmt: skip
        return 1


if __name__ == "__main__":
    sys.exit(main())
