"""Plain C MuJoCo in float64 as an independent reference for a throw, on any grid step.

The search, `mjxdart simulate` and the tests' replays run the scene at its own 1 ms step. This module
runs the same continuous-time throw (trajectory.ThrowParams) on another grid: the scene with another
timestep (and optionally another pad-contact time constant), the command series derived on that
grid, stepped in C MuJoCo with the dart's drag applied every step in float64. What it answers: how
far a hit of the 1 ms model is from the continuous-time model (experiments/timestep_convergence.py,
tests/test_convergence.py).
"""

from __future__ import annotations

import argparse
import copy
import dataclasses
import hashlib
import json
import os
import pathlib
import subprocess
import sys
import tempfile

import jax.numpy as jnp
import mujoco
import numpy as np

from mjxdart.physics import board as board_mod
from mjxdart.physics import drag as drag_mod
from mjxdart.physics import kinematics, rollout
from mjxdart.physics import scene as scene_mod
from mjxdart.planning import trajectory


def scene_variant(directory: str | pathlib.Path, dt: float, pad_time_constant: float | None = None,
                  pad_solimp: tuple | None = None, friction_scale: float | None = None,
                  cone: str | None = None) -> scene_mod.Scene:  # fmt: skip
    """The bundled throw scene with timestep `dt` (s) and, if given, every pad pair's solref time
    constant (s), solimp (3 or 5 numbers: dmin, dmax, width m[, midpoint, power]) and friction
    (scaled by friction_scale), and the friction cone ('pyramidal' or 'elliptic'), written as an MJCF
    file into `directory` and loaded from there."""
    if not 1e-6 <= dt <= 0.01:
        raise ValueError(f"dt: {dt!r}, allowed 1e-6 .. 0.01 s")
    if pad_time_constant is not None and not 0.0 < pad_time_constant <= 1.0:
        raise ValueError(f"pad_time_constant: {pad_time_constant!r}, allowed 0 < value <= 1 s")
    if pad_solimp is not None:
        ok = len(pad_solimp) in (3, 5) and all(0.0 < x < 1.0 for x in pad_solimp[:2]) and pad_solimp[2] > 0.0
        if not ok:
            raise ValueError(f"pad_solimp: {pad_solimp!r}, allowed (dmin, dmax, width[, midpoint, power]) with "
                             "0 < dmin, dmax < 1 and width > 0 m")  # fmt: skip
    if friction_scale is not None and not 0.0 < friction_scale <= 10.0:
        raise ValueError(f"friction_scale: {friction_scale!r}, allowed 0 < value <= 10")
    cones = {"pyramidal": mujoco.mjtCone.mjCONE_PYRAMIDAL, "elliptic": mujoco.mjtCone.mjCONE_ELLIPTIC}
    if cone is not None and cone not in cones:
        raise ValueError(f"cone: {cone!r}, allowed {', '.join(cones)}")
    spec = mujoco.MjSpec.from_file(str(scene_mod.SCENE_DIR / scene_mod.DEFAULT_SCENE))
    spec.option.timestep = dt
    if cone is not None:
        spec.option.cone = cones[cone]
    for pair in spec.pairs:
        if friction_scale is not None:
            pair.friction = [float(x) * friction_scale for x in pair.friction]
        if pad_time_constant is not None:
            pair.solref = [pad_time_constant, pair.solref[1]]
        if pad_solimp is not None:
            pair.solimp = list(pad_solimp) + list(pair.solimp[len(pad_solimp) :])
    tag = "" if pad_solimp is None else "_si" + "_".join(f"{x:g}" for x in pad_solimp)
    tag += ("" if friction_scale is None else f"_mu{friction_scale:g}") + ("" if cone is None else f"_{cone}")
    path = pathlib.Path(directory) / f"scene_dt{dt:g}_tc{pad_time_constant}{tag}.xml"
    path.write_text(spec.to_xml())
    return scene_mod.read_scene(str(path))  # uncached: see scene.load_scene


def command_series(scene: scene_mod.Scene, params: trajectory.ThrowParams, kind: str, duration: float,
                   position_limit: tuple | None = None):  # fmt: skip
    """(ctrl (N, nu) float64, qpos0 (nq,) float64): the throw's servo and finger commands on the
    scene's own grid (N = ceil(duration / timestep)) and the settled grasp it starts from.

    position_limit: (7,) rad or None, as TrajectoryConfig.position_limit (a saved plan's
    `trajectory.position_limit`): the ramps' rest ends pulled inside it. A plan made with one must be
    re-derived with it, or its ramps run past the joint range."""
    dt = scene.timestep
    chain = kinematics.chain_from_scene(scene)
    cfg = trajectory.TrajectoryConfig(kind=kind, dt=dt, steps=int(np.ceil(duration / dt)), position_limit=position_limit)
    _, ctrl, qpos0 = rollout.shared_commands(scene, chain, cfg)(params)
    ctrl, qpos0 = np.array(ctrl, np.float64), np.array(qpos0, np.float64)
    return ctrl, qpos0


def drag_row_float64(model: drag_mod.DragModel, rot: np.ndarray, lin_vel_world: np.ndarray,
                     ang_vel_body: np.ndarray) -> np.ndarray:  # fmt: skip
    """The drag on the dart as an `xfrc_applied` row (6,) float64: WORLD-frame [force N; torque N m]
    at the COM, for the dart-to-world rotation rot (3, 3), the COM velocity (3,) m/s in the world and
    the angular velocity (3,) rad/s in the dart frame (free-joint qvel order).

    The same physics as mjxdart.physics.drag.xfrc_applied_world (its module docstring: the weathervane
    model and Eq. (1)), written again in NumPy float64 so that the C reference does not run the JAX
    model it checks; one C step here costs ~16 us, a jitted JAX call per step cost ~64 us and was
    half of a 1/32 ms replay. tests/test_drag.py holds the two to 1e-12."""
    R = np.asarray(rot, np.float64)
    w = np.asarray(ang_vel_body, np.float64)
    v = R.T @ (np.asarray(lin_vel_world, np.float64) - np.asarray(model.wind, np.float64))
    if isinstance(model, drag_mod.MatrixDrag):
        V = np.concatenate([w, v])
        f = np.asarray(model.matrix, np.float64) @ (np.sign(V) * V * V)
        torque, force = f[:3], f[3:]
    else:
        rho, ca, cn = float(model.air_density), float(model.axial_area), float(model.normal_area)
        l, r_roll = float(model.cp_offset), float(model.roll_radius)
        q_s = 0.5 * rho * np.sqrt(v @ v + drag_mod._SPEED_EPS**2)
        # the centre of pressure at (0, 0, -l): its velocity v + w x r_cp, cross-flow part only
        v_cp_x, v_cp_y = v[0] - w[1] * l, v[1] + w[0] * l
        n_x, n_y = -q_s * cn * v_cp_x, -q_s * cn * v_cp_y
        force = np.array([n_x, n_y, -q_s * ca * v[2]])
        # r_cp x F_n with r_cp = (0, 0, -l): (l n_y, -l n_x, 0); roll damping about the dart axis
        torque = np.array([l * n_y, -l * n_x, -q_s * cn * r_roll**2 * w[2]])
    return np.concatenate([R @ force, R @ torque])


def c_mujoco_hit(scene, ctrl: np.ndarray, qpos0: np.ndarray, board: board_mod.BoardPose, drag, t_max: float = 2.0,
                 trace: list | None = None, trace_every: float = 0.01, hold: int = 1,
                 qvel0: np.ndarray | None = None, on_step=None):  # fmt: skip
    """Float64 C MuJoCo run of a command series (N, nu), each row held for `hold` steps of the scene's
    timestep (zero-order hold: a command series of control period hold x timestep; the last row held
    after the end), the drag (drag_row_float64) on the dart every step, until the
    dart tip crosses the board face or t_max (s), from qpos0 (nq,) and qvel0 (nv,) (default: at rest).

    Returns (hit (2,) m in board coordinates or NaN, time of the crossing s, last pad contact s).
    With `trace` (a list), appends every trace_every s a tuple (t s, arm q (7,) rad, arm qdot (7,)
    rad/s, dart [v; omega] (6,) world m/s and rad/s, number of contacts). on_step(d), if given, is
    called with the MjData after every mj_step (to read d.solver_niter, say; it must not write d)."""
    m, ix = scene.mj_model, scene.index
    dt = m.opt.timestep
    d = mujoco.MjData(m)
    d.qpos[:] = qpos0
    if qvel0 is not None:
        d.qvel[:] = qvel0
    centre, rot = np.asarray(board.centre, np.float64), np.asarray(board.rot, np.float64)
    d.mocap_pos[ix.board_mocap] = centre
    d.mocap_quat[ix.board_mocap] = board_mod.board_quat(board)
    mujoco.mj_forward(m, d)
    va = ix.dart_dof
    side_prev, last_contact = float(rot[:, 2] @ (d.site_xpos[ix.tip_site] - centre)), np.nan
    every = max(1, int(round(trace_every / dt)))
    for k in range(int(np.ceil(t_max / dt))):
        if trace is not None and k % every == 0:
            # d.ncon is of the state before the last step; the position stage gives this state's
            mujoco.mj_fwdPosition(m, d)
            trace.append((k * dt, d.qpos[:7].copy(), d.qvel[:7].copy(), d.qvel[va : va + 6].copy(), int(d.ncon)))
        d.ctrl[:] = ctrl[min(k // hold, len(ctrl) - 1)]
        R = d.xmat[ix.dart_body].reshape(3, 3)
        d.xfrc_applied[ix.dart_body] = drag_row_float64(drag, R, d.qvel[va : va + 3], d.qvel[va + 3 : va + 6])
        tip_prev = d.site_xpos[ix.tip_site].copy()
        mujoco.mj_step(m, d)  # its collision stage saw the state at k dt
        if on_step is not None:
            on_step(d)
        if d.ncon:
            last_contact = k * dt
        mujoco.mj_kinematics(m, d)  # mj_step leaves the poses of the state before it
        tip = d.site_xpos[ix.tip_site]
        side = float(rot[:, 2] @ (tip - centre))
        if side_prev > 0.0 >= side:
            p = tip_prev + (tip - tip_prev) * side_prev / (side_prev - side)
            return (rot.T @ (p - centre))[:2], (k + 1) * dt, last_contact
        side_prev = side
    return np.full(2, np.nan), np.nan, last_contact


def throw_hits(params: trajectory.ThrowParams, cfg: trajectory.TrajectoryConfig, board: board_mod.BoardPose, steps,
               directory: str | pathlib.Path, pad_time_constant: float | None = None, pad_solimp: tuple | None = None,
               progress=None) -> list[dict]:  # fmt: skip
    """A throw in C MuJoCo float64 on each grid step of `steps` (s): the kind, horizon (cfg.steps x
    cfg.dt) and position_limit of `cfg`, commands derived on each grid (as `command_series`), the pads
    as the scene has them unless pad_time_constant / pad_solimp are given (as `scene_variant`).
    The commands are derived in the precision jax runs in (float32 unless x64 is on, as in the
    experiments); the stepping and the drag are float64. On a loaded release the derivation's
    precision matters at fine steps (see plan_hits_float64), so check plans with x64 on.
    `directory` holds the scene variants; progress(msg) is called before each grid. Returns per step
    {"step_s", "hit_board_m" (2,) or NaN, "error_m", "points", "sector", "ring", "t_hit_s",
    "last_pad_contact_s"}."""
    f = jnp.result_type(float)  # float64 under x64, else float32
    params = params.replace(q_release=jnp.asarray(np.asarray(params.q_release), f), v_release=jnp.asarray(np.asarray(params.v_release), f))
    out = []
    for dt in steps:
        if progress is not None:
            progress(f"C MuJoCo float64 at a {dt:g} s step ({int(round(cfg.steps * cfg.dt / dt))} command rows)")
        scene = scene_variant(directory, dt, pad_time_constant, pad_solimp)
        ctrl, qpos0 = command_series(scene, params, cfg.kind, cfg.steps * cfg.dt, cfg.position_limit)
        out.append({"step_s": dt, **_hit_row(*c_mujoco_hit(scene, ctrl, qpos0, board, drag_mod.WeathervaneDrag()))})
    return out


def _hit_row(hit: np.ndarray, t_hit: float, t_contact: float) -> dict:
    """The JSON row of one c_mujoco_hit result: the hit (2,) m or NaN, its error, score and times."""
    points, sector, ring = (int(x) for x in board_mod.score(jnp.asarray(np.nan_to_num(hit, nan=1.0))))
    return {"hit_board_m": hit.tolist(), "error_m": float(np.linalg.norm(hit)), "points": points, "sector": sector,
            "ring": ring, "t_hit_s": t_hit, "last_pad_contact_s": t_contact}  # fmt: skip


# held_hits' replays of this process, by what determines them (_replay_key): the search checks its
# best lanes and the caller then checks the kept plan, the same commands, again.
_REPLAYS: dict[tuple, dict] = {}
_REPLAYS_KEPT = 256  # oldest dropped beyond this (a row is ~1 kB)


def _replay_key(ctrl: np.ndarray, qpos0: np.ndarray, period: float, board: board_mod.BoardPose, drag, n: int,
                variant: dict) -> tuple:  # fmt: skip
    """Everything a held replay's hit depends on: the command series and initial state (hashed bytes),
    the control period s, the board pose, the drag model's type and parameters, the substeps n and the
    scene variant's options (the scene is the bundled one, scene_variant)."""
    params = tuple((f.name, np.asarray(getattr(drag, f.name), np.float64).tobytes()) for f in dataclasses.fields(drag))
    arrays = (ctrl, qpos0, np.asarray(board.centre, np.float64), np.asarray(board.rot, np.float64))
    digest = hashlib.sha256(b"".join(np.ascontiguousarray(a).tobytes() + str(a.shape).encode() for a in arrays))
    return (digest.hexdigest(), float(period), type(drag).__name__, params, int(n), tuple(sorted(variant.items())))


def held_inputs(d: dict, drag=None) -> tuple:
    """(ctrl (N, nu), qpos0 (nq,), control period s, BoardPose, drag model) of a validated plan dict,
    float64: what a held replay of its stored commands reads (drag: the plan's unless given)."""
    ctrl = np.asarray(d["actuator_commands"]["ctrl"], np.float64)
    qpos0 = np.asarray(d["initial_state"]["qpos"], np.float64)
    period = float(d["actuator_commands"].get("period", d["scene"]["timestep"]))
    board = board_mod.BoardPose(centre=np.asarray(d["board"]["centre"], np.float64), rot=np.asarray(d["board"]["rot"], np.float64))
    return ctrl, qpos0, period, board, drag if drag is not None else drag_mod.from_plan(d)


def held_replay(directory: str | pathlib.Path, ctrl: np.ndarray, qpos0: np.ndarray, period: float,
                board: board_mod.BoardPose, drag, n: int, variant: dict) -> tuple:  # fmt: skip
    """One held replay, not memoized: the commands held over n physics steps of period / n on the
    scene variant (written into `directory`). Returns c_mujoco_hit's (hit (2,) m, t_hit s, last
    contact s); replay_row makes held_hits' row of it. No jax runs here (a worker process may run it)."""
    scene = scene_variant(directory, period / int(n), **variant)
    return c_mujoco_hit(scene, ctrl, qpos0, board, drag, hold=int(n))


def replay_row(n: int, period: float, replay: tuple) -> dict:
    """held_hits' row for n substeps of `period` from held_replay's result."""
    return {"substeps": int(n), "step_s": period / int(n), **_hit_row(*replay)}


def missing_replays(d: dict, substeps, drag=None, **variant) -> list[tuple[tuple, tuple]]:
    """The held replays of held_hits(d, substeps, drag=drag, **variant) that this process has not run:
    (memo key, held_replay's arguments after `directory`) each, for a caller that runs them
    elsewhere (mjxdart.reference.replay_pool) and hands replay_row's rows to remember_replay."""
    ctrl, qpos0, period, board, drag = held_inputs(d, drag)
    out = []
    for n in substeps:
        key = _replay_key(ctrl, qpos0, period, board, drag, int(n), variant)
        if key not in _REPLAYS and all(key != k for k, _ in out):
            out.append((key, (ctrl, qpos0, period, board, drag, int(n), dict(variant))))
    return out


def remember_replay(key: tuple, row: dict) -> None:
    """Keeps a held replay's row under its memo key (missing_replays), the oldest dropped past
    _REPLAYS_KEPT."""
    while len(_REPLAYS) >= _REPLAYS_KEPT:
        _REPLAYS.pop(next(iter(_REPLAYS)))
    _REPLAYS[key] = row


def held_hits(d: dict, substeps, directory: str | pathlib.Path, progress=None, drag=None, **variant) -> list[dict]:
    """A saved plan's own command series (a validated plan dict, plan_io.read_plan: its stored
    `actuator_commands.ctrl`, one row per control period, and `initial_state.qpos`) replayed in C
    MuJoCo float64 as a fixed-rate controller executes it: each row held (zero-order hold) over n
    physics steps of control_period / n, for each n of `substeps`. Nothing is re-derived, so this is
    the plan as a robot would run it. drag: the model (default: the plan's, mjxdart.physics.drag.from_plan);
    variant: scene_variant's contact options (pad_time_constant, pad_solimp, friction_scale, cone), a
    sensitivity check of the contact model rather than of the step.
    Returns per n {"substeps", "step_s", "hit_board_m" (2,) or NaN, "error_m", "points", "sector",
    "ring", "t_hit_s", "last_pad_contact_s"}. A replay this process already ran (or was handed,
    remember_replay) on the same inputs (_replay_key) is not run again: its row is returned (a copy)."""
    ctrl, qpos0, period, board, drag = held_inputs(d, drag)
    out = []
    for n in substeps:
        key = _replay_key(ctrl, qpos0, period, board, drag, int(n), variant)
        if progress is not None:
            progress(f"C MuJoCo float64, commands held {period * 1e3:g} ms, physics step {period / int(n) * 1e3:g} ms"
                     + ("" if key not in _REPLAYS else ": replayed earlier in this process"))  # fmt: skip
        if key not in _REPLAYS:
            remember_replay(key, replay_row(n, period, held_replay(directory, ctrl, qpos0, period, board, drag, n, variant)))
        out.append(copy.deepcopy(_REPLAYS[key]))  # callers may edit their rows
    return out


def plan_hits(d: dict, steps, directory: str | pathlib.Path, progress=None) -> list[dict]:
    """`throw_hits` of a saved plan (a validated plan dict, plan_io.read_plan): its ThrowParams, kind,
    grid horizon and position_limit, its board; the scene's pads as they are."""
    params, cfg, board = rollout.throw_from_plan(d)
    return throw_hits(params, cfg.trajectory, board, steps, directory, progress=progress)


def plan_hits_float64(plan_path: str | pathlib.Path, steps, progress=None) -> list[dict]:
    """`plan_hits` of a plan file with the commands derived in float64 too, in a fresh interpreter
    with JAX_ENABLE_X64 (x64 is process-wide in jax; the caller's programs stay float32). The
    derivation's precision matters at the converged step: the default plan lands 166 mm from the
    bull at 1/32 ms with float64 commands, 174 mm with float32 ones. progress(msg) gets the child's
    progress lines. Raises RuntimeError with the child's last error line if it fails."""
    cmd = [sys.executable, "-m", "mjxdart.reference.c_reference", str(plan_path), "--steps", ",".join(repr(float(x)) for x in steps)]
    env = {**os.environ, "JAX_ENABLE_X64": "1"}
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    lines = []
    for line in proc.stderr:
        line = line.rstrip("\n")
        if line.startswith("[c_reference] "):
            if progress is not None:
                progress(line[len("[c_reference] ") :])
        elif line.strip():
            lines.append(line)
    out = proc.stdout.read()
    if proc.wait() != 0:
        raise RuntimeError(f"C MuJoCo reference run failed: {lines[-1] if lines else 'exit ' + str(proc.returncode)}")
    return json.loads(out.strip().splitlines()[-1])  # the last line (MJX may print import notes before)


def main(argv: list[str] | None = None) -> int:
    """`python -m mjxdart.reference.c_reference PLAN --steps 0.001,3.125e-5`: plan_hits as JSON on stdout."""
    from mjxdart.io import plan_io

    ap = argparse.ArgumentParser(description=main.__doc__)
    ap.add_argument("plan")
    ap.add_argument("--steps", required=True, help="comma-separated grid steps, s")
    args = ap.parse_args(argv)
    steps = [float(x) for x in args.steps.split(",")]
    if not all(1e-6 <= x <= 0.01 for x in steps):
        ap.error(f"--steps: {args.steps!r}, allowed 1e-6 .. 0.01 s each")
    from mjxdart.runtime import compile_cache

    compile_cache.enable(compile_cache.cache_dir())  # the command derivation's programs (as the CLI's)
    d = plan_io.read_plan(args.plan)
    with tempfile.TemporaryDirectory() as tmp:
        rows = plan_hits(d, steps, tmp, progress=lambda m: print(f"[c_reference] {m}", file=sys.stderr, flush=True))
    print(json.dumps(rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
