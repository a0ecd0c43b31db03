"""Headless rendering of a throw (mjxdart.figures.render, `mjxdart render`): the dart reaches the board in the
C MuJoCo replay, the frames are not blank, and they change as the dart flies.

Rendering runs in a subprocess: mujoco picks its GL backend (MUJOCO_GL=egl) at its first import, and
this test process imported it long before without one.
"""

import json
import os
import subprocess
import sys

import numpy as np
import pytest

from mjxdart import cli
from mjxdart.figures import render
from mjxdart.io import plan_io
from mjxdart.physics import kinematics, rollout
from mjxdart.planning import trajectory

FPS = 40.0


def _reference_plan(scene) -> dict:
    """A plan dict of the reference throw (no search): commands from the plan's inverse dynamics."""
    chain = kinematics.chain_from_scene(scene)
    params, board = rollout.reference_throw(scene, chain)
    params = params.replace(open_lead=rollout.default_open_lead(0.08, "smooth"))
    steps = int(np.ceil((0.02 + float(trajectory.duration(params, "smooth")) + 0.02) / scene.timestep))
    cfg = trajectory.TrajectoryConfig(kind="smooth", dt=scene.timestep, steps=steps)
    plan = trajectory.make_plan(params, cfg)
    ctrl, _ = trajectory.actuator_commands(scene, plan)
    qpos0 = rollout.initial_data(scene, chain, plan.q_start).qpos
    tp = {k: np.asarray(v).tolist() for k, v in vars(params).items()}
    return {
        "schema_version": 1,
        "scene": {"file": scene.path.name, "timestep": scene.timestep, "physics_substeps": 1},
        "board": {"centre": np.asarray(board.centre).tolist(), "rot": np.asarray(board.rot).tolist()},
        "trajectory": {"kind": "smooth", "steps": steps, "grid_steps": None, "sim_batch": 1, "position_limit": None,
                       "params": tp},
        "release_state": {"q": tp["q_release"], "v": tp["v_release"]},
        "initial_state": {"qpos": np.asarray(qpos0).tolist()},
        "actuator_commands": {"actuators": [scene.mj_model.actuator(i).name for i in range(scene.mj_model.nu)],
                              "period": scene.timestep, "ctrl": np.asarray(ctrl).tolist()},
        "drag": {"model": "WeathervaneDrag", "parameters": {}},
        "simulated": {"error": 0.0, "score": "test"},
    }


@pytest.fixture(scope="module")
def plan_file(scene, tmp_path_factory):
    p = tmp_path_factory.mktemp("render") / "plan.json"
    p.write_text(json.dumps(_reference_plan(scene)))
    return p


@pytest.fixture(scope="module")
def gif(plan_file):
    """`mjxdart render` in a fresh interpreter (its own MUJOCO_GL=egl): (gif path, its JSON summary)."""
    out = plan_file.parent / "throw.gif"
    env = {k: v for k, v in os.environ.items() if k != "MUJOCO_GL"}
    cmd = [sys.executable, "-m", "mjxdart.cli", "render", str(plan_file), "-o", str(out), "--fps", str(FPS),
           "--width", "96", "--height", "72", "--max-time", "1.5", "--json"]  # fmt: skip
    r = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=900)
    assert r.returncode == 0, r.stderr[-2000:]
    return out, json.loads(r.stdout.strip().splitlines()[-1])


def test_replay_reaches_the_board(scene, plan_file):
    rep = render.replay(scene, plan_io.read_plan(plan_file), fps=FPS, max_time=1.5)
    assert np.isfinite(rep.hit_time) and np.all(np.isfinite(rep.hit_board))
    assert float(np.linalg.norm(rep.hit_board)) < 0.17  # inside the double ring: the dart flew to the board
    flight = np.nonzero((rep.t > 0.45) & (rep.t < rep.hit_time))[0]
    assert len(flight) >= 3
    moved = np.linalg.norm(np.diff(rep.tip[flight], axis=0), axis=1)
    assert np.all(moved > 0.02)  # > 2 cm between frames in flight (~3 m/s at 40 fps)


def test_html_replay_holds_every_frame_and_the_dart_flies(plan_file, capsys):
    """`mjxdart render plan.json -o replay.html`: one self-contained page (no GL, no network) whose
    embedded frames follow the C MuJoCo replay: the arm chain from the base to link 7, the dart flying
    toward the board (its tip ends at the board plane) and the board's face diameter."""
    out = plan_file.parent / "r" / "replay.html"  # via --out DIR (made), -o the file name in it
    assert cli.main(["render", str(plan_file), "-o", "replay.html", "--out", str(out.parent), "--fps", str(FPS),
                     "--max-time", "1.5", "--json"]) == 0  # fmt: skip
    info = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert info["output"] == str(out)
    page = out.read_text()
    assert "<script>" in page and "http" not in page.split("<script>", 1)[1]  # nothing fetched
    start = page.index("const D = ") + len("const D = ")
    data = json.loads(page[start : page.index(";\nconst F", start)])
    n = info["frames"]
    assert len(data["t"]) == len(data["arm"]) == len(data["dart"]) == len(data["tip"]) == n > 10
    assert all(len(frame) == 8 for frame in data["arm"])  # the base, then links 1-7
    tip = np.asarray(data["tip"])
    assert np.linalg.norm(tip[-1] - tip[0]) > 1.0  # the dart travelled from the gripper to the board
    plan = json.loads(plan_file.read_text())
    centre, normal = np.asarray(plan["board"]["centre"]), np.asarray(plan["board"]["rot"])[:, 2]
    assert np.allclose(np.mean(data["board"], axis=0), centre, atol=1e-9)
    assert abs(float(normal @ (tip[-1] - centre))) < 0.02  # it ends at the board's face
    assert float(normal @ (tip[0] - centre)) > 0.5  # and started well in front of it


def test_rendered_frames_are_not_blank_and_change_in_flight(scene, plan_file, gif):
    from PIL import Image

    path, info = gif
    assert path.stat().st_size > 1000 and not list(path.parent.glob(".*partial*"))
    with Image.open(path) as im:
        assert im.n_frames == info["frames"]
        assert im.size == (192, 72)  # two views side by side
        frames = []
        for i in range(im.n_frames):
            im.seek(i)
            frames.append(np.asarray(im.convert("RGB"), dtype=int))
    assert all(f.std() > 5.0 for f in frames)  # a scene, not a flat colour
    rep = render.replay(scene, plan_io.read_plan(plan_file), fps=FPS, max_time=1.5)
    np.testing.assert_allclose(info["replay_hit_board_m"], rep.hit_board, atol=1e-9)  # same replay in both
    flight = np.nonzero((rep.t > 0.45) & (rep.t < rep.hit_time))[0]
    diffs = [np.abs(frames[i + 1] - frames[i]).sum() for i in flight[:-1]]
    assert min(diffs) > 0  # the pictures change while the dart flies


@pytest.mark.parametrize(("args", "field"), [(["-o", "x.avi"], "--output"), (["--fps", "0"], "--fps"),
                                             (["--width", "5"], "--width")])  # fmt: skip
def test_render_rejects_bad_options(plan_file, capsys, args, field):
    try:
        code = cli.main(["render", str(plan_file), *args])
    except SystemExit as e:
        code = e.code
    assert code == 2 and field in capsys.readouterr().err


@pytest.mark.parametrize(("mutate", "field"), [
    (lambda d: d["actuator_commands"].update(ctrl=[]), "actuator_commands.ctrl"),
    (lambda d: d["actuator_commands"].update(ctrl=[[0.0] * 3] * 5), "actuator_commands.ctrl"),
    (lambda d: d["initial_state"].update(qpos=[0.0, float("nan")]), "initial_state.qpos"),
    (lambda d: d["initial_state"].update(qpos="x"), "initial_state.qpos"),
])  # fmt: skip
def test_render_rejects_bad_command_series(plan_file, tmp_path, capsys, mutate, field):
    d = json.loads(plan_file.read_text())
    mutate(d)
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(d))
    out = tmp_path / "x.gif"
    assert cli.main(["render", str(bad), "-o", str(out)]) == 2
    err = capsys.readouterr().err
    assert field in err and "Traceback" not in err and not out.exists()


def test_mp4_writer(tmp_path):
    frames = np.zeros((6, 48, 64, 3), np.uint8)
    frames[:, :, :, 0] = np.arange(6)[:, None, None] * 40
    render.write_video(tmp_path / "a.mp4", frames, 10.0)
    assert (tmp_path / "a.mp4").stat().st_size > 500
    with pytest.raises(ValueError, match="mp4 or .gif"):
        render.write_video(tmp_path / "a.avi", frames, 10.0)
