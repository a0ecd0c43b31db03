"""Where the full-scene MJX step's time goes: pipeline stages, solver settings, and the throw's own overhead.

Two kinds of numbers, both on a batch of mid-throw states (the reference throw's held dart, 0.15 s into
the ramp, four pad contacts active; small velocity perturbations per lane):

* stages: jit(vmap(stage)) on the batch, each timed alone (median of repeats after compilation; the
  identity function's time, the cost of a call with a whole Data in and out, is subtracted as net):
  mjx.kinematics, com_pos + crb + factor_m (mass matrix), collision, make_constraint, fwd_velocity,
  fwd_actuation, fwd_acceleration, solve (the constraint solver), and the whole mjx.step; plus the
  dart drag (mjxdart.physics.drag.apply_to_data). The stages do not add up to the step exactly (fusion,
  the integrator); they show which part dominates.
* variants: a 100-step lax.scan of mjx.step under model changes (solver iterations 10 / 4 / 1,
  line-search iterations 8 (the scene had 8 until 2026-12-18, now 3), the CG solver, joint limits off, contacts off,
  all constraints off), the scene stepped by mjxdart.physics.newton.step instead (the throw program's step
  since it came: MJX's Newton solver with one Hessian factorization fewer), the throw program itself (mjxdart.physics.rollout.throw_program,
  per full-scene step: control lookup, drag, grasp bookkeeping, flight and scoring on top), and its
  setup stage alone (rollout._throw_setup: plan, commands, start state), per full-scene step too;
  and the same throws bare: the setup, then a lax.scan of the program's step (newton.step) over each throw's own commands
  for as many steps as the program ran, carrying the program's rollout.STATE_FIELDS (no drag, no
  bookkeeping, no stopping loop), so that the
  program's cost over the mid-throw scan splits into what the throw's later steps cost anyway (the
  release needs more solver iterations than the held dart) and what the program adds. Every
  "per full-scene step" figure divides by the steps the program ran (its throws' largest
  scene_steps).

At the converged step (--physics-substeps N, with --plan PLAN.json for a converged plan): every model runs
at the control period / N, the states are taken WARM_STEPS control periods in (each command held N
physics steps), a scan covers SCAN_STEPS control periods (SCAN_STEPS x N physics steps), and every
"per step" figure is per physics step. The bare-throw variant is 1 ms only (its scan runs one
program step per command) and is left out there.

The program's own step (`rollout.full_scene_step`: newton.step with RolloutConfig.solver_stragglers)
is a variant too, once per --stragglers label (default: the program's own policy). With --trace DIR
each variant's scan is also run once under `jax.profiler.trace` (DIR/<n>) and its row gains the
device's busy and idle time, kernels and device-to-host copies per physics step (gpu_trace.py:
where the step waits on the host rather than computes). --no-program leaves out the whole-throw rows;
--count-ops adds each stage's compiled fusions, dots and while loops (a proxy for its kernels).

Run: python benchmarks/profile_step.py [--batch B] [--repeats 5] [--out benchmarks/profile.csv] [--no-stages]
     [--throw reference|default-plan] [--plan PLAN.json] [--physics-substeps N]
     [--variants WORD ...]  (only the variants whose name contains a word, e.g. "scene" CG limits)
     [--stragglers LABEL ...] [--trace DIR] [--no-program] [--count-ops]
"""

from __future__ import annotations

import argparse
import copy
import dataclasses
import datetime
import functools
import json
import pathlib
import statistics
import time

import gpu_trace  # benchmarks/, this script's folder
import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx

from mjxdart.io import plan_io
from mjxdart.io.results_file import append_rows, git_commit
from mjxdart.physics import chain_kinematics, newton, rollout
from mjxdart.physics import drag as drag_mod
from mjxdart.planning import trajectory
from mjxdart.runs import bench
from mjxdart.runtime.process import configure_process

configure_process()  # the XLA:CPU flag and full matmul precision for this script (mjxdart.runtime.process)

RESULTS = pathlib.Path(__file__).resolve().parent / "profile.csv"
DEFAULT_PLAN = pathlib.Path(__file__).resolve().parent.parent / "experiments" / "results" / "default_plan_cpu.json"
SCAN_STEPS = 100
WARM_STEPS = 150  # steps into the reference throw where the states are taken


def _time(fn, *args, repeats: int) -> tuple[float, float]:
    """(compile + first call s, median call s) of a jitted fn."""
    t = time.perf_counter()
    jax.block_until_ready(fn(*args))
    first = time.perf_counter() - t
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        jax.block_until_ready(fn(*args))
        times.append(time.perf_counter() - t)
    return first, statistics.median(times)


def _traced(fn, fn_args, trace_dir, k, steps, name) -> dict:
    """Run fn(*fn_args) once under jax.profiler.trace into trace_dir/k and return the device summary
    per physics step (gpu_trace.summarize; steps: physics steps one call runs) as row fields. The
    first one (k = 0) also compiles fn once more for its HLO, so its top kernels name their source."""
    where = pathlib.Path(trace_dir) / str(k)
    with jax.profiler.trace(str(where)):
        jax.block_until_ready(fn(*fn_args))
    hlo = fn.lower(*fn_args).compile().as_text() if k == 0 else None
    s = gpu_trace.summarize(where, per=steps, hlo_text=hlo)
    (where / "summary.json").write_text(json.dumps(dict(s, name=name), indent=1))
    if s["busy_ms"] is None:  # no device plane (a CPU run): nothing to add
        return {}
    return dict(device_busy_ms_per_step=round(s["busy_ms_per_step"], 4), device_idle_share=round(s["idle_share"], 4),
                kernels_per_step=round(s["kernels_per_step"], 1), d2h_copies_per_step=round(s["d2h_copies_per_step"], 2))  # fmt: skip


def _op_counts(fn, fn_args) -> dict:
    """What XLA compiled fn(*fn_args) into, counted in its optimized HLO as row fields: the entry
    computation's fusions (each a kernel on a GPU), and dots and while loops anywhere in the module.
    A proxy for a stage's kernel count; a backend's own fusion decides the real one."""
    text = fn.lower(*fn_args).compile().as_text()
    entry = text[text.index("\nENTRY") :]
    entry = entry[: entry.index("\n}")]
    return dict(hlo_entry_fusions=entry.count(" fusion("), hlo_dots=text.count(" dot("),
                hlo_whiles=text.count(" while("))  # fmt: skip


def _model(scene, substeps=1, disable=0, **opt):
    """The scene's MJX model at the control period / substeps, with option fields changed (iterations=,
    ls_iterations=, solver=, ...) and disable flags added."""
    m = copy.deepcopy(scene.mj_model)
    m.opt.timestep = scene.timestep / substeps
    for name, value in opt.items():
        setattr(m.opt, name, value)
    m.opt.disableflags |= disable
    return mjx.put_model(m)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--batch", type=int, default=None)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--out", default=str(RESULTS))
    ap.add_argument("--no-stages", action="store_true", help="skip the single-stage timings")
    ap.add_argument("--variants", nargs="*", default=None,
                    help="only the variants whose name contains one of these words (default: all)")
    ap.add_argument("--throw", choices=("reference", "default-plan"), default="reference",
                    help="the throw whose states and program are timed: rollout.reference_throw (460 steps, "
                         "the default) or the main job's plan (experiments/results/default_plan_cpu.json, "
                         "throughput.py's headline work)")  # fmt: skip
    ap.add_argument("--plan", default=None, help="profile this plan.json's throw instead of --throw's")
    ap.add_argument("--physics-substeps", type=int, default=1,
                    help="physics steps per control period (default 1: the control period itself)")
    ap.add_argument("--stragglers", nargs="+", default=[bench.stragglers_label(rollout.RolloutConfig().solver_stragglers)],
                    help="the program's-step variant once per policy label (bench.parse_stragglers: off, 2/16, 2u/16x1, ...)")
    ap.add_argument("--trace", default=None, help="trace each variant once into this folder and add its device summary")
    ap.add_argument("--no-program", action="store_true", help="leave out the whole-throw program rows")
    ap.add_argument("--count-ops", action="store_true",
                    help="add each stage's compiled op counts (fusions, dots, while loops: a proxy for its kernels)")
    args = ap.parse_args()
    try:
        policies = {label: bench.parse_stragglers(label) for label in args.stragglers}
    except ValueError as e:
        ap.error(f"--stragglers: {e}")
    if not 1 <= args.physics_substeps <= 256:
        ap.error(f"--physics-substeps: {args.physics_substeps}, allowed 1 .. 256")
    N = args.physics_substeps
    gpu = jax.default_backend() == "gpu"
    B = args.batch or (8192 if gpu else 8)
    scene, chain = bench.load_scene_and_chain()
    if args.plan:
        work = bench.plan_work(scene, chain, plan_io.read_plan(args.plan), args.plan, physics_substeps=N)
    elif args.throw == "default-plan":
        work = bench.plan_work(scene, chain, plan_io.read_plan(DEFAULT_PLAN), "default-plan", physics_substeps=N)
    else:
        work = bench.reference_work(scene, chain, physics_substeps=N)
    params, board, cfg = work.params, work.board, work.cfg
    plan = trajectory.make_plan(params, cfg.trajectory, chain=chain)
    ctrl, _ = trajectory.actuator_commands(scene, plan)
    mx = scene.physics_model(N)
    d0 = mjx.kinematics(mx, rollout.initial_data(scene, chain, plan.q_start))
    ctrl = jnp.asarray(ctrl, d0.qpos.dtype)
    held = jnp.repeat(ctrl, N, axis=0)  # one row per physics step: each command held N steps

    @jax.jit
    def warm(d):
        def f(d, u):
            return mjx.step(mx, d.replace(ctrl=u)), None

        return jax.lax.scan(f, d, held[: WARM_STEPS * N])[0]

    d_mid = warm(d0)
    ix = scene.index
    contact = getattr(getattr(d_mid, "_impl", d_mid), "contact", None)
    n_contacts = int(np.sum(np.asarray(contact.dist) < 0)) if contact is not None else -1
    print(f"mid-throw state: {n_contacts} contacts with negative distance", flush=True)
    noise = 1e-3 * jax.random.normal(jax.random.PRNGKey(0), (B, d_mid.qvel.shape[0]), d_mid.qvel.dtype)
    batch = jax.vmap(lambda e: d_mid.replace(qvel=d_mid.qvel + e))(noise)
    u_mid = ctrl[WARM_STEPS]
    drag = drag_mod.WeathervaneDrag()
    device = jax.devices()[0].device_kind
    common = dict(date=datetime.date.today().isoformat(), commit=git_commit(), device=device, batch=B,
                  throw=args.plan or args.throw, physics_step_s=scene.timestep / N, control_period_s=scene.timestep)

    overhead = {}

    def add(kind, name, first, t, steps, **extra):
        if name.startswith("identity"):
            overhead["s"] = t
        net = t - overhead.get("s", 0.0) if kind == "stage" else t
        row = dict(common, kind=kind, name=name, compile_s=round(first - t, 2), ms_per_call=round(t * 1e3, 3),
                   net_ms_per_call=round(net * 1e3, 3),
                   steps_per_s=round(B * steps / t), us_per_step_per_throw=round(t / (B * steps) * 1e6, 4), **extra)  # fmt: skip
        print(row, flush=True)
        append_rows(pathlib.Path(args.out), [row])  # each row as it comes: a cut run keeps what it has

    stages = {
        "identity (call overhead: dispatch, Data in and out)": lambda d: d,
        "kinematics": lambda d: mjx.kinematics(mx, d),
        "com_pos+crb+factor_m": lambda d: mjx.factor_m(mx, mjx.crb(mx, mjx.com_pos(mx, d))),
        "collision": lambda d: mjx.collision(mx, d),
        "make_constraint": lambda d: mjx.make_constraint(mx, d),
        "fwd_velocity": lambda d: mjx.fwd_velocity(mx, d),
        "fwd_actuation": lambda d: mjx.fwd_actuation(mx, d),
        "fwd_acceleration": lambda d: mjx.fwd_acceleration(mx, d),
        "solve": lambda d: mjx.solve(mx, d),
        "drag (mjxdart)": lambda d: drag_mod.apply_to_data(drag, d, ix.dart_body, ix.dart_qpos, ix.dart_dof),
        "mjx.step": lambda d: mjx.step(mx, d),
    }
    stages["newton.step (the program's physics step)"] = lambda d: rollout.full_scene_step(cfg)(mx, d)
    stages["chain_kinematics (mjxdart; kinematics written out body by body)"] = lambda d: chain_kinematics.kinematics(mx, d)
    stages["newton.step with chain_kinematics"] = lambda d: newton.step(mx, d, stragglers=cfg.solver_stragglers,
                                                                         kinematics="chain")  # fmt: skip
    for name, f in (stages if not args.no_stages else {k: v for k, v in stages.items() if k.startswith("identity")}).items():
        fn = jax.jit(jax.vmap(lambda d, f=f: f(d.replace(ctrl=u_mid))))
        first, t = _time(fn, batch, repeats=args.repeats)
        add("stage", name, first, t, 1, **(_op_counts(fn, (batch,)) if args.count_ops else {}))

    variants = {  # name: (model, step function)
        "scan mjx.step (scene: iterations 10)": (mx, mjx.step),
        "scan mjx.step, iterations 4": (_model(scene, N, iterations=4), mjx.step),
        "scan mjx.step, iterations 1": (_model(scene, N, iterations=1), mjx.step),
        "scan mjx.step, line-search iterations 8 (scene: 3)": (_model(scene, N, ls_iterations=8), mjx.step),
        "scan mjx.step, solver CG (scene: Newton)": (_model(scene, N, solver=int(mujoco.mjtSolver.mjSOL_CG)), mjx.step),
        "scan mjx.step, joint limits off (pad contacts stay)": (_model(scene, N, disable=int(mujoco.mjtDisableBit.mjDSBL_LIMIT)), mjx.step),
        "scan mjx.step, contacts off": (_model(scene, N, disable=int(mujoco.mjtDisableBit.mjDSBL_CONTACT)), mjx.step),
        "scan mjx.step, constraints off": (_model(scene, N, disable=int(mujoco.mjtDisableBit.mjDSBL_CONSTRAINT)), mjx.step),
        "scan newton.step (lazy Newton direction; scene)": (mx, newton.step),
    }
    for label, policy in policies.items():  # the throw program's step
        variants[f"scan the program's step (newton.step, stragglers {label})"] = (
            mx, rollout.full_scene_step(dataclasses.replace(cfg, solver_stragglers=policy)))
        variants[f"scan the program's step with chain_kinematics (stragglers {label})"] = (
            mx, functools.partial(newton.step, stragglers=policy, kinematics="chain"))
    u = held[WARM_STEPS * N : (WARM_STEPS + SCAN_STEPS) * N]
    if args.variants is not None:
        variants = {k: v for k, v in variants.items() if any(w in k for w in args.variants)}
    for k, (name, (m, step)) in enumerate(variants.items()):

        def run(qpos, qvel, m=m, step=step):
            # fresh Data of this model (disabled constraints change the constraint arrays' sizes)
            d = mjx.make_data(m).replace(qpos=qpos, qvel=qvel, act=d_mid.act)
            return jax.lax.scan(lambda d, uk: (step(m, d.replace(ctrl=uk)), None), d, u)[0].qpos

        fn = jax.jit(jax.vmap(run))
        first, t = _time(fn, batch.qpos, batch.qvel, repeats=args.repeats)
        extra = _traced(fn, (batch.qpos, batch.qvel), args.trace, k, SCAN_STEPS * N, name) if args.trace else {}
        add("variant", name, first, t, SCAN_STEPS * N, **extra)
    if args.no_program:
        return

    program = rollout.throw_program(scene, chain, cfg)
    widen = lambda tree: jax.tree.map(lambda x: jnp.broadcast_to(jnp.asarray(x), (B,) + jnp.shape(x)), tree)  # noqa: E731
    pb = widen(params).replace(v_release=widen(params).v_release * (1 + 1e-3 * noise[:, :7]))
    boards = widen(jax.tree.map(jnp.asarray, board))
    first, t = _time(program, pb, boards, drag, repeats=max(1, args.repeats // 2))
    n_run = int(np.max(np.asarray(program(pb, boards, drag).scene_steps)))  # its stopping loop's trip count
    # scene_steps counts control periods; per physics step below (n_run x N)
    add("variant", f"throw program ({n_run} control periods x {N} physics steps + flight + scoring), per physics step",
        first, t, n_run * N)  # fmt: skip
    # the program's first stage alone (rollout._throw_setup: plan, commands by inverse dynamics, start
    # state, restart state), so the program's cost over the bare scans splits into setup and the rest
    setup = jax.jit(jax.vmap(lambda p, b: rollout._throw_setup(scene, chain, cfg, p, b, None, None)))
    first, t = _time(setup, pb, boards, repeats=args.repeats)
    add("variant", "the throw program's setup alone (plan, commands, start state), per physics step", first, t, n_run * N)
    if N > 1:  # the bare scan below runs one program step per command: the control period only
        return

    program_step = rollout.full_scene_step(cfg)

    def bare(p, b):  # the same throws without the program: setup, then the program's step over their own
        # commands, carrying what the program's loop carries (rollout.STATE_FIELDS, not the whole Data)
        carry0, ctx = rollout._throw_setup(scene, chain, cfg, p, b, None, None)

        def one(c, uk):
            return rollout._carried(program_step(mx, rollout._resumed(scene, c).replace(ctrl=uk))), None

        return jax.lax.scan(one, carry0["state"], ctx["ctrl"][:n_run])[0]["qpos"]

    first, t = _time(jax.jit(jax.vmap(bare)), pb, boards, repeats=max(1, args.repeats // 2))
    add("variant", f"the same throws bare: setup + scan of the program's step over their {n_run} commands (the program's "
        "carry; no drag, no bookkeeping, no stop), per full-scene step", first, t, n_run)  # fmt: skip


if __name__ == "__main__":
    main()
