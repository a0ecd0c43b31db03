"""Full-throw throughput: MJX batched rollouts against C MuJoCo `mujoco.rollout` on all CPU cores.

The work is one throw, simulated as a batch of slightly different copies (each lane's release
velocity scaled by 1 + 0.01 N(0, 1), so no two lanes are the same throw): ramp, WSG release, the
full scene until every lane's pads are clear of its dart (RolloutConfig.stop_after_handoff; all
steps with stop=False), then the dart-only RK4 flight to the board and scoring. The throw is
`rollout.reference_throw` (no NLP involved) or a saved plan.json.

The baseline runs the SAME command series from the same initial state for the SAME number of
full-scene steps (the most any lane of the MJX batch ran: the batch steps in lockstep), at the same
physics steps (RolloutConfig.physics_substeps per control period, and RolloutConfig.watch_substeps
after the handoff from the batch's EARLIEST lane's handoff, where MJX steps finely until its last
lane's), in
`mujoco.rollout` with one thread per core, without drag (rollout has no per-step callback; the held
dart's drag is negligible) and without the flight phase, so the ratio is if anything flattering to
the baseline. Baseline batches above `baseline_batch` are timed at that size and scaled linearly.

Compile time is reported separately (the persistent compile cache is not used here: `compile_s` is
a real compile); runs are timed after `block_until_ready`, the median of `repeats`.

The flight phase alone (`FlightBench`, `mjxdart bench --phase flight`): the dart-only RK4 flight
with weathervane drag (flight.simulate_flight at the throw program's flight_dt and flight_horizon:
a fixed-length scan) from each lane's rigid release state, against the free dart alone (the scene's
dart-only model) for the same number of steps in `mujoco.rollout` (semi-implicit Euler, one
derivative evaluation per step where RK4 makes four, no drag: flattering to the baseline again).

Used by `mjxdart bench` and benchmarks/throughput.py; one result row per batch (`measure`).
"""

from __future__ import annotations

import copy
import dataclasses
import datetime
import os
import platform
import statistics
import time
from collections.abc import Callable

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import rollout as mj_rollout

from mjxdart.io import plan_io
from mjxdart.physics import board as board_mod
from mjxdart.physics import drag as drag_mod
from mjxdart.physics import flight, kinematics, rollout
from mjxdart.physics import scene as scene_mod
from mjxdart.planning import trajectory
from mjxdart.runtime import chunking, straggler_loop
from mjxdart.runtime.progress import bar

REFERENCE_STEPS = 460  # the reference throw's time grid: 0.3 s ramp up, coast, ramp down at 1 ms
VELOCITY_SPREAD = 0.01  # relative std of the per-lane release-velocity perturbation
MAX_BATCH = 1 << 20
SINGLE_THREAD_BATCH = 128  # throws of the one-thread baseline (c_mujoco_1thread_throws_per_s)


@dataclasses.dataclass(frozen=True)
class Work:
    """One throw to benchmark, with what both simulators need.

    params: ThrowParams (unbatched); board: BoardPose; cfg: RolloutConfig of the MJX program;
    ctrl: (steps, nu) float64 actuator commands of the throw (trajectory.actuator_commands);
    qpos0: (nq,) float64 initial configuration (arm at the ramp start, dart in the grasp);
    name: 'reference' or the plan file's path.
    """

    name: str
    params: trajectory.ThrowParams
    board: board_mod.BoardPose
    cfg: rollout.RolloutConfig
    ctrl: np.ndarray
    qpos0: np.ndarray


def _work(name, scene, chain, params, board, cfg) -> Work:
    _, ctrl, qpos0 = rollout.shared_commands(scene, chain, cfg.trajectory)(params)
    qpos0 = np.asarray(qpos0, np.float64)
    return Work(name, params, board, cfg, np.asarray(ctrl, np.float64), qpos0)


def reference_work(scene, chain, stop: bool = True, physics_substeps: int = 1) -> Work:
    """rollout.reference_throw on its 460-step smooth grid; stop: end the full scene after the handoff;
    physics_substeps: physics steps per 1 ms control period (RolloutConfig.physics_substeps)."""
    params, board = rollout.reference_throw(scene, chain)
    tc = trajectory.TrajectoryConfig(kind="smooth", steps=REFERENCE_STEPS)
    cfg = rollout.RolloutConfig(trajectory=tc, stop_after_handoff=stop, physics_substeps=physics_substeps)
    return _work("reference", scene, chain, params, board, cfg)


def plan_work(scene, chain, d: dict, name: str, stop: bool = True, physics_substeps: int | None = None) -> Work:
    """A validated plan dict (plan_io.read_plan) on the horizon it was simulated with (its trajectory.steps),
    at physics_substeps per control period (None: the plan's own)."""
    params, grid_cfg, board = rollout.throw_from_plan(d)
    tc = dataclasses.replace(grid_cfg.trajectory, steps=int(d["trajectory"]["steps"]))
    n = grid_cfg.physics_substeps if physics_substeps is None else physics_substeps
    cfg = rollout.RolloutConfig(trajectory=tc, stop_after_handoff=stop, physics_substeps=n)
    return _work(name, scene, chain, params, board, cfg)


def c_mujoco_seconds(scene, ctrl: np.ndarray, qpos0: np.ndarray, batch: int, repeats: int,
                     threads: int | None = None) -> float:  # fmt: skip
    """Median seconds for `batch` open-loop rollouts of len(ctrl) steps in mujoco.rollout (threads: one
    MjData per thread, default all cores), all from qpos0 at rest, every rollout the ctrl (steps, nu)."""
    return statistics.median(c_mujoco_times(scene, ctrl, qpos0, batch, repeats, threads))


def _held_model(scene, substeps: int) -> mujoco.MjModel:
    """The scene's C model stepping substeps times per control period (timestep / substeps)."""
    if substeps == 1:
        return scene.mj_model
    m = copy.copy(scene.mj_model)
    m.opt.timestep = scene.timestep / substeps
    return m


def c_mujoco_times(scene, ctrl: np.ndarray, qpos0: np.ndarray, batch: int, repeats: int,
                   threads: int | None = None, substeps: int = 1, watch: tuple[int, int] | None = None) -> list[float]:  # fmt: skip
    """Seconds of each of `repeats` timed runs of c_mujoco_seconds' work (after one untimed warm-up).
    substeps: each command row held over this many steps of the scene's timestep / substeps (as
    RolloutConfig.physics_substeps). watch: (from_row, substeps) to hold the rows from from_row on over
    that many steps instead (RolloutConfig.watch_substeps after the handoff): the rollout then runs
    in two calls, the second from the first's end states, and a repeat's time is their sum."""
    nthread = threads or os.cpu_count() or 1
    segments = [(ctrl, substeps)]
    if watch is not None and watch[1] != substeps and 0 < watch[0] < len(ctrl):
        segments = [(ctrl[: watch[0]], substeps), (ctrl[watch[0] :], watch[1])]
    init = np.tile(initial_state(scene.mj_model, qpos0), (batch, 1))
    total = np.zeros(repeats)
    for i, (rows, n) in enumerate(segments):
        m = _held_model(scene, n)
        control = np.tile(np.repeat(rows, n, axis=0)[None], (batch, 1, 1))
        total += _timed_rollouts(m, nthread, init, repeats, control=control)
        if i + 1 < len(segments):  # the next segment starts where this one ends (untimed)
            init = mj_rollout.rollout(m, [mujoco.MjData(m) for _ in range(nthread)], init, control=control)[0][:, -1]
    return [float(t) for t in total]


def _timed_rollouts(m: mujoco.MjModel, threads: int, init: np.ndarray, repeats: int, **kwargs) -> list[float]:
    """Seconds of each of `repeats` mujoco.rollout calls from the (batch, nstate) states `init` on
    `threads` MjData (kwargs: its control= or nstep=), after one untimed two-rollout warm-up of the
    thread pool."""
    datas = [mujoco.MjData(m) for _ in range(threads)]
    warm = {k: (v[:2] if isinstance(v, np.ndarray) else v) for k, v in kwargs.items()}
    mj_rollout.rollout(m, datas, init[:2], **warm)
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        mj_rollout.rollout(m, datas, init, persistent_pool=True, **kwargs)
        times.append(time.perf_counter() - t)
    return times


def stragglers_label(policy: straggler_loop.StragglerPolicy | None) -> str:
    """'off' (None), or 'LOCKSTEP/ROUNDS' for a policy whose rounds each gather 1/ROUNDS of the batch
    (StragglerPolicy.lockstep and round_share), with 'u' after LOCKSTEP where the lockstep iterations
    are unrolled, 'FIRST:' before ROUNDS where the first round gathers 1/FIRST (first_round_share),
    'xK' after ROUNDS where each round runs K iterations (round_iterations), and '@MIN_LANES' where
    min_lanes is not the default."""
    if policy is None:
        return "off"
    first = "" if policy.first_round_share is None else f"{1 / policy.first_round_share:g}:"
    label = f"{policy.lockstep}{'u' if policy.unrolled else ''}/{first}{1 / policy.round_share:g}"
    if policy.round_iterations is not None:
        label += f"x{policy.round_iterations}"
    return label if policy.min_lanes == straggler_loop.StragglerPolicy().min_lanes else f"{label}@{policy.min_lanes}"


def parse_stragglers(label: str) -> straggler_loop.StragglerPolicy | None:
    """stragglers_label's inverse: 'off' -> None, 'LOCKSTEP[u]/[FIRST:]ROUNDS[xK][@MIN_LANES]' -> a
    StragglerPolicy. Raises ValueError naming the allowed form."""
    if label == "off":
        return None
    try:
        head, at, lanes = label.partition("@")
        lockstep, rounds = head.split("/")
        unrolled = lockstep.endswith("u")
        rounds, x, k = rounds.partition("x")
        first, colon, rounds = rounds.rpartition(":")
        kwargs = {"min_lanes": int(lanes)} if at else {}
        if colon:
            kwargs["first_round_share"] = 1.0 / int(first)
        if x:
            kwargs["round_iterations"] = int(k)
        return straggler_loop.StragglerPolicy(lockstep=int(lockstep.removesuffix("u")), round_share=1.0 / int(rounds),
                                              unrolled=unrolled, **kwargs)  # fmt: skip
    except (ValueError, ZeroDivisionError) as e:
        raise ValueError(f"stragglers: {label!r}, allowed 'off' or LOCKSTEP[u]/[FIRST:]ROUNDS[xK][@MIN_LANES] "
                         "(integers, e.g. 2/16: two iterations together, rounds of 1/16 of the batch; 2u/16x1: the two "
                         f"unrolled, each round one iteration; 1/4:32x1: a first round of 1/4, then 1/32): {e}") from None  # fmt: skip


def host_cpu() -> str:
    """The host's CPU model and logical core count, e.g. 'Intel(R) Xeon(R) Processor x16' (the C MuJoCo
    baseline's machine: its speed differs between machines of the same device kind)."""
    name = ""
    try:
        with open("/proc/cpuinfo") as f:
            name = next((line.split(":", 1)[1].strip() for line in f if line.startswith("model name")), "")
    except OSError:
        pass
    name = name or platform.processor() or platform.machine() or "unknown"
    return f"{name} x{os.cpu_count() or 1}"


def initial_state(m: mujoco.MjModel, qpos0: np.ndarray) -> np.ndarray:
    """(mj_stateSize(FULLPHYSICS),) float64: the model at qpos0, at rest, time 0."""
    d = mujoco.MjData(m)
    d.qpos[:] = qpos0
    state = np.zeros(mujoco.mj_stateSize(m, mujoco.mjtState.mjSTATE_FULLPHYSICS))
    mujoco.mj_getState(m, d, state, mujoco.mjtState.mjSTATE_FULLPHYSICS)
    return state


def lanes(work: Work, batch: int, key: jax.Array):
    """(params, boards) with a leading batch axis: the work's throw with each lane's release velocity
    scaled by 1 + VELOCITY_SPREAD * N(0, 1) (per joint), all on the work's board."""
    pert = 1.0 + VELOCITY_SPREAD * jax.random.normal(key, (batch, 7))
    pb = jax.tree.map(lambda x: jnp.broadcast_to(x, (batch,) + jnp.shape(x)), work.params)
    pb = pb.replace(v_release=pb.v_release * pert)
    bb = jax.tree.map(lambda x: jnp.broadcast_to(jnp.asarray(x, jnp.float32), (batch,) + np.shape(x)), work.board)
    return pb, bb


def is_out_of_memory(e: BaseException) -> bool:
    """Whether an XLA error is the device running out of memory (the batch does not fit)."""
    return "RESOURCE_EXHAUSTED" in str(e) or "out of memory" in str(e).lower()


def compile_and_time(jitted, args: tuple, repeats: int):
    """(compiled, compile_s, outputs, run_s): jitted lowered and compiled for args (timed apart), run
    once to warm, then `repeats` timed runs after block_until_ready; run_s is their median."""
    t = time.perf_counter()
    compiled = jitted.lower(*args).compile()
    compile_s = time.perf_counter() - t
    out = jax.block_until_ready(compiled(*args))
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        out = jax.block_until_ready(compiled(*args))
        times.append(time.perf_counter() - t)
    return compiled, compile_s, out, statistics.median(times)


class Bench:
    """The MJX program for one Work, jitted once (each batch size compiles once, in `measure`)."""

    def __init__(self, scene, chain, work: Work, drag: drag_mod.DragModel | None = None):
        self.scene, self.work = scene, work
        self.sim = rollout.batched_throws(scene, chain, work.cfg, drag or drag_mod.WeathervaneDrag())
        self.device = jax.devices()[0]

    def measure(self, batch: int, key: jax.Array, repeats: int = 3, baseline_batch: int = 4096,
                threads: int | None = None, commit: str = "unknown") -> dict:  # fmt: skip
        """Times one batch size: compile, MJX runs, the C MuJoCo baseline on the same steps. One row:
        date, commit, device, batch, full_scene_steps (the lockstep batch's), compile_s, run_s (median),
        throws_per_s, full_scene_steps_per_s, physics_steps_per_s (those the lockstep batch ran: the
        physics step until its last lane's handoff, the watch's after), c_mujoco_threads, c_mujoco_throws_per_s,
        ratio_vs_c_mujoco (baseline time / MJX time, both medians), c_mujoco_best_throws_per_s and
        ratio_vs_best_c_mujoco (the baseline's fastest repeat: the ratio least flattering to MJX; the
        baseline moved by 35 % between runs on one GPU machine, and 2x between two), peak_device_bytes_per_throw (the
        device's peak since the process started, over batch: a per-throw figure only for batches run
        in ascending order; empty where the backend reports none), xla_bytes_per_throw (the compiled
        program's arguments + outputs + temporaries, over batch), c_mujoco_1thread_throws_per_s (the
        same throws on one thread, min(batch, baseline_batch, SINGLE_THREAD_BATCH) of them, one run: it
        tells a host's per-core speed from its scaling over cores), host_cpu (the baseline's CPU model
        and core count, `host_cpu`), valid_fraction, program
        ('stop'|'no-stop'), throw (the work's name), mean_scene_steps, solver_iterations,
        ls_iterations, solver_tolerance, integrator (the full model's, plan_io.INTEGRATOR_NAMES),
        watch_substeps (RolloutConfig.watch_steps), clear_distance_m (RolloutConfig.clear_distance),
        solver_stragglers (stragglers_label of RolloutConfig.solver_stragglers: 'off' or LOCKSTEP/ROUNDS), newton ('lazy': the program steps with mjxdart.physics.newton.step,
        'mjx': with mjx.step; RolloutConfig.lazy_newton), flight_loop ('stop': the flight ends at the
        board crossing, 'scan': it runs its whole horizon; RolloutConfig.flight_stop_at_crossing), lane_chunk (the lanes of one MJX call inside the program where
        chunking.lane_cap narrows it, e.g. jaxlib 0.10 on a CPU; empty: the whole batch at once).
        Raises the XLA error if the batch does not fit."""
        if not 1 <= batch <= MAX_BATCH:
            raise ValueError(f"batch: {batch} is outside 1..{MAX_BATCH}")
        pb, bb = lanes(self.work, batch, key)
        compiled, compile_s, out, run_s = compile_and_time(self.sim, (pb, bb), repeats)
        steps = int(np.max(np.asarray(out.scene_steps)))
        nb = min(batch, baseline_batch)
        nthread = threads or os.cpu_count() or 1
        sub = self.work.cfg.physics_substeps
        # the watch after the handoff (RolloutConfig.watch_substeps) from the earliest lane's handoff:
        # the MJX batch steps finely until its last lane's, so this flatters the baseline
        hand = self._handoff_periods(out.handoff_time)
        watch = (int(hand.min()), self.work.cfg.watch_steps) if hand.size else None
        base_times = c_mujoco_times(self.scene, self.work.ctrl[:steps], self.work.qpos0, nb, repeats, nthread, sub, watch)
        base_s, base_best_s = statistics.median(base_times) * (batch / nb), min(base_times) * (batch / nb)
        n1 = min(nb, SINGLE_THREAD_BATCH)
        one_s = c_mujoco_times(self.scene, self.work.ctrl[:steps], self.work.qpos0, n1, 1, 1, sub, watch)[0]
        return dict(
            date=datetime.date.today().isoformat(),
            commit=commit,
            device=self.device.device_kind,
            batch=batch,
            full_scene_steps=steps,
            compile_s=round(compile_s, 2),
            run_s=round(run_s, 4),
            throws_per_s=round(batch / run_s, 1),
            full_scene_steps_per_s=round(batch * steps / run_s),
            physics_steps_per_s=round(batch * self._lockstep_physics_steps(steps, hand) / run_s),
            c_mujoco_threads=nthread,
            c_mujoco_throws_per_s=round(batch / base_s, 1),
            ratio_vs_c_mujoco=round(base_s / run_s, 2),
            c_mujoco_best_throws_per_s=round(batch / base_best_s, 1),
            ratio_vs_best_c_mujoco=round(base_best_s / run_s, 2),
            c_mujoco_1thread_throws_per_s=round(n1 / one_s, 1),
            host_cpu=host_cpu(),
            peak_device_bytes_per_throw=_peak_bytes_per_throw(self.device, batch),
            xla_bytes_per_throw=_xla_bytes_per_throw(compiled, batch),
            valid_fraction=float(np.mean(np.asarray(out.valid))),
            program=("stop" if self.work.cfg.stop_after_handoff else "no-stop"),
            throw=self.work.name,
            mean_scene_steps=round(float(np.mean(np.asarray(out.scene_steps))), 1),
            solver_iterations=int(self.scene.mj_model.opt.iterations),
            ls_iterations=int(self.scene.mj_model.opt.ls_iterations),
            solver_tolerance=float(self.scene.mj_model.opt.tolerance),
            integrator=plan_io.INTEGRATOR_NAMES[int(self.scene.mj_model.opt.integrator)],
            newton="lazy" if self.work.cfg.lazy_newton else "mjx",
            flight_loop="stop" if rollout._flight_stops(self.work.cfg) else "scan",
            lane_chunk=chunking.lane_cap(self.device) or "",
            control_period_s=self.work.cfg.trajectory.dt,
            physics_step_s=self.work.cfg.physics_step,
            watch_substeps=self.work.cfg.watch_steps,
            clear_distance_m=self.work.cfg.clear_distance,
            solver_stragglers=stragglers_label(self.work.cfg.solver_stragglers),
        )

    def _handoff_periods(self, handoff_time) -> np.ndarray:
        """(lanes,) int: the control periods before each lane's handoff (its finite handoff times)."""
        t = np.asarray(handoff_time, np.float64)
        return np.round(t[np.isfinite(t)] / self.work.cfg.trajectory.dt).astype(int)

    def _lockstep_physics_steps(self, steps: int, hand: np.ndarray) -> int:
        """Physics steps the lockstep batch ran over `steps` control periods: the fine step until its
        last lane's handoff (hand: _handoff_periods), the watch's after."""
        cfg = self.work.cfg
        fine = min(steps, int(hand.max())) if hand.size else steps
        return fine * cfg.physics_substeps + (steps - fine) * cfg.watch_steps


class FlightBench:
    """The dart-only flight of one Work, jitted once: the flight phase's throws/s (module docstring)."""

    def __init__(self, scene, chain, work: Work, drag: drag_mod.DragModel | None = None):
        self.scene, self.chain, self.work = scene, chain, work
        self.dt, self.horizon = float(work.cfg.flight_dt), float(work.cfg.flight_horizon)
        self.steps = int(np.ceil(self.horizon / self.dt))
        body = flight.dart_body_from_scene(scene)
        drag = drag or drag_mod.WeathervaneDrag()
        self.sim = jax.jit(jax.vmap(lambda st, b: flight.simulate_flight(body, drag, b, st, self.dt, self.horizon)))
        self.release = jax.jit(jax.vmap(lambda q, v: kinematics.dart_release_state(chain, q, v)))
        self.dart_model = scene_mod.load_dart_only_model(str(scene.path))
        self.device = jax.devices()[0]

    def c_initial_states(self, states, batch: int) -> np.ndarray:
        """(batch, nstate) FULLPHYSICS states of the dart-only model at the first `batch` DartStates (free
        joint: COM position, quaternion, world linear velocity, body-frame angular velocity, as DartState)."""
        m = self.dart_model
        d = mujoco.MjData(m)
        init = np.zeros((batch, mujoco.mj_stateSize(m, mujoco.mjtState.mjSTATE_FULLPHYSICS)))
        host = jax.tree.map(lambda x: np.asarray(x, np.float64)[:batch], states)
        for i in range(batch):
            d.qpos[:] = np.concatenate([host.pos[i], host.quat[i]])
            d.qvel[:] = np.concatenate([host.vel[i], host.omega[i]])
            mujoco.mj_getState(m, d, init[i], mujoco.mjtState.mjSTATE_FULLPHYSICS)
        return init

    def c_mujoco_times(self, states, batch: int, repeats: int, threads: int) -> list[float]:
        """Seconds of each of `repeats` timed runs of `batch` free-dart rollouts of self.steps steps in
        mujoco.rollout from the first `batch` release states (c_initial_states)."""
        init = self.c_initial_states(states, batch)
        return _timed_rollouts(self.dart_model, threads, init, repeats, nstep=self.steps)

    def measure(self, batch: int, key: jax.Array, repeats: int = 3, baseline_batch: int = 4096,
                threads: int | None = None, commit: str = "unknown") -> dict:  # fmt: skip
        """One batch size: date, commit, device, phase ('flight'), batch, flight_steps (RK4 steps per
        throw), compile_s, run_s, throws_per_s, rk4_steps_per_s, c_mujoco_threads, c_mujoco_throws_per_s
        (the free dart, same steps), ratio_vs_c_mujoco (medians), c_mujoco_best_throws_per_s and
        ratio_vs_best_c_mujoco (the baseline's fastest repeat), host_cpu, xla_bytes_per_throw,
        crossed_fraction, throw."""
        if not 1 <= batch <= MAX_BATCH:
            raise ValueError(f"batch: {batch} is outside 1..{MAX_BATCH}")
        pb, bb = lanes(self.work, batch, key)
        states = jax.block_until_ready(self.release(pb.q_release, pb.v_release))
        compiled, compile_s, out, run_s = compile_and_time(self.sim, (states, bb), repeats)
        nb = min(batch, baseline_batch)
        nthread = threads or os.cpu_count() or 1
        base_times = self.c_mujoco_times(states, nb, repeats, nthread)
        base_s, base_best_s = statistics.median(base_times) * (batch / nb), min(base_times) * (batch / nb)
        return dict(
            date=datetime.date.today().isoformat(),
            commit=commit,
            device=self.device.device_kind,
            phase="flight",
            batch=batch,
            flight_steps=self.steps,
            compile_s=round(compile_s, 2),
            run_s=round(run_s, 5),
            throws_per_s=round(batch / run_s, 1),
            rk4_steps_per_s=round(batch * self.steps / run_s),
            c_mujoco_threads=nthread,
            c_mujoco_throws_per_s=round(batch / base_s, 1),
            ratio_vs_c_mujoco=round(base_s / run_s, 2),
            c_mujoco_best_throws_per_s=round(batch / base_best_s, 1),
            ratio_vs_best_c_mujoco=round(base_best_s / run_s, 2),
            host_cpu=host_cpu(),
            xla_bytes_per_throw=_xla_bytes_per_throw(compiled, batch),
            crossed_fraction=float(np.mean(np.asarray(out.crossed))),
            throw=self.work.name,
        )


def _peak_bytes_per_throw(device, batch: int):
    try:
        peak = (device.memory_stats() or {}).get("peak_bytes_in_use")
    except Exception:  # noqa: BLE001 - CPU devices have no memory stats
        peak = None
    return round(peak / batch) if peak else ""


def _xla_bytes_per_throw(compiled, batch: int):
    try:
        m = compiled.memory_analysis()
        total = m.argument_size_in_bytes + m.output_size_in_bytes + m.temp_size_in_bytes
    except Exception:  # noqa: BLE001 - not every backend implements memory_analysis
        return ""
    return round(total / batch)


def run(bench: Bench | FlightBench, batches: list[int], key: jax.Array, repeats: int = 3, baseline_batch: int = 4096,
        threads: int | None = None, commit: str = "unknown",
        on_row: Callable[[dict], None] = lambda row: None, log: Callable[[str], None] = print) -> list[dict]:  # fmt: skip
    """measure() for each batch size in ascending order (so the device's peak memory is the current
    batch's), lane perturbations from fold_in(key, batch); on_row(row) after each (to save it at once).
    Stops at the first batch that does not fit in device memory (logged): the largest that fits is
    the last row. Returns the rows."""
    rows = []
    ordered = sorted(set(batches))
    for n, b in enumerate(ordered):
        log(f"{bar(n, len(ordered), 12)} batch {b}: compiling and timing the jax program ({repeats} runs), then C MuJoCo on the same steps")
        try:
            row = bench.measure(b, jax.random.fold_in(key, b), repeats, baseline_batch, threads, commit)
        except Exception as e:  # noqa: BLE001 - XlaRuntimeError is not importable by one stable name
            if not is_out_of_memory(e):
                raise
            log(f"batch {b} does not fit in device memory; stopping here ({str(e).splitlines()[0][:160]})")
            break
        steps = f"{row['full_scene_steps']} full-scene steps" if "full_scene_steps" in row else f"{row['flight_steps']} RK4 steps"
        log(f"{bar(n + 1, len(ordered), 12)} batch {b}: {row['throws_per_s']:,.0f} throws/s ({steps}), "
            f"C MuJoCo {row['c_mujoco_throws_per_s']:,.0f} on {row['c_mujoco_threads']} threads: {row['ratio_vs_c_mujoco']:.2f}x"
            + (f" ({row['ratio_vs_best_c_mujoco']:.2f}x against its fastest run)" if "ratio_vs_best_c_mujoco" in row else "")
            + (f"; C on one thread {row['c_mujoco_1thread_throws_per_s']:,.0f}" if "c_mujoco_1thread_throws_per_s" in row else ""))  # fmt: skip
        rows.append(row)
        on_row(row)
    return rows


def default_batches(device, phase: str = "throw") -> list[int]:
    """Throws: 256..16384 on a GPU (the benchmark issue's range; larger with --batches), 16 elsewhere.
    The flight alone is ~35x cheaper per step: 4096..262144 on a GPU, 256 elsewhere."""
    if phase == "flight":
        return [4096, 16384, 65536, 262144] if device.platform == "gpu" else [256]
    return [256, 1024, 4096, 8192, 16384] if device.platform == "gpu" else [16]


def load_scene_and_chain():
    scene = scene_mod.load_scene()
    return scene, kinematics.chain_from_scene(scene)
