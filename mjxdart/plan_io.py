"""plan.json: the contract between `mjxdart throw` and `simulate`/`render` (and plain C MuJoCo users).

Schema version 1 (SI units, radians; arrays as nested lists):
  schema_version, scene {file, timestep}, board {centre, rot}, limits_preset, release_problem {...},
  initial_state {qpos, qvel}, release_state {q, v, time}, trajectory {kind, steps, params {...}},
  actuator_commands {actuators (names), ctrl (N x nu)}  <- replay these in C MuJoCo, one row per step,
  drag {model, parameters}, predicted {hit_board, time}, simulated {hit_board, error, points, sector,
  ring, score, flags {...}}, limit_report {...}, created_by.
Files are written atomically (temporary file + rename): an interrupted write never leaves half a plan.
"""

from __future__ import annotations

import json
import os
import pathlib
import tempfile

import numpy as np

SCHEMA_VERSION = 1
# = mjxdart.trajectory.KINDS, repeated here so that validating a plan needs no jax (tests check it).
TRAJECTORY_KINDS = ("ballistic", "smooth", "trapezoid", "unloaded", "paper_linear", "task_linear")


class PlanError(ValueError):
    """A plan file that cannot be used; the message names the field."""


def atomic_write_text(path: str | os.PathLike, text: str) -> None:
    """Writes `text` to `path` via a temporary file in the same folder and os.replace. The file gets the
    permissions a plain open() would give it (0666 less the umask), not mkstemp's owner-only 0600."""
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    try:
        umask = os.umask(0)
        os.umask(umask)
        os.fchmod(fd, 0o666 & ~umask)
        with os.fdopen(fd, "w") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def _tolist(x):
    if isinstance(x, dict):
        return {k: _tolist(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_tolist(v) for v in x]
    if hasattr(x, "tolist"):
        return np.asarray(x).tolist()
    return x


def plan_to_dict(plan, result, scene, drag_model) -> dict:
    """The JSON-ready dict of a ThrowPlan and its ThrowResult."""
    import dataclasses

    from mjxdart import board as board_mod

    m = scene.mj_model
    names = [m.actuator(i).name for i in range(m.nu)]
    p = plan.params
    drag_fields = {f.name: _tolist(getattr(drag_model, f.name)) for f in dataclasses.fields(drag_model)}
    res = {k: _tolist(v) for k, v in dataclasses.asdict(result).items() if k != "series"}
    score = board_mod.describe(int(result.points), int(result.sector), int(result.ring))
    return {
        "schema_version": SCHEMA_VERSION,
        "scene": {"file": scene.path.name, "timestep": plan.dt,
                  "physics_substeps": int(getattr(plan, "physics_substeps", 1))},
        "board": {"centre": _tolist(plan.board.centre), "rot": _tolist(plan.board.rot)},
        "limits_preset": plan.limits_name,
        "release_problem": {f.name: _tolist(getattr(plan.problem, f.name)) for f in dataclasses.fields(plan.problem)},
        "initial_state": {"qpos": _tolist(plan.qpos0), "qvel": [0.0] * int(m.nv)},
        "release_state": {"q": _tolist(p.q_release), "v": _tolist(p.v_release), "status": plan.release.status},
        "trajectory": {
            "kind": plan.kind,
            "sim_batch": int(getattr(plan, "sim_batch", 1)),
            "position_limit": None if plan.position_limit is None else list(plan.position_limit),
            "steps": plan.steps,
            "grid_steps": getattr(plan, "grid_steps", None),
            "params": {f.name: _tolist(getattr(p, f.name)) for f in dataclasses.fields(p)},
        },
        "actuator_commands": {"actuators": names, "period": plan.dt, "ctrl": _tolist(plan.ctrl)},
        "drag": {"model": type(drag_model).__name__, "parameters": drag_fields},
        "predicted": {
            "hit_board": _tolist(
                plan.release.drag_hit_board if plan.release.drag_hit_board is not None else plan.release.hit_board
            ),
            "time": plan.release.time,
            "aim": _tolist(plan.aim),
        },
        "simulated": {**res, "score": score, "physics_step": plan.dt / int(getattr(plan, "physics_substeps", 1))},
        "limit_report": plan.limit_report.as_dict(),
        "created_by": "mjxdart",
    }


def write_plan(path, plan, result, scene=None, drag_model=None) -> dict:
    """Serialises a search.ThrowPlan and its rollout.ThrowResult and writes plan.json atomically;
    returns the dict (the form read_plan returns). scene: the one the plan was searched in (default
    scene.load_scene()); drag_model: the search's (default drag.WeathervaneDrag(), solve_throw's)."""
    if scene is None:
        from mjxdart import scene as scene_mod

        scene = scene_mod.load_scene()
    if drag_model is None:
        from mjxdart import drag as drag_mod

        drag_model = drag_mod.WeathervaneDrag()
    d = plan_to_dict(plan, result, scene, drag_model)
    atomic_write_text(path, json.dumps(d, indent=1, allow_nan=True))
    return d


def array_field(d: dict, key: str, shape: tuple, where: str) -> np.ndarray:
    """d[key] as a finite float64 array of `shape` (a None entry: any length >= 1), else PlanError
    naming the field `where.key`."""
    if not isinstance(d, dict):
        raise PlanError(f"{where}: missing or not an object")
    if key not in d:
        raise PlanError(f"{where}.{key}: missing")
    try:
        a = np.asarray(d[key], dtype=np.float64)
    except (TypeError, ValueError) as e:
        raise PlanError(f"{where}.{key}: not numeric ({e})") from None
    if a.ndim != len(shape) or any(n is None and m < 1 or n is not None and m != n for n, m in zip(shape, a.shape, strict=True)):
        want = "(" + ", ".join("N" if n is None else str(n) for n in shape) + ")"
        raise PlanError(f"{where}.{key}: shape {a.shape}, expected {want}")
    if not np.all(np.isfinite(a)):
        raise PlanError(f"{where}.{key}: contains NaN or infinity")
    return a


def board_centre_problem(x: float, y: float, z: float) -> str | None:
    """Why (x, y, z) m is no board centre the arm could face (None if it is one): in front of the base
    (x >= 0.5 m), at most 10 m away, 0-3 m high. Shared by `mjxdart --board` and the plan loader."""
    dist = float(np.hypot(x, y))
    if x < 0.5:
        return f"x = {x} m puts the board behind or inside the robot; allowed x >= 0.5 m"
    if dist > 10.0:
        return f"{dist:.2f} m away; allowed at most 10 m (no arm throw reaches farther)"
    if not 0.0 <= z <= 3.0:
        return f"height z = {z} m; allowed 0 .. 3 m"
    return None


def read_plan(path) -> dict:
    """Loads and validates plan.json; raises PlanError naming the offending field."""
    try:
        text = pathlib.Path(path).read_text()
    except OSError as e:
        raise PlanError(f"plan file {str(path)!r}: {e.strerror}") from None
    try:
        d = json.loads(text)
    except json.JSONDecodeError as e:
        raise PlanError(f"plan file {str(path)!r} is not JSON: {e}") from None
    if not isinstance(d, dict):
        raise PlanError("plan: top level must be an object")
    if d.get("schema_version") != SCHEMA_VERSION:
        raise PlanError(f"schema_version: {d.get('schema_version')!r}, this mjxdart reads {SCHEMA_VERSION}")
    for section in ("board", "trajectory", "release_state", "actuator_commands", "scene"):
        if not isinstance(d.get(section), dict):
            raise PlanError(f"{section}: missing or not an object")
    c = array_field(d["board"], "centre", (3,), "board")
    R = array_field(d["board"], "rot", (3, 3), "board")
    if not np.allclose(R.T @ R, np.eye(3), atol=1e-6) or np.linalg.det(R) < 0:
        raise PlanError("board.rot: not a rotation matrix")
    # the CLI's --board rules, and the face must look back toward the robot base
    problem = board_centre_problem(*c)
    if problem:
        raise PlanError(f"board.centre: {problem}")
    if float(R[:, 2] @ (np.array([0.0, 0.0, c[2]]) - c)) <= 0.0:
        raise PlanError("board.rot: the board's face (rot column z) looks away from the robot; it must face the base")
    tp = d["trajectory"].get("params")
    if not isinstance(tp, dict):
        raise PlanError("trajectory.params: missing or not an object")
    array_field(tp, "q_release", (7,), "trajectory.params")
    array_field(tp, "v_release", (7,), "trajectory.params")
    for k, (lo, hi) in {
        "t_up": (0.01, 5.0),
        "t_coast": (0.0, 1.0),
        "t_down": (0.01, 5.0),
        "open_lead": (-0.5, 0.5),
    }.items():
        if k not in tp or not isinstance(tp[k], (int, float)) or not np.isfinite(tp[k]) or not lo <= tp[k] <= hi:
            raise PlanError(f"trajectory.params.{k}: {tp.get(k)!r}, allowed {lo} .. {hi} s")
    for k, (lo, hi, unit) in {"sep_accel": (1.0, 200.0, "m/s^2"), "sep_distance": (0.0, 0.5, "m")}.items():
        if k in tp and (not isinstance(tp[k], (int, float)) or not np.isfinite(tp[k]) or not lo <= tp[k] <= hi):
            raise PlanError(f"trajectory.params.{k}: {tp.get(k)!r}, allowed {lo} .. {hi} {unit}")
    kind = d["trajectory"].get("kind")
    if kind not in TRAJECTORY_KINDS:
        raise PlanError(f"trajectory.kind: {kind!r}, allowed {', '.join(repr(k) for k in TRAJECTORY_KINDS)}")
    if d["trajectory"].get("position_limit") is not None:
        pl = array_field(d["trajectory"], "position_limit", (7,), "trajectory")
        if not np.all((pl > 0) & (pl <= 4.0)):
            raise PlanError(f"trajectory.position_limit: {pl.tolist()!r}, allowed null or 7 numbers in (0, 4] rad")
    sb = d["trajectory"].get("sim_batch", 1)
    if not isinstance(sb, int) or isinstance(sb, bool) or not 1 <= sb <= 65536:
        raise PlanError(f"trajectory.sim_batch: {sb!r}, allowed integer 1 .. 65536")
    steps = d["trajectory"].get("steps")
    if not isinstance(steps, int) or not 1 <= steps <= 100000:
        raise PlanError(f"trajectory.steps: {steps!r}, allowed integer 1 .. 100000")
    grid = d["trajectory"].get("grid_steps")
    if grid is not None and (not isinstance(grid, int) or isinstance(grid, bool) or not steps <= grid <= 100000):
        raise PlanError(f"trajectory.grid_steps: {grid!r}, allowed null or an integer trajectory.steps ({steps}) .. 100000")
    ts = d["scene"].get("timestep")
    if not isinstance(ts, (int, float)) or isinstance(ts, bool) or not 1e-5 <= ts <= 0.01:
        raise PlanError(f"scene.timestep: {ts!r}, allowed 1e-5 .. 0.01 s")
    ns = d["scene"].get("physics_substeps", 1)
    if not isinstance(ns, int) or isinstance(ns, bool) or not 1 <= ns <= 256:
        raise PlanError(f"scene.physics_substeps: {ns!r}, allowed an integer 1 .. 256")
    period = d["actuator_commands"].get("period", ts)
    if not isinstance(period, (int, float)) or isinstance(period, bool) or not np.isclose(period, ts, rtol=1e-9, atol=0.0):
        raise PlanError(f"actuator_commands.period: {period!r}, allowed the scene's timestep {ts!r} s (one command row per step)")
    return d
