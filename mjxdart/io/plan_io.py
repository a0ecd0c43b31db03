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

from mjxdart.modes import KINDS

# mujoco.mjtIntegrator's values by name, without importing mujoco to validate a plan. A plan records
# the integrator its search stepped with; the check replays with the scene file's own (at a converged
# step every integrator tends to the same hit: docs/converged-physics.md, "The scene's integrator").
INTEGRATOR_NAMES = {0: "euler", 1: "rk4", 2: "implicit", 3: "implicitfast"}

SCHEMA_VERSION = 1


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

    from mjxdart.physics import board as board_mod

    m = scene.mj_model
    names = [m.actuator(i).name for i in range(m.nu)]
    p = plan.params
    drag_fields = {f.name: _tolist(getattr(drag_model, f.name)) for f in dataclasses.fields(drag_model)}
    res = {k: _tolist(v) for k, v in dataclasses.asdict(result).items() if k != "series"}
    score = board_mod.describe(int(result.points), int(result.sector), int(result.ring))
    return {
        "schema_version": SCHEMA_VERSION,
        "scene": {"file": scene.path.name, "timestep": plan.dt,
                  "physics_substeps": int(getattr(plan, "physics_substeps", 1)),
                  "integrator": INTEGRATOR_NAMES[int(m.opt.integrator)]},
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
        from mjxdart.physics import scene as scene_mod

        scene = scene_mod.load_scene()
    if drag_model is None:
        from mjxdart.physics import drag as drag_mod

        drag_model = drag_mod.WeathervaneDrag()
    d = plan_to_dict(plan, result, scene, drag_model)
    atomic_write_text(path, json.dumps(d, indent=1, allow_nan=True))
    return d


def _has_bool(x) -> bool:
    """Whether a nested list holds a JSON true/false where a number belongs (numpy would take it as 1/0)."""
    if isinstance(x, bool):
        return True
    return isinstance(x, list) and any(_has_bool(v) for v in x)


def array_field(d: dict, key: str, shape: tuple, where: str, finite: bool = True) -> np.ndarray:
    """d[key] as a float64 array of `shape` (a None entry: any length >= 1) of JSON numbers, finite
    unless `finite` is False (NaN then stands for "none", as in a missed hit), else PlanError naming
    the field `where.key`. Strings, true/false and rows of different lengths are not numbers."""
    if not isinstance(d, dict):
        raise PlanError(f"{where}: missing or not an object")
    if key not in d:
        raise PlanError(f"{where}.{key}: missing")
    try:
        raw = np.asarray(d[key])
    except (TypeError, ValueError):
        raise PlanError(f"{where}.{key}: not an array of numbers (rows of different lengths?)") from None
    if raw.dtype.kind not in "iuf" or _has_bool(d[key]):
        raise PlanError(f"{where}.{key}: not an array of numbers")
    a = raw.astype(np.float64)
    if a.ndim != len(shape) or any(n is None and m < 1 or n is not None and m != n for n, m in zip(shape, a.shape, strict=True)):
        want = "(" + ", ".join("N" if n is None else str(n) for n in shape) + ")"
        raise PlanError(f"{where}.{key}: shape {a.shape}, expected {want}")
    if finite and not np.all(np.isfinite(a)):
        raise PlanError(f"{where}.{key}: contains NaN or infinity")
    return a


def _number(x) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and bool(np.isfinite(x))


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
        raw = pathlib.Path(path).read_bytes()
    except OSError as e:
        raise PlanError(f"plan file {str(path)!r}: {e.strerror}") from None
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as e:
        raise PlanError(f"plan file {str(path)!r} is not JSON: not UTF-8 text (byte {e.start})") from None
    try:
        d = json.loads(text)
    except json.JSONDecodeError as e:
        raise PlanError(f"plan file {str(path)!r} is not JSON: {e}") from None
    except RecursionError:
        raise PlanError(f"plan file {str(path)!r} is not JSON this reader accepts: nested too deeply") from None
    return validate_plan(d)


def validate_plan(d) -> dict:
    """A plan dict (the JSON object of plan.json) checked field by field; returns it, or raises
    PlanError naming the first offending field and what is allowed. Checks every field that simulate,
    render and the converged check read, and the types and shapes of those the search writes."""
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
    _joint_state(tp, "q_release", "v_release", "trajectory.params")
    for k, (lo, hi) in {
        "t_up": (0.01, 5.0),
        "t_coast": (0.0, 1.0),
        "t_down": (0.01, 5.0),
        "open_lead": (-0.5, 0.5),
    }.items():
        if k not in tp or not _number(tp[k]) or not lo <= tp[k] <= hi:
            raise PlanError(f"trajectory.params.{k}: {tp.get(k)!r}, allowed {lo} .. {hi} s")
    for k, (lo, hi, unit) in {"sep_accel": (1.0, 200.0, "m/s^2"), "sep_distance": (0.0, 0.5, "m")}.items():
        if k in tp and (not _number(tp[k]) or not lo <= tp[k] <= hi):
            raise PlanError(f"trajectory.params.{k}: {tp.get(k)!r}, allowed {lo} .. {hi} {unit}")
    kind = d["trajectory"].get("kind")
    if kind not in KINDS:  # mjxdart.modes: jax-free, so validating a plan needs no jax
        raise PlanError(f"trajectory.kind: {kind!r}, allowed {', '.join(repr(k) for k in KINDS)}")
    if d["trajectory"].get("position_limit") is not None:
        pl = array_field(d["trajectory"], "position_limit", (7,), "trajectory")
        if not np.all((pl > 0) & (pl <= 4.0)):
            raise PlanError(f"trajectory.position_limit: {pl.tolist()!r}, allowed null or 7 numbers in (0, 4] rad")
    for where, sec, keys in (("trajectory", d["trajectory"], ("sim_batch", "grid_steps", "position_limit", "steps")),
                             ("scene", d["scene"], ("physics_substeps", "file", "timestep")),
                             ("actuator_commands", d["actuator_commands"], ("period", "actuators", "ctrl"))):  # fmt: skip
        for k in keys:  # written by every plan; a dropped one would re-simulate another program, not this plan
            if k not in sec:
                raise PlanError(f"{where}.{k}: missing")
    sb = d["trajectory"]["sim_batch"]
    if not isinstance(sb, int) or isinstance(sb, bool) or not 1 <= sb <= 65536:
        raise PlanError(f"trajectory.sim_batch: {sb!r}, allowed integer 1 .. 65536")
    steps = d["trajectory"].get("steps")
    if not isinstance(steps, int) or isinstance(steps, bool) or not 1 <= steps <= 100000:
        raise PlanError(f"trajectory.steps: {steps!r}, allowed integer 1 .. 100000")
    grid = d["trajectory"].get("grid_steps")
    if grid is not None and (not isinstance(grid, int) or isinstance(grid, bool) or not steps <= grid <= 100000):
        raise PlanError(f"trajectory.grid_steps: {grid!r}, allowed null or an integer trajectory.steps ({steps}) .. 100000")
    ts = d["scene"].get("timestep")
    if not isinstance(ts, (int, float)) or isinstance(ts, bool) or not 1e-5 <= ts <= 0.01:
        raise PlanError(f"scene.timestep: {ts!r}, allowed 1e-5 .. 0.01 s")
    ns = d["scene"]["physics_substeps"]
    if not isinstance(ns, int) or isinstance(ns, bool) or not 1 <= ns <= 256:
        raise PlanError(f"scene.physics_substeps: {ns!r}, allowed an integer 1 .. 256")
    period = d["actuator_commands"]["period"]
    if not isinstance(period, (int, float)) or isinstance(period, bool) or not np.isclose(period, ts, rtol=1e-9, atol=0.0):
        raise PlanError(f"actuator_commands.period: {period!r}, allowed the scene's timestep {ts!r} s (one command row per step)")
    _check_scene_file(d["scene"].get("file"))
    integ = d["scene"].get("integrator")  # the search's (informational; plans before 2026-12-25 have none)
    if integ is not None and integ not in INTEGRATOR_NAMES.values():
        raise PlanError(f"scene.integrator: {integ!r}, allowed null or one of {', '.join(INTEGRATOR_NAMES.values())}")
    names = d["actuator_commands"].get("actuators")
    if not isinstance(names, list) or not names or not all(isinstance(n, str) for n in names) or len(set(names)) != len(names):
        raise PlanError("actuator_commands.actuators: allowed a list of distinct actuator names of the scene")
    array_field(d["actuator_commands"], "ctrl", (steps, len(names)), "actuator_commands")
    if not isinstance(d.get("initial_state"), dict):
        raise PlanError("initial_state: missing or not an object")
    array_field(d["initial_state"], "qpos", (None,), "initial_state")
    if "qvel" in d["initial_state"]:
        array_field(d["initial_state"], "qvel", (None,), "initial_state")
    _joint_state(d["release_state"], "q", "v", "release_state")
    from mjxdart.physics import drag as drag_mod  # jax: only here, where a plan is about to be simulated

    if not isinstance(d.get("drag"), dict) or not isinstance(d["drag"].get("parameters", {}), dict):
        raise PlanError("drag: missing or not an object {model, parameters}")
    try:
        drag_mod.from_plan(d)
    except (TypeError, ValueError) as e:
        raise PlanError(str(e)) from None
    preset = d.get("limits_preset")
    if preset is not None:
        from mjxdart.planning.limits import PRESETS

        if preset not in PRESETS:
            raise PlanError(f"limits_preset: {preset!r}, allowed {', '.join(sorted(PRESETS))}")
    _check_records(d)
    return d


JOINT_ANGLE_MAX = 2 * np.pi  # rad: |q| of any iiwa joint in a plan (its joint ranges are within +-3.05 rad)
JOINT_SPEED_MAX = 50.0  # rad/s: |v| of any joint in a plan (the iiwa 14's fastest joint: 3.14 rad/s rated)


def _joint_state(sec: dict, q_key: str, v_key: str, where: str) -> None:
    q = array_field(sec, q_key, (7,), where)
    v = array_field(sec, v_key, (7,), where)
    if np.any(np.abs(q) > JOINT_ANGLE_MAX):
        raise PlanError(f"{where}.{q_key}: {q.tolist()!r}, allowed 7 angles within +-{JOINT_ANGLE_MAX:.4g} rad")
    if np.any(np.abs(v) > JOINT_SPEED_MAX):
        raise PlanError(f"{where}.{v_key}: {v.tolist()!r}, allowed 7 speeds within +-{JOINT_SPEED_MAX:g} rad/s")


SIMULATED_FLAGS = ("crossed", "missed_board", "contact_after_release", "not_released", "diverged", "torque_saturated",
                   "saturated_before_release", "valid", "unconverged")  # fmt: skip


def _check_records(d: dict) -> None:
    """The sections the search writes as a record (release_problem, limit_report, predicted,
    simulated): their types and shapes, and the recorded error consistent with the recorded hit."""
    for section in ("release_problem", "limit_report", "predicted", "simulated"):
        if section in d and not isinstance(d[section], dict):
            raise PlanError(f"{section}: not an object")
    rp = d.get("release_problem") or {}
    for k, v in rp.items():  # numbers, arrays of them, or null (a row the problem does not have)
        if isinstance(v, list):
            array_field(rp, k, (None,) * np.asarray(v, dtype=object).ndim, "release_problem")
        elif v is not None and not _number(v):
            raise PlanError(f"release_problem.{k}: {v!r}, allowed a finite number, a list of them or null")
    lr = d.get("limit_report") or {}
    for k, v in lr.items():
        if k == "violated":
            if not isinstance(v, list) or not all(isinstance(x, str) for x in v):
                raise PlanError("limit_report.violated: allowed a list of limit names")
        elif not _number(v) or v < 0:
            raise PlanError(f"limit_report.{k}: {v!r}, allowed a number >= 0 (the peak's share of its limit)")
    pr = d.get("predicted") or {}
    for k in ("hit_board", "aim"):
        if pr.get(k) is not None:
            array_field(pr, k, (2,), "predicted")
    if "time" in pr and pr["time"] is not None and not _number(pr["time"]):
        raise PlanError(f"predicted.time: {pr['time']!r}, allowed a finite number, s")
    sim = d.get("simulated") or {}
    for k in SIMULATED_FLAGS:
        if k in sim and not isinstance(sim[k], bool):
            raise PlanError(f"simulated.{k}: {sim[k]!r}, allowed true or false")
    for k in ("points", "sector", "ring", "scene_steps"):
        if k in sim and (not isinstance(sim[k], int) or isinstance(sim[k], bool) or sim[k] < 0):
            raise PlanError(f"simulated.{k}: {sim[k]!r}, allowed an integer >= 0")
    if "score" in sim and not isinstance(sim["score"], str):
        raise PlanError(f"simulated.score: {sim['score']!r}, allowed text")
    if sim.get("hit_board") is not None:
        hit = array_field(sim, "hit_board", (2,), "simulated", finite=False)  # NaN: the board plane never crossed
        err = sim.get("error")
        if err is not None:
            if not isinstance(err, (int, float)) or isinstance(err, bool) or np.isnan(err):
                raise PlanError(f"simulated.error: {err!r}, allowed a number, m (|simulated.hit_board|)")
            want = float(np.linalg.norm(hit))
            if np.isfinite(want) and not np.isclose(err, want, rtol=1e-5, atol=1e-9):
                raise PlanError(f"simulated.error: {err!r}, allowed {want!r} (|simulated.hit_board|, m): the record was edited")


def _check_scene_file(name) -> None:
    """scene.file must name a scene bundled with mjxdart: a plan never points the reader at a path."""
    from mjxdart.physics.scene import SCENE_DIR  # mujoco: only here, where a plan is about to be simulated

    bundled = sorted(p.name for p in SCENE_DIR.glob("*.xml"))
    if not isinstance(name, str) or name not in bundled:
        raise PlanError(f"scene.file: {name!r}, allowed a scene bundled with mjxdart ({', '.join(bundled)}); "
                        "a plan names no paths")  # fmt: skip


def check_scene(d: dict, scene) -> None:
    """A validated plan dict against the scene it will run in (mjxdart.physics.scene.Scene): its actuator
    names, in order, and its initial state's sizes; else PlanError naming the field."""
    m = scene.mj_model
    names = [m.actuator(i).name for i in range(m.nu)]
    if d["actuator_commands"]["actuators"] != names:
        raise PlanError(f"actuator_commands.actuators: {d['actuator_commands']['actuators']!r}, allowed the scene's "
                        f"{names!r} in this order")  # fmt: skip
    if len(d["initial_state"]["qpos"]) != m.nq:
        raise PlanError(f"initial_state.qpos: {len(d['initial_state']['qpos'])} numbers, allowed {m.nq} (the scene's nq)")
    if "qvel" in d["initial_state"] and len(d["initial_state"]["qvel"]) != m.nv:
        raise PlanError(f"initial_state.qvel: {len(d['initial_state']['qvel'])} numbers, allowed {m.nv} (the scene's nv)")
