"""Commands held over finer physics steps: MJX (RolloutConfig.physics_substeps) against plain C MuJoCo
float64 (c_reference.held_hits / c_mujoco_hit with `hold`), and the converged-physics check's verdict
(mjxdart.reference.convergence).

The throw is rollout.reference_throw with the `ballistic` coast: the pads carry no load while they
open, so its release is one the physics resolves and two simulators of the same held commands must
agree on it (a loaded release amplifies float32 rounding into mm)."""


import pathlib

import numpy as np
import pytest

from mjxdart.physics import drag as drag_mod
from mjxdart.physics import kinematics, rollout
from mjxdart.planning import trajectory
from mjxdart.reference import c_reference, convergence

SUBSTEPS = 4
STEPS = 500  # 0.5 s of commands at 1 ms


@pytest.fixture(scope="module")
def ballistic(scene):
    chain = kinematics.chain_from_scene(scene)
    params, board = rollout.reference_throw(scene, chain)
    tc = trajectory.TrajectoryConfig(kind="ballistic", steps=STEPS)
    _, ctrl, qpos0 = rollout.shared_commands(scene, chain, tc)(params)
    return chain, params, board, tc, np.asarray(ctrl, np.float64), np.asarray(qpos0, np.float64)


def _c_hit(tmp_path, ctrl, qpos0, board, substeps):
    s = c_reference.scene_variant(tmp_path, 0.001 / substeps)
    hit, t_hit, _ = c_reference.c_mujoco_hit(s, ctrl, qpos0, board, drag_mod.WeathervaneDrag(), hold=substeps)
    assert np.isfinite(hit).all() and 0.3 < t_hit < 1.5
    return hit


def test_mjx_substeps_match_c_mujoco_with_the_commands_held(scene, ballistic, tmp_path):
    chain, params, board, tc, ctrl, qpos0 = ballistic
    cfg = rollout.RolloutConfig(trajectory=tc, physics_substeps=SUBSTEPS)
    assert cfg.physics_step == pytest.approx(0.00025)
    program = rollout.shared_throw_program(scene, chain, cfg)
    r = program(rollout.widen(params, 1), rollout.widen(board, 1), drag_mod.WeathervaneDrag())
    mjx_hit = np.asarray(r.hit_board[0], np.float64)
    c_hit = _c_hit(tmp_path, ctrl, qpos0, board, SUBSTEPS)
    gap = float(np.linalg.norm(mjx_hit - c_hit))
    print(f"ballistic reference throw at 1/{SUBSTEPS} ms: MJX {mjx_hit * 1e3} mm, C float64 {c_hit * 1e3} mm, gap {gap * 1e3:.2f} mm")
    assert gap < 2e-3
    assert not bool(r.contact_after_release[0]) and not bool(r.not_released[0])


def test_the_watch_after_the_handoff_steps_at_the_control_period_and_leaves_the_hit(scene, ballistic):
    """RolloutConfig.watch_substeps: after the handoff the full scene only watches, one physics step
    per control period by default; everything up to the handoff, so the hit, is the fine-step throw's.
    In float64 the two hits agree to 5e-15 m (the default plan, 4 lanes); in float32 the two programs
    round differently, 0.03 mm on this throw. The watch still ends within a few control periods of
    the fine watch's end."""
    chain, params, board, tc, _, _ = ballistic
    fine = rollout.RolloutConfig(trajectory=tc, physics_substeps=SUBSTEPS, watch_substeps=None)
    coarse = rollout.RolloutConfig(trajectory=tc, physics_substeps=SUBSTEPS)
    assert (fine.watch_steps, coarse.watch_steps) == (SUBSTEPS, 1)
    args = (rollout.widen(params, 1), rollout.widen(board, 1), drag_mod.WeathervaneDrag())
    a = rollout.throw_program(scene, chain, fine)(*args)
    b = rollout.shared_throw_program(scene, chain, coarse)(*args)
    assert float(a.handoff_time[0]) == float(b.handoff_time[0]) < float(a.scene_steps[0]) * 1e-3
    np.testing.assert_allclose(np.asarray(b.hit_board), np.asarray(a.hit_board), atol=1e-4)
    for flag in ("contact_after_release", "torque_saturated", "not_released", "valid"):
        assert bool(getattr(a, flag)[0]) == bool(getattr(b, flag)[0]), flag
    assert abs(int(a.scene_steps[0]) - int(b.scene_steps[0])) <= 3
    for bad in (0, SUBSTEPS + 1, 1.0, True):
        with pytest.raises(ValueError, match="watch_substeps"):
            rollout.RolloutConfig(trajectory=tc, physics_substeps=SUBSTEPS, watch_substeps=bad)


def test_holding_a_command_is_not_re_deriving_it(scene, ballistic, tmp_path):
    """hold=n runs each row n times: the same series at 1/n ms lands elsewhere than the 1 ms one, and the
    same as the series repeated row by row n times at hold=1 (zero-order hold spelled out)."""
    _, _, board, _, ctrl, qpos0 = ballistic
    held = _c_hit(tmp_path, ctrl, qpos0, board, 2)
    s = c_reference.scene_variant(tmp_path, 0.0005)
    spelled, _, _ = c_reference.c_mujoco_hit(s, np.repeat(ctrl, 2, axis=0), qpos0, board, drag_mod.WeathervaneDrag())
    np.testing.assert_allclose(held, spelled, atol=1e-12)


def test_rollout_config_rejects_bad_substeps(scene):
    for bad in (0, -1, 2.0, 300):
        with pytest.raises(ValueError, match="physics_substeps"):
            rollout.RolloutConfig(physics_substeps=bad)
    with pytest.raises(ValueError, match="substeps"):
        scene.physics_model(0)
    assert scene.physics_model(1) is scene.mjx_model
    assert float(scene.physics_model(8).opt.timestep) == pytest.approx(0.001 / 8)


def _plan(recorded):
    return {"actuator_commands": {"period": 0.001, "ctrl": [[0.0]]}, "scene": {"timestep": 0.001, "physics_substeps": 1},
            "simulated": {"hit_board": recorded}}


@pytest.mark.parametrize(
    "hits, recorded, converged",
    [
        ({1: (0.0, 0.0), 2: (0.0005, 0.0), 16: (0.001, 0.0)}, (0.0, 0.0), True),
        ({1: (0.0, 0.0), 2: (0.0015, 0.0), 16: (0.0015, 0.0)}, (0.0015, 0.0), False),  # halving moves it 1.5 mm
        ({1: (0.0, 0.0), 2: (0.0, 0.0005), 16: (0.0, 0.05)}, (0.0, 0.0), False),  # the reference lands 50 mm off
        ({1: (0.0, 0.0), 2: (np.nan, np.nan), 16: (0.0, 0.0)}, (0.0, 0.0), False),  # a missed board plane
    ],
)
def test_the_check_flags_what_the_step_decides(monkeypatch, hits, recorded, converged):
    soft_pads = (0.003, 0.004)  # m added to the hit by the sensitivity replay: 5 mm

    def fake(d, substeps, directory, progress=None, drag=None, pad_time_constant=None):
        if pad_time_constant is not None:  # the sensitivity replay: the halved step, twice the scene's 2 ms
            assert list(substeps) == [2] and pad_time_constant == convergence.SOFT_PAD_TIME_CONSTANT_S == 0.004
        else:
            assert list(substeps) == [1, 2, 16]
        shift = np.asarray(soft_pads if pad_time_constant else (0.0, 0.0))
        return [{"substeps": n, "step_s": 0.001 / n, "hit_board_m": list(np.asarray(hits[n]) + shift),
                 "error_m": float(np.linalg.norm(hits[n])), "points": 0, "sector": 0, "ring": 0, "t_hit_s": 0.5,
                 "last_pad_contact_s": 0.3} for n in substeps]  # fmt: skip

    monkeypatch.setattr(c_reference, "held_hits", fake)
    check = convergence.check_plan(_plan(list(recorded)))
    assert check["converged"] is converged
    pads = check["pad_sensitivity"]
    assert pads["substeps"] == 2 and pads["shift_m"] == (pytest.approx(5e-3) if np.isfinite(hits[2]).all() else np.inf)
    assert convergence.check_plan(_plan(list(recorded)), pad_sensitivity=False)["pad_sensitivity"] is None
    d = convergence.annotate(_plan(list(recorded)), check)
    assert d["simulated"]["unconverged"] is (not converged)
    assert "UNCONVERGED" in convergence.describe(check) or converged


def test_held_replays_are_not_run_twice_on_the_same_inputs(monkeypatch, tmp_path):
    """held_hits keeps this process's replays (the search's lane check, then the kept plan's own check):
    the same plan gives the same rows without stepping again; any other command, board, drag
    parameter, step or pad variant is stepped afresh; the rows handed out are copies."""
    calls = []

    def fake_hit(scene, ctrl, qpos0, board, drag, hold=1):
        calls.append((float(ctrl.sum()), float(board.centre[0]), float(drag.air_density), hold, scene))
        return np.array([1e-3 * len(calls), 0.0]), 0.5, 0.3

    monkeypatch.setattr(c_reference, "_REPLAYS", {})
    monkeypatch.setattr(c_reference, "c_mujoco_hit", fake_hit)
    monkeypatch.setattr(c_reference, "scene_variant", lambda directory, dt, **variant: (dt, tuple(variant.items())))

    def plan(ctrl0=0.1, x=2.0, rho=1.2):
        return {"actuator_commands": {"period": 0.001, "ctrl": [[ctrl0, 0.2], [0.3, 0.4]]},
                "scene": {"timestep": 0.001, "physics_substeps": 8}, "initial_state": {"qpos": [0.0, 0.5]},
                "board": {"centre": [x, 0.0, 1.5], "rot": np.eye(3).tolist()},
                "drag": {"model": "WeathervaneDrag", "parameters": {"air_density": rho}}}  # fmt: skip

    first = c_reference.held_hits(plan(), [8, 16], tmp_path)
    assert len(calls) == 2
    first[0]["hit_board_m"][0] = 99.0  # a caller's edit must not reach the kept row
    again = c_reference.held_hits(plan(), [16, 8], tmp_path)
    assert len(calls) == 2 and again[1]["hit_board_m"] == [1e-3, 0.0] and again[0]["substeps"] == 16
    for other in (plan(ctrl0=0.1 + 1e-12), plan(x=2.1), plan(rho=1.1)):
        c_reference.held_hits(other, [8], tmp_path)
    c_reference.held_hits(plan(), [32], tmp_path)
    c_reference.held_hits(plan(), [8], tmp_path, pad_time_constant=0.004)
    assert len(calls) == 7
    assert calls[-1][4] == (0.001 / 8, (("pad_time_constant", 0.004),))


def test_step_counts():
    assert convergence.step_counts(1) == (1, 2, 16)
    assert convergence.step_counts(8) == (8, 16, 32)
    with pytest.raises(ValueError):
        convergence.step_counts(0)


def test_a_saved_loaded_release_plan_is_flagged_unconverged(tmp_path):
    """The kept main-job plan of 2026-12 (a joint-space coast: the pads push the dart while they open): its
    own commands held at 1 ms and 0.5 ms land more than 1 mm apart, so the check must not pass it."""
    import pathlib

    from mjxdart.io import plan_io

    d = plan_io.read_plan(pathlib.Path(__file__).resolve().parent.parent / "experiments" / "results" / "default_plan_cpu.json")
    check = convergence.check_plan(d, reference_substeps=4)
    print({r["substeps"]: np.round(np.asarray(r["hit_board_m"]) * 1e3, 1).tolist() for r in check["hits"]})
    assert check["halving_shift_m"] > convergence.HALVING_TOL_M
    assert not check["converged"]


# the main job's plan (`mjxdart throw --board 1.25 -0.3 1.2`, the defaults), searched on the scene as it is
CONVERGED_PLAN = pathlib.Path(__file__).resolve().parent.parent / "experiments" / "results" / "converged_plan_1.25m_pick_cpu.json"


def test_a_converged_plan_holds_in_this_mjx_and_in_c_mujoco(scene):
    """The kept `--kind unloaded --physics-substeps 8` plan for the board at (1.25, -0.3, 1.2) m: the
    check passes on it (C MuJoCo float64, its stored commands held at 1 ms, at 1/8, 1/16 and 1/32 ms),
    its converged hit is within 5 mm of the bull, and this version's MJX re-simulation of its
    parameters at its step lands within 2 mm of that converged hit: fails if either simulator drifts,
    or if the commands this version derives from the parameters stop being the stored ones' (a plan
    searched on another integrator: the servo feed-forward carries the integrator's implicit damping)."""
    from mjxdart.io import plan_io

    d = plan_io.read_plan(CONVERGED_PLAN)
    check = convergence.check_plan(d)
    print(convergence.describe(check))
    assert check["converged"] and check["plan_substeps"] == 8
    # twice as soft pads move this plan's hit 1.1 mm at 1/16 ms (docs/converged-physics.md): inside the inner bull
    assert check["pad_sensitivity"]["shift_m"] < 6.35e-3
    ref = np.asarray(check["converged_hit_board_m"])
    assert float(np.linalg.norm(ref)) <= 5e-3
    chain = kinematics.chain_from_scene(scene)
    params, cfg, board = rollout.throw_from_plan(d)
    assert cfg.physics_substeps == 8 and cfg.trajectory.kind == "unloaded"
    program = rollout.throw_program(scene, chain, cfg, dynamic_horizon=True)
    r = program(rollout.widen(params, 1), rollout.widen(board, 1), drag_mod.WeathervaneDrag(), rollout.plan_horizon(d))
    mjx_hit = np.asarray(r.hit_board[0], np.float64)
    print(f"MJX {mjx_hit * 1e3} mm, C float64 at 1/32 ms {ref * 1e3} mm")
    assert float(np.linalg.norm(mjx_hit - ref)) <= convergence.RECORDED_TOL_M
    assert not any(bool(getattr(r, f)[0]) for f in rollout.FLAGS)


@pytest.mark.slow
def test_throw_finds_a_converged_throw_where_the_arm_can_unload_the_pads(tmp_path):
    """`mjxdart throw --kind unloaded --physics-substeps 8` on the board at (1.25, -0.3, 1.2) m with a small
    budget: the plan it writes passes the converged-physics check, lands within 5 mm of the bull at
    1/32 ms and within 2 mm of its recorded hit (~3 min on a 2-core CPU, compiles included)."""
    import json

    from mjxdart import cli

    rc = cli.main(["throw", "--board", "1.25", "-0.3", "1.2", "--kind", "unloaded", "--physics-substeps", "8",
                   "--starts", "256", "--candidates", "8", "--out", str(tmp_path), "--json"])  # fmt: skip
    assert rc == 0
    s = json.loads((tmp_path / "summary.json").read_text())
    print(s["convergence"]["converged_hit_board_m"], s["flags"])
    assert s["flags"]["unconverged"] is False
    assert s["converged_error_mm"] <= 5.0
    assert s["convergence"]["recorded_shift_m"] <= convergence.RECORDED_TOL_M
