"""Bad input gets one clear line and exit code 2, nothing is written; plan files round-trip."""

import json
import os
import pathlib

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import event, given, settings
from hypothesis import strategies as st

from mjxdart import cli
from mjxdart.io import plan_io

BAD_THROW_ARGS = [
    (["--reference-step", "0.002"], "--reference-step"),
    (["--reference-step", "nan"], "--reference-step"),
    (["--board", "0.1", "0", "1.5"], "--board"),  # behind / inside the robot
    (["--board", "-2", "0", "1.5"], "--board"),
    (["--board", "20", "0", "1.5"], "--board"),  # beyond any throw
    (["--board", "2", "0", "-1"], "--board"),  # underground
    (["--board", "2", "0", "9"], "--board"),
    (["--board", "nan", "0", "1.5"], "--board"),
    (["--board", "inf", "0", "1.5"], "--board"),
    (["--board", "two", "0", "1.5"], "--board"),
    (["--preset", "iiwa15"], "--preset"),
    (["--preset", ""], "--preset"),
    (["--starts", "0"], "--starts"),
    (["--starts", "-5"], "--starts"),
    (["--starts", "many"], "--starts"),
    (["--starts", "99999999"], "--starts"),
    (["--speed-limit", "0"], "--speed-limit"),
    (["--speed-limit", "nan"], "--speed-limit"),
    (["--speed-limit", "100"], "--speed-limit"),
    (["--refine", "-1"], "--refine"),
    (["--stall", "-1"], "--stall"),
    (["--stall", "1000"], "--stall"),
    (["--seed", "-1"], "--seed"),
    (["--kind", "rrt"], "--kind"),
    (["--method", "newton"], "--method"),
    (["--robust-timing", "0.5"], "--robust-timing"),
    (["--robust-timing", "-1e-3"], "--robust-timing"),
    (["--robust-velocity", "nan"], "--robust-velocity"),
    (["--robust-generations", "0"], "--robust-generations"),
    (["--robust-samples", "1000"], "--robust-samples"),
    (["--candidates", "0"], "--candidates"),
    (["--candidates", "1e9"], "--candidates"),
]


def test_cli_defaults_match_the_library():
    """The throw parser's defaults are SearchOptions' defaults."""
    from mjxdart.optim import search

    args = cli.build_parser().parse_args(["throw"])
    o = search.SearchOptions()
    assert (args.refine, args.stall, args.candidates, args.starts, args.method, args.kind, args.physics_substeps) == (
        o.refine_iterations, o.stall_iterations, o.candidates, o.n_starts, o.method, o.kind, o.physics_substeps)  # fmt: skip


@pytest.mark.parametrize(("args", "field"), BAD_THROW_ARGS)
def test_throw_rejects_bad_input(tmp_path, capsys, args, field):
    out = tmp_path / "out"
    with pytest.raises(SystemExit) as e:
        code = cli.main(["throw", "--out", str(out), *args])
        raise SystemExit(code)
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert field in err and "Traceback" not in err
    assert len(err.strip().splitlines()) <= 2
    assert not out.exists()


BAD_REPLAY_ARGS = [
    (["simulate", "PLAN", "--noise-timing", "-0.001"], "--noise-timing"),
    (["simulate", "PLAN", "--noise-timing", "nan"], "--noise-timing"),
    (["simulate", "PLAN", "--noise-velocity", "2"], "--noise-velocity"),
    (["simulate", "PLAN", "--seed", "x"], "--seed"),
    (["simulate", "PLAN", "--samples", "0"], "--samples"),
    (["simulate", "PLAN", "--samples", "2e6"], "--samples"),
    (["simulate", "PLAN", "--reference-step", "0.002"], "--reference-step"),
    (["simulate", "PLAN", "--reference-step", "0"], "--reference-step"),
    (["render", "PLAN", "--fps", "0"], "--fps"),
    (["render", "PLAN", "--width", "5"], "--width"),
    (["render", "PLAN", "--height", "99999"], "--height"),
    (["render", "PLAN", "--max-time", "inf"], "--max-time"),
    (["render", "PLAN", "--out", "DIR"], "--out"),  # -o is a path (the helper's) where --out wants a file name
]


@pytest.mark.parametrize(("args", "field"), BAD_REPLAY_ARGS)
def test_simulate_and_render_reject_bad_options(tmp_path, capsys, args, field):
    """Bad replay options: exit 2, one line naming the option, nothing written (checked before the plan
    is even read: the plan path does not exist)."""
    args = [str(tmp_path / "plan.json") if a == "PLAN" else str(tmp_path / "d") if a == "DIR" else a for a in args]
    with pytest.raises(SystemExit) as e:
        raise SystemExit(cli.main([*args, "-o", str(tmp_path / "v.mp4")] if args[0] == "render" else args))
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert field in err and "Traceback" not in err and len(err.strip().splitlines()) <= 2
    assert list(tmp_path.iterdir()) == []


def test_out_that_is_a_file_is_rejected(tmp_path, capsys):
    f = tmp_path / "file"
    f.write_text("x")
    assert cli.main(["throw", "--out", str(f)]) == 2
    assert "--out" in capsys.readouterr().err


ACTUATORS = [f"act_joint_{i}" for i in range(1, 8)] + ["act_left_finger", "act_right_finger"]


def _valid_plan() -> dict:
    """A plan that read_plan accepts: every required field, the bundled scene's actuators and sizes."""
    return {
        "schema_version": 1,
        "scene": {"file": "iiwa14_wsg50_dart.xml", "timestep": 0.001, "physics_substeps": 1},
        "board": {"centre": [2.0, -0.3, 1.5], "rot": np.column_stack([[0, -1, 0], [0, 0, 1], [-1, 0, 0]]).tolist()},
        "trajectory": {
            "kind": "smooth",
            "steps": 5,
            "grid_steps": None,
            "sim_batch": 1,
            "position_limit": None,
            "params": {"q_release": [0.0] * 7, "v_release": [0.0] * 7, "t_up": 0.3, "t_coast": 0.08,
                       "t_down": 0.3, "open_lead": 0.073},
        },
        "release_state": {"q": [0.0] * 7, "v": [0.0] * 7},
        "initial_state": {"qpos": [0.0] * 16, "qvel": [0.0] * 15},
        "actuator_commands": {"actuators": list(ACTUATORS), "period": 0.001, "ctrl": [[0.0] * 9] * 5},
        "drag": {"model": "WeathervaneDrag", "parameters": {}},
        "simulated": {"hit_board": [0.003, -0.004], "error": 0.005},
    }  # fmt: skip


def test_the_valid_plan_is_valid():
    plan_io.validate_plan(_valid_plan())


BAD_PLANS = [
    (lambda d: d.update(schema_version=2), "schema_version"),
    (lambda d: d.pop("board"), "board"),
    (lambda d: d["board"].update(centre=[1, 2]), "board.centre"),
    (lambda d: d["board"].update(centre=[1, "x", 2]), "board.centre"),
    (lambda d: d["board"].update(centre=[float("nan"), 0, 1]), "board.centre"),
    (lambda d: d["board"].update(rot=np.eye(3).tolist() and (2 * np.eye(3)).tolist()), "board.rot"),
    (lambda d: d["board"].update(rot=np.diag([1, 1, -1]).tolist()), "board.rot"),
    (lambda d: d["trajectory"]["params"].update(q_release=[0.0] * 6), "q_release"),
    (lambda d: d["trajectory"]["params"].update(v_release=[1e400] * 7), "v_release"),
    (lambda d: d["trajectory"]["params"].update(t_up=0.0), "t_up"),
    (lambda d: d["trajectory"]["params"].update(t_up="fast"), "t_up"),
    (lambda d: d["trajectory"]["params"].update(t_down=99.0), "t_down"),
    (lambda d: d["trajectory"]["params"].update(t_coast=-1.0), "t_coast"),
    (lambda d: d["trajectory"]["params"].update(open_lead=3.0), "open_lead"),
    (lambda d: d["trajectory"]["params"].pop("open_lead"), "open_lead"),
    (lambda d: d["trajectory"].update(kind="rrt"), "trajectory.kind"),
    (lambda d: d["trajectory"].update(steps=0), "trajectory.steps"),
    (lambda d: d["trajectory"].update(steps=1.5), "trajectory.steps"),
    (lambda d: d["trajectory"].update(grid_steps=3), "trajectory.grid_steps"),  # shorter than steps
    (lambda d: d["scene"].update(timestep=1.0), "scene.timestep"),
    (lambda d: d["trajectory"].pop("params"), "trajectory.params"),
    (lambda d: d.update(scene=[]), "scene"),
    (lambda d: d["board"].update(centre=[0.1, 0.0, 1.5]), "board.centre"),  # inside the robot
    (lambda d: d["board"].update(centre=[-2.0, 0.0, 1.5]), "board.centre"),  # behind it
    (lambda d: d["board"].update(centre=[30.0, 0.0, 1.5]), "board.centre"),  # beyond any throw
    (lambda d: d["board"].update(centre=[2.0, 0.0, -0.5]), "board.centre"),  # underground
    (lambda d: d["board"].update(rot=np.column_stack([[0, 1, 0], [0, 0, 1], [1, 0, 0]]).tolist()), "board.rot"),  # away
    (lambda d: d["trajectory"]["params"].update(t_up=True), "t_up"),  # JSON true is not a number
    (lambda d: d["trajectory"]["params"].update(q_release=[40.0] * 7), "q_release"),
    (lambda d: d["trajectory"].pop("sim_batch"), "trajectory.sim_batch"),  # a dropped field is not its default
    (lambda d: d["scene"].pop("physics_substeps"), "scene.physics_substeps"),
    (lambda d: d["actuator_commands"].pop("period"), "actuator_commands.period"),
    (lambda d: d["scene"].update(file="../../elsewhere/scene.xml"), "scene.file"),  # a plan names no paths
    (lambda d: d["scene"].update(file="other.xml"), "scene.file"),
    (lambda d: d["scene"].update(integrator="verlet"), "scene.integrator"),
    (lambda d: d["actuator_commands"].update(ctrl=[[0.0] * 9] * 3), "actuator_commands.ctrl"),  # cut to 3 rows
    (lambda d: d["actuator_commands"]["ctrl"].__setitem__(2, [0.0] * 8), "actuator_commands.ctrl"),  # ragged
    (lambda d: d["actuator_commands"].update(ctrl=[[float("nan")] * 9] * 5), "actuator_commands.ctrl"),
    (lambda d: d["actuator_commands"].update(actuators=ACTUATORS[:8] + [7]), "actuator_commands.actuators"),
    (lambda d: d["initial_state"].update(qpos=["x"] * 16), "initial_state.qpos"),
    (lambda d: d.pop("initial_state"), "initial_state"),
    (lambda d: d["release_state"].update(v=[1e3] * 7), "release_state.v"),
    (lambda d: d["drag"].update(model="Stokes"), "drag.model"),
    (lambda d: d["drag"].update(parameters={"air_density": -1.2}), "drag.parameters.air_density"),
    (lambda d: d["drag"].update(parameters={"air_density": "thick"}), "drag.parameters.air_density"),
    (lambda d: d["drag"].update(parameters={"viscosity": 1.0}), "drag.parameters"),
    (lambda d: d.update(limits_preset="fast"), "limits_preset"),
    (lambda d: d["simulated"].update(error=0.001), "simulated.error"),  # not |hit_board|: an edited record
    (lambda d: d["simulated"].update(hit_board=[0.0, "x"]), "simulated.hit_board"),
    (lambda d: d["simulated"].update(valid="yes"), "simulated.valid"),
    (lambda d: d.update(limit_report={"torque": -1.0}), "limit_report.torque"),
    (lambda d: d.update(release_problem={"omega_max": "fast"}), "release_problem.omega_max"),
]


@pytest.mark.parametrize(("mutate", "field"), BAD_PLANS)
def test_plan_loader_names_the_field(tmp_path, mutate, field):
    d = _valid_plan()
    mutate(d)
    p = tmp_path / "plan.json"
    p.write_text(json.dumps(d))
    with pytest.raises(plan_io.PlanError, match=field.replace(".", r"\.")):
        plan_io.read_plan(p)


def test_plan_loader_rejects_files_that_are_not_utf8_json(tmp_path):
    p = tmp_path / "plan.json"
    p.write_bytes(json.dumps(_valid_plan()).replace('"smooth"', '"sm\u00f6oth"').encode("utf-16"))
    with pytest.raises(plan_io.PlanError, match="not UTF-8"):
        plan_io.read_plan(p)
    p.write_text("[" * 200_000 + "]" * 200_000)  # deeper than Python's json recursion
    with pytest.raises(plan_io.PlanError, match="nested too deeply"):
        plan_io.read_plan(p)


def test_plan_loader_rejects_non_json_and_missing_files(tmp_path):
    p = tmp_path / "plan.json"
    p.write_text("{not json")
    with pytest.raises(plan_io.PlanError, match="not JSON"):
        plan_io.read_plan(p)
    with pytest.raises(plan_io.PlanError, match="No such file"):
        plan_io.read_plan(tmp_path / "absent.json")
    p.write_text("[1, 2]")
    with pytest.raises(plan_io.PlanError, match="top level"):
        plan_io.read_plan(p)


_json = st.recursive(
    st.none() | st.booleans() | st.floats(allow_nan=True) | st.integers() | st.text(max_size=5),
    lambda c: st.lists(c, max_size=4) | st.dictionaries(st.text(max_size=8), c, max_size=4),
    max_leaves=20,
)


@settings(max_examples=150, deadline=None)
@given(section=st.sampled_from(["board", "trajectory", "scene", "release_state", "schema_version"]), value=_json)
def test_plan_loader_never_crashes_on_garbage(tmp_path_factory, section, value):
    d = _valid_plan()
    d[section] = value
    p = tmp_path_factory.mktemp("p") / "plan.json"
    p.write_text(json.dumps(d))
    try:
        plan_io.read_plan(p)
    except plan_io.PlanError:
        pass


def test_simulate_rejects_bad_plan_with_one_line(tmp_path, capsys):
    p = tmp_path / "plan.json"
    d = _valid_plan()
    d["trajectory"]["kind"] = "rrt"
    p.write_text(json.dumps(d))
    assert cli.main(["simulate", str(p)]) == 2
    err = capsys.readouterr().err
    assert "trajectory.kind" in err and "Traceback" not in err


def test_atomic_write_keeps_the_old_file_on_failure(tmp_path, monkeypatch):
    p = tmp_path / "plan.json"
    plan_io.atomic_write_text(p, "old")

    def boom(*a, **k):
        raise KeyboardInterrupt

    monkeypatch.setattr(os, "replace", boom)
    with pytest.raises(KeyboardInterrupt):
        plan_io.atomic_write_text(p, "new")
    assert p.read_text() == "old"
    assert [f.name for f in tmp_path.iterdir()] == ["plan.json"]  # no temporary left behind


def test_atomic_write_gives_the_permissions_of_a_plain_write(tmp_path):
    """plan.json is shared and replayed by others: not mkstemp's owner-only 0600."""
    old = os.umask(0o022)
    try:
        plan_io.atomic_write_text(tmp_path / "plan.json", "x")
        (tmp_path / "plain.json").write_text("x")
    finally:
        os.umask(old)
    mode = lambda name: (tmp_path / name).stat().st_mode & 0o777  # noqa: E731
    assert mode("plan.json") == mode("plain.json") == 0o644


@pytest.fixture(scope="module")
def reference_plan(scene, tmp_path_factory):
    """(plan.json path, the shared program that recorded it, its horizon): the reference throw (no NLP)
    written as the search writes a plan."""
    from mjxdart.optim import search
    from mjxdart.physics import drag as drag_mod
    from mjxdart.physics import kinematics, rollout
    from mjxdart.planning import release, trajectory
    from mjxdart.planning.limits import get_limits

    chain = kinematics.chain_from_scene(scene)
    params, board = rollout.reference_throw(scene, chain)
    # as the search records it: the horizon `steps` simulated on a 1 s grid (a dynamic trip count)
    steps = search.rollout_config(trajectory.release_clear_time(params, "ballistic"), "ballistic", scene.timestep).trajectory.steps
    cfg = search.grid_config(search.rollout_config(trajectory.release_clear_time(params, "ballistic"), "ballistic", scene.timestep))
    assert cfg.trajectory.steps > steps
    drag = drag_mod.WeathervaneDrag()
    # recorded as the search records it: its shared program at a batch width (3, the width of
    # test_rollout's dynamic-horizon batch on this grid, so the suite compiles this program once)
    width = 3
    program = rollout.shared_throw_program(scene, chain, cfg, dynamic_horizon=True)
    wide = lambda tree: jax.tree.map(lambda x: jnp.broadcast_to(jnp.asarray(x), (width,) + jnp.shape(x)), tree)  # noqa: E731
    result = jax.tree.map(lambda x: x[0], program(wide(params), wide(board), drag, steps))
    _, ctrl, qpos0 = rollout.shared_commands(scene, chain, cfg.trajectory)(params)  # as the search derives them
    ctrl = ctrl[:steps]
    lim = get_limits("paper")
    sol = release.ReleaseSolution("feasible", np.asarray(params.q_release), np.asarray(params.v_release), 0.0, {}, (),
                                  np.zeros(2), 0.0, None, np.zeros(2), 1.0, 1, "")  # fmt: skip
    tp = search.ThrowPlan(params=params, kind="ballistic", steps=steps, dt=scene.timestep, board=board, limits_name="paper",
                          problem=release.ReleaseProblem.from_limits(lim), release=sol,
                          limit_report=rollout.ramp_limit_report(scene, params, lim), ctrl=np.asarray(ctrl),
                          qpos0=np.asarray(qpos0), aim=np.zeros(2),
                          grid_steps=cfg.trajectory.steps, sim_batch=width)  # fmt: skip
    path = tmp_path_factory.mktemp("reference_plan") / "plan.json"
    plan_io.write_plan(path, tp, result, scene, drag)
    return path, program, steps


def test_saved_plan_resimulates_to_its_recorded_hit(scene, reference_plan, tmp_path, capsys):
    """simulate reads plan.json and reproduces the hit recorded in it (reference throw, no NLP)."""
    from mjxdart.physics import kinematics, rollout

    chain = kinematics.chain_from_scene(scene)
    path, program, steps = reference_plan
    d = plan_io.read_plan(path)
    assert len(d["actuator_commands"]["ctrl"]) == steps
    assert d["scene"]["integrator"] == plan_io.INTEGRATOR_NAMES[int(scene.mj_model.opt.integrator)]  # the search's
    assert cli.main(["simulate", str(path), "--json", "--out", str(tmp_path / "sim")]) == 0
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert out["reproduces_recorded_hit"] is True and out["commands_match_plan"] is True
    saved = json.loads((tmp_path / "sim" / "simulate.json").read_text())  # --out keeps the report and a figure
    assert saved == out and sorted(pathlib.Path(f).name for f in saved["files"]) == ["hits.png", "simulate.json"]
    assert (tmp_path / "sim" / "hits.png").stat().st_size > 10_000
    (tmp_path / "file").write_text("x")
    assert cli.main(["simulate", str(path), "--out", str(tmp_path / "file")]) == 2
    assert "--out" in capsys.readouterr().err
    # a plan whose stored commands are not what this version derives from its parameters (another
    # version wrote it) is measured as such; simulate then notes it and reports commands_match_plan false
    params_d, cfg_d, _ = rollout.throw_from_plan(d)
    # simulate replayed with the recording program (the plan's config maps to the same shared program)
    # and at its shapes: no second compile
    assert rollout.shared_throw_program(scene, chain, cfg_d, dynamic_horizon=True) is program
    assert program._cache_size() == 1
    assert rollout.stored_commands_error(d, scene, chain, cfg_d, params_d) <= rollout.COMMANDS_TOL
    d["actuator_commands"]["ctrl"][40][2] += 2e-3
    assert rollout.stored_commands_error(d, scene, chain, cfg_d, params_d) == pytest.approx(2e-3, abs=1e-4)
    # several draws need noise (checked before anything is compiled): exit 2 naming the option
    assert cli.main(["simulate", str(path), "--samples", "3"]) == 2
    assert "--samples" in capsys.readouterr().err
    assert cli.main(["simulate", str(path), "--reference-step", "5e-4", "--noise-timing", "0.001"]) == 2
    assert "--reference-step" in capsys.readouterr().err
    # the plan in C MuJoCo float64 at the scene's step and a finer one (the ballistic release converges:
    # README's timestep finding, 2.9 and 1.6 mm from the 0.125 ms grid at 1 and 0.5 ms), next to the
    # MJX re-simulation
    assert cli.main(["simulate", str(path), "--json", "--reference-step", "5e-4"]) == 0
    ref = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert ref["reference_step_s"] == 5e-4 and ref["reproduces_recorded_hit"] is True
    assert np.linalg.norm(np.subtract(ref["c_float64_hit_board_m"], ref["hit_board_m"])) < 5e-3  # C vs MJX, same step
    assert ref["step_shift_mm"] < 5.0
    assert ref["reference_error_mm"] == pytest.approx(np.linalg.norm(ref["reference_hit_board_m"]) * 1e3)


def _run_cli(argv: list[str]) -> tuple[int, str, str]:
    """cli.main in this process, its exit code, stdout and stderr (hypothesis examples cannot use capsys)."""
    import contextlib
    import io

    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        rc = cli.main(argv)
    return rc, out.getvalue(), err.getvalue()


def _plan_paths(d, prefix=()):
    """Every key path into a plan dict: objects' keys, the items of short arrays, and the command
    series' first, middle and last rows (its 5,000 numbers would drown every other field)."""
    for k, v in (d.items() if isinstance(d, dict) else enumerate(d)):
        path = (*prefix, k)
        yield path
        if isinstance(v, dict):
            yield from _plan_paths(v, path)
        elif isinstance(v, list) and path == ("actuator_commands", "ctrl"):
            for i in (0, len(v) // 2, len(v) - 1):
                yield (*path, i)
                yield from _plan_paths(v[i], (*path, i))
        elif isinstance(v, list) and len(v) <= 16:
            yield from _plan_paths(v, path)


def _mutate(d, path, op: str, new_type):
    """d with the value at `path` mutated by `op` (in place)."""
    parent = d
    for k in path[:-1]:
        parent = parent[k]
    k, v = path[-1], parent[path[-1]]
    if op == "drop":
        parent.pop(k)
    elif op == "retype":
        parent[k] = new_type
    elif op == "nan":
        parent[k] = [float("nan")] + v[1:] if isinstance(v, list) and v else float("nan")
    elif op == "resize":
        parent[k] = (v[:-1] if len(v) % 2 else v + v[-1:]) if isinstance(v, list) and v else [v, v]
    elif op == "out_of_range":
        if isinstance(v, bool):
            parent[k] = not v
        elif isinstance(v, (int, float)):
            parent[k] = -1e6 * (abs(v) + 1.0) if v >= 0 else 1e6 * (abs(v) + 1.0)
        elif isinstance(v, str):
            parent[k] = v + "/../x"
        elif isinstance(v, list) and v and isinstance(v[0], (int, float)) and not isinstance(v[0], bool):
            parent[k] = [1e6 * (abs(x) + 1.0) for x in v]
        else:
            parent[k] = -1
    return d


@settings(max_examples=40, deadline=None, derandomize=True)
@given(data=st.data())
def test_simulate_on_a_mutated_plan_runs_as_recorded_or_names_the_field(reference_plan, tmp_path_factory, data):
    """Issue 50's property: any mutation of a valid plan file (a field dropped, retyped, NaN, resized,
    out of range, or the file in another encoding), run through `mjxdart simulate` end to end, either
    exits 0 with the recorded result (reported as reproduced only where the hit is the recorded one)
    or exits 2 with one line naming what is wrong; never a traceback, never exit 1 (the last-resort
    handler), never a changed hit reported as reproduced."""
    path, _, _ = reference_plan
    text = path.read_text()
    d = json.loads(text)
    recorded = d["simulated"]["hit_board"]
    op = data.draw(st.sampled_from(["drop", "retype", "nan", "resize", "out_of_range", "encoding"]), label="op")
    out_path = tmp_path_factory.mktemp("mutated") / "plan.json"
    if op == "encoding":
        codec = data.draw(st.sampled_from(["utf-16", "latin-1", "cp1252"]), label="codec")
        out_path.write_bytes(text.replace('"mjxdart"', '"mjxd\u00e4rt"').encode(codec))
    else:
        where = data.draw(st.sampled_from(list(_plan_paths(d))), label="path")
        new_type = data.draw(st.sampled_from(["x", True, [], {}, [1, "a"]]), label="retype as")
        out_path.write_text(json.dumps(_mutate(d, where, op, new_type), allow_nan=True))
    rc, out, err = _run_cli(["simulate", str(out_path), "--json", "--no-check"])
    event(f"{op}: exit {rc}")  # pytest --hypothesis-show-statistics: how the examples ended
    assert "Traceback" not in err + out
    assert rc in (0, 2), err
    if rc == 2:
        lines = err.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("mjxdart simulate: error: "), err
        return
    report = json.loads(out.strip().splitlines()[-1])
    if report.get("reproduces_recorded_hit"):
        assert report["commands_match_plan"] is True
        assert np.allclose(report["hit_board_m"], recorded, atol=1e-4)
        assert np.allclose(report["recorded_hit_board_m"], recorded, atol=1e-4)


def test_an_edited_plan_is_not_reported_as_reproduced(reference_plan, tmp_path):
    """simulate re-simulates with the plan's own drag: an edited air density changes the hit, and the
    run says the plan does not reproduce its record (exit 1 with --strict); so does an edited command."""
    path, _, _ = reference_plan
    d = json.loads(path.read_text())
    rc, out, _ = _run_cli(["simulate", str(path), "--json", "--no-check", "--strict"])
    assert rc == 0 and json.loads(out.strip().splitlines()[-1])["reproduces_recorded_hit"] is True
    thick = json.loads(json.dumps(d))
    thick["drag"]["parameters"]["air_density"] = 4 * d["drag"]["parameters"]["air_density"]
    (tmp_path / "thick.json").write_text(json.dumps(thick))
    rc, out, err = _run_cli(["simulate", str(tmp_path / "thick.json"), "--json", "--no-check", "--strict"])
    report = json.loads(out.strip().splitlines()[-1])
    assert rc == 1 and report["reproduces_recorded_hit"] is False and "--strict" in err
    assert np.linalg.norm(np.subtract(report["hit_board_m"], d["simulated"]["hit_board"])) > 1e-3  # the drag was used
    edited = json.loads(json.dumps(d))
    edited["actuator_commands"]["ctrl"][len(edited["actuator_commands"]["ctrl"]) // 2][3] += 0.01
    (tmp_path / "edited.json").write_text(json.dumps(edited))
    rc, out, err = _run_cli(["simulate", str(tmp_path / "edited.json"), "--json", "--no-check"])
    report = json.loads(out.strip().splitlines()[-1])
    assert rc == 0 and report["commands_match_plan"] is False and report["reproduces_recorded_hit"] is False
    assert "edited" in err


def test_an_unexpected_error_is_one_line_unless_debug(monkeypatch, capsys):
    """The last-resort handler: an exception no check foresaw is one line and exit 1, with a pointer to
    --debug; with --debug the traceback comes through."""

    def boom(args):
        raise RuntimeError("an internal inconsistency\nover two lines")

    monkeypatch.setattr(cli, "_cmd_scene", boom)
    assert cli.main(["scene"]) == 1
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "RuntimeError" in err and "--debug" in err
    with pytest.raises(RuntimeError):
        cli.main(["--debug", "scene"])
    with pytest.raises(RuntimeError):
        cli.main(["scene", "--debug"])


def test_an_output_folder_that_cannot_be_made_is_one_line(tmp_path, capsys):
    (tmp_path / "file").write_text("x")
    for argv in (["throw", "--board", "1.25", "-0.3", "1.2"], ["sweep", "--x", "1", "1.2", "2"], ["bench"]):
        assert cli.main([*argv, "--out", str(tmp_path / "file" / "sub")]) == 2
        err = capsys.readouterr().err
        assert "--out" in err and "cannot be created" in err and len(err.strip().splitlines()) == 1


def test_progress_bar_shows_share_and_time_left(capsys):
    show = cli.progress_bar("noise draws", width=10)
    show(64, 256)
    show(256, 256)
    first, last = capsys.readouterr().out.strip().splitlines()
    assert first.startswith("noise draws [##........] 64/256 (25 %)") and "s left" in first
    assert last.startswith("noise draws [##########] 256/256 (100 %)") and "left" not in last


def test_sweep_and_bench_progress_lines_carry_a_bar(tmp_path):
    """Work of known length shows how much is done: each finished sweep board and bench batch."""
    import numpy as np

    from mjxdart.runs import bench, sweep

    lines = []
    centres = np.array([[1.2, -0.3, 1.2], [1.3, -0.3, 1.2]])
    solve = lambda i, c, warm, d: {"error_mm": 0.5, "converged": True, "converged_error_mm": 0.7, "clean": True}  # noqa: E731
    sweep.run_shard(centres, tmp_path / "sw", solve, progress=lines.append)
    boards = [ln for ln in lines if "#0 (" in ln or "#1 (" in ln]
    assert "[######......] 1/2 (50 %)" in boards[0] and "[############] 2/2 (100 %)" in boards[1]

    class FakeBench:
        def measure(self, b, key, repeats, baseline_batch, threads, commit):
            return {"full_scene_steps": 10, "throws_per_s": 1.0, "c_mujoco_throws_per_s": 1.0, "c_mujoco_threads": 1,
                    "ratio_vs_c_mujoco": 1.0}  # fmt: skip

    lines.clear()
    import jax

    bench.run(FakeBench(), [64, 16], jax.random.PRNGKey(0), log=lines.append)
    assert [ln.split(" batch")[0] for ln in lines] == [
        "[............] 0/2 (0 %)", "[######......] 1/2 (50 %)", "[######......] 1/2 (50 %)", "[############] 2/2 (100 %)"]  # fmt: skip
