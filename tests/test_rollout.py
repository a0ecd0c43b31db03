"""The MJX throw against references: per-throw vs batched, the flight predictor at release, a C MuJoCo
replay of the same command series with an independent NumPy drag, NaN isolation, grasp under load.

One gentle throw (2 m/s tool speed, no torque saturation, the default 'ballistic' ramp) compiled once
per session on the CPU.
"""


import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from mjxdart.physics import board as board_mod
from mjxdart.physics import drag as drag_mod
from mjxdart.physics import flight, kinematics, rollout
from mjxdart.planning import release, trajectory

DT = 1e-3


@pytest.fixture(scope="session")
def throw_setup(scene):
    chain = kinematics.chain_from_scene(scene)
    body = flight.dart_body_from_scene(scene)
    params, board = rollout.reference_throw(scene, chain)
    from mjxdart.optim import search

    cfg = search.rollout_config(trajectory.release_clear_time(params, "ballistic"), "ballistic", DT, record=True)
    drag = drag_mod.WeathervaneDrag()
    one = jax.jit(lambda p, b, dm: rollout.simulate_throw(scene, chain, cfg, p, b, dm))
    return dict(chain=chain, body=body, params=params, board=board, cfg=cfg, drag=drag, one=one)


@pytest.fixture(scope="session")
def throw_result(throw_setup):
    s = throw_setup
    return s["one"](s["params"], jax.tree.map(jnp.asarray, s["board"]), s["drag"])


def test_throw_releases_cleanly(throw_setup, throw_result):
    r, s = throw_result, throw_setup
    assert bool(r.valid) and not bool(r.diverged)
    assert not bool(r.not_released)
    assert not bool(r.saturated_before_release)
    # The ballistic coast moves the pads with the free dart while the WSG opens: no recontact (the
    # joint-space 'smooth' coast grazed the left pads and landed 46-78 mm from the prediction).
    assert not bool(r.contact_after_release)
    # With drag, against the drag-aware predictor from the planned (rigid) release state.
    planned = kinematics.dart_release_state(s["chain"], s["params"].q_release, s["params"].v_release)
    pred = flight.simulate_flight(s["body"], s["drag"], jax.tree.map(jnp.asarray, s["board"]), planned)
    off = float(jnp.linalg.norm(pred.hit_board - r.hit_board))
    print(f"rollout vs drag predictor from the planned release: {off * 1e3:.2f} mm")
    assert off < 8e-3  # measured 5.9 mm (4.1-4.8 mm in vacuum, see the ideal-release test)
    assert float(r.slip_translation) < 1e-3 and float(r.slip_angle) < np.deg2rad(1.0)
    assert float(r.tracking_error) < 5e-3
    print(
        f"hit {np.asarray(r.hit_board) * 1e3} mm, slip {float(r.slip_translation) * 1e3:.3f} mm / "
        f"{np.degrees(float(r.slip_angle)):.3f} deg, release velocity error {float(r.release_velocity_error):.3f} m/s, "
        f"contact after release: {bool(r.contact_after_release)}"
    )


def test_predictor_from_simulated_release_matches_rollout(throw_setup):
    """No drag: the vacuum/RK4 predictor from the dart's simulated state at release vs the rollout."""
    s = throw_setup
    board = jax.tree.map(jnp.asarray, s["board"])
    r = s["one"](s["params"], board, drag_mod.no_drag())
    pred = flight.simulate_flight(s["body"], drag_mod.no_drag(), board, r.release_state)
    err = float(jnp.linalg.norm(pred.hit_board - r.hit_board))
    print(
        f"predictor vs rollout from the simulated release state: {err * 1e3:.3f} mm "
        f"(contact after release: {bool(r.contact_after_release)})"
    )
    assert not bool(r.contact_after_release)
    # the dart-only flight took over at the pads' clearance, before the full-scene horizon
    assert float(r.handoff_time) < s["cfg"].trajectory.steps * DT - 0.05
    # a clean release: only the MJX (semi-implicit Euler, g dt t / 2) flight from release to handoff
    # differs from RK4. Measured 0.34 mm (1.12 mm when the handoff was at the horizon, 0.2 s later);
    # the 1 mm.
    assert err <= 1e-3


def test_ideal_release_in_vacuum_lands_at_the_rigid_prediction(throw_setup):
    """No drag: the rollout (contact grasp, WSG opening, servo tracking) against the flight predictor
    from the PLANNED release state, i.e. an ideal rigid release. Measured 5.1 mm (CPU, float32; 4.1-4.8
    mm for opening commands 10 ms apart when phase 1's Euler flight ran to the horizon and pulled the
    dart, always a little high, down by ~1 mm). This is the contact release's own effect, not the
    flight machinery's (0.34 mm from the simulated release state, the test above): ~3 mm/s
    release-velocity error, a pitch rate the opening pads give the dart, the servos' 2.6 mrad
    tracking error. The closed loop of mjxdart.optim.search corrects it."""
    s = throw_setup
    board = jax.tree.map(jnp.asarray, s["board"])
    r = s["one"](s["params"], board, drag_mod.no_drag())
    planned = kinematics.dart_release_state(s["chain"], s["params"].q_release, s["params"].v_release)
    pred_plan = flight.simulate_flight(s["body"], drag_mod.no_drag(), board, planned)
    err = float(jnp.linalg.norm(pred_plan.hit_board - r.hit_board))
    print(f"predictor from the PLANNED release state vs rollout: {err * 1e3:.2f} mm")
    assert not bool(r.contact_after_release)
    assert float(r.release_velocity_error) < 0.01
    assert err <= 6e-3


def test_dynamic_horizon_shares_one_compile_and_matches_the_static_scan(scene, throw_setup, batched_static):
    """n_steps as a traced argument (the search's new targets reuse one program): on the search's
    longer grid, n = the static horizon reproduces the static scan's throws (same vmap width); more
    steps change nothing after the handoff (bit-identical: the hit does not depend on the full-scene
    horizon, the dart-only flight takes over at the pads' clearance; handing off at the horizon the
    Euler flight would drop the dart by g dt t / 2 = 0.74 mm); too few end before it and the flight
    starts from the horizon state; the NaN lane stays isolated. (The search's shared program on its
    grid: test_cli's replay test runs the same compile.) The horizon's independence is checked in
    one program only: between differently compiled programs on the same commands the reference
    throw's hit moved 0.86 mm at 0c375a9 (float rounding amplified by the contact release; the slow
    static-scan test that compared a 150-step longer scan with the short one at 0.1 mm was removed
    for that reason)."""
    from mjxdart.optim import search

    s = throw_setup
    _, batch, boards, static_cfg, out = batched_static
    n = static_cfg.trajectory.steps
    cfg = search.grid_config(static_cfg)
    assert cfg.trajectory.steps >= n + 100
    run = rollout.shared_throw_program(scene, s["chain"], cfg, dynamic_horizon=True)
    r_n, r_more = run(batch, boards, s["drag"], n), run(batch, boards, s["drag"], cfg.trajectory.steps)
    hand = int(round(float(r_n.handoff_time[0]) / DT))
    r_short = run(batch, boards, s["drag"], hand - 20)
    assert run._cache_size() == 1  # three horizons, one compile
    ok = np.array([0, 2])  # lane 1 is the NaN lane
    # The two grids' command series differ only by float32 rounding (the inverse dynamics vectorised
    # over more points: 3e-5 N m, 6e-7 in ctrl), which the contact release amplifies: hits
    # measured 1 um apart with the bare inverse dynamics as feed-forward, 0.16 mm with servo_torque.
    ctrl = [trajectory.actuator_commands(scene, trajectory.make_plan(s["params"], c, chain=s["chain"]))[0]
            for c in (static_cfg.trajectory, cfg.trajectory)]  # fmt: skip
    np.testing.assert_allclose(np.asarray(ctrl[1][:n]), np.asarray(ctrl[0]), atol=2e-6)
    np.testing.assert_allclose(np.asarray(r_n.hit_board)[ok], np.asarray(out.hit_board)[ok], atol=1e-3)
    # the handoff is a threshold crossing (every pad CLEAR_DISTANCE clear): the grids' rounding may move it one step
    # (0.432 vs 0.433 s on lane 2 once the inverse dynamics became a scan over the links)
    np.testing.assert_allclose(np.asarray(r_n.handoff_time)[ok], np.asarray(out.handoff_time)[ok], atol=1.01 * DT)
    assert bool(r_n.diverged[1]) and not bool(r_n.diverged[0])
    assert hand < n and np.array_equal(np.asarray(r_more.hit_board)[ok], np.asarray(r_n.hit_board)[ok])
    assert float(r_short.handoff_time[0]) == pytest.approx((hand - 20) * DT)
    with pytest.raises(ValueError, match="record"):
        rollout.simulate_throw(scene, s["chain"], s["cfg"], s["params"], jax.tree.map(jnp.asarray, s["board"]),
                               s["drag"], n_steps=n)  # fmt: skip


def _numpy_weathervane(p, R, v_world, w_body):
    """The weathervane drag written again in NumPy (world [F; tau])."""
    v = R.T @ v_world
    speed = np.sqrt(v @ v + 1e-12)
    q = 0.5 * p.air_density * speed
    r_cp = np.array([0, 0, -p.cp_offset])
    v_cp = v + np.cross(w_body, r_cp)
    normal = -q * p.normal_area * np.array([v_cp[0], v_cp[1], 0.0])
    force = normal + np.array([0, 0, -q * p.axial_area * v[2]])
    torque = np.cross(r_cp, normal) + np.array([0, 0, -q * p.normal_area * p.roll_radius**2 * w_body[2]])
    return np.concatenate([R @ force, R @ torque])


def test_c_mujoco_replay_lands_within_5mm(scene, throw_setup, throw_result):
    s = throw_setup
    m, ix = scene.mj_model, scene.index
    plan = trajectory.make_plan(s["params"], s["cfg"].trajectory, chain=s["chain"])
    ctrl, _ = trajectory.actuator_commands(scene, plan)
    ctrl = np.asarray(ctrl, np.float64)
    d = mujoco.MjData(m)
    d.qpos[:] = np.asarray(rollout.initial_data(scene, s["chain"], plan.q_start).qpos, np.float64)
    b = s["board"]
    n = np.asarray(b.rot)[:, 2]
    tip = lambda: d.site_xpos[ix.tip_site].copy()  # noqa: E731
    mujoco.mj_forward(m, d)
    prev, hit = tip(), None
    for k in range(2000):
        d.ctrl[:] = ctrl[min(k, len(ctrl) - 1)]
        R = d.xmat[ix.dart_body].reshape(3, 3)
        qv = d.qvel[ix.dart_dof : ix.dart_dof + 6]
        d.xfrc_applied[ix.dart_body] = _numpy_weathervane(s["drag"], R, qv[:3], qv[3:])
        mujoco.mj_step(m, d)
        mujoco.mj_kinematics(m, d)
        cur = tip()
        s0, s1 = n @ (prev - b.centre), n @ (cur - b.centre)
        if s0 > 0 >= s1:
            p = prev + (cur - prev) * s0 / (s0 - s1)
            hit = (np.asarray(b.rot).T @ (p - b.centre))[:2]
            break
        prev = cur
    assert hit is not None, "C MuJoCo replay never reached the board plane"
    err = np.linalg.norm(hit - np.asarray(throw_result.hit_board))
    print(f"C MuJoCo replay vs MJX: {err * 1e3:.2f} mm")
    assert err <= 5e-3


@pytest.fixture(scope="session")
def batched_static(scene, throw_setup):
    """Three lanes (the reference throw, one with a NaN velocity, one opening later) through the
    batched program without recording (rollout.shared_throw_program's simulate_throws: the full-scene
    phase ends after the handoffs): (run, batch, boards, cfg, out)."""
    s = throw_setup
    p = s["params"]
    v_bad = p.v_release.at[3].set(jnp.nan)
    batch = jax.tree.map(lambda *xs: jnp.stack(xs), p, p.replace(v_release=v_bad), p.replace(open_lead=0.03))
    boards = jax.tree.map(lambda x: jnp.stack([jnp.asarray(x, jnp.float32)] * 3), s["board"])
    cfg = rollout.RolloutConfig(trajectory=s["cfg"].trajectory, record=False)
    program = rollout.shared_throw_program(scene, s["chain"], cfg)
    run = lambda pp, bb: program(pp, bb, s["drag"])  # noqa: E731
    return run, batch, boards, cfg, run(batch, boards)


def test_batched_equals_per_throw_and_nan_is_isolated(scene, throw_setup, throw_result, batched_static):
    s = throw_setup
    run, batch, boards, cfg, out = batched_static
    # vmapped and unbatched (recording) programs round differently in float32; the contact release
    # amplifies that (measured 40 um with the bare inverse dynamics as feed-forward, 0.86 mm with
    # servo_torque's commands for the same throw), below the 5 mm the search accepts.
    np.testing.assert_allclose(np.asarray(out.hit_board[0]), np.asarray(throw_result.hit_board), atol=1.5e-3)
    # The recording program runs every step of the horizon; the batched one stops once every pad is
    # rollout.WATCH_DISTANCE from the handed-off dart: same handoff and flags, fewer steps (here 556 of
    # 559, handoff at 400: the ballistic kind's gripper follows the dart away slowly; the default
    # trapezoid plan's batch stops 150-170 steps before its 584).
    steps = cfg.trajectory.steps
    assert int(throw_result.scene_steps) == steps
    hand = int(round(float(out.handoff_time[0]) / DT))
    assert hand < int(out.scene_steps[0]) < steps, (hand, int(out.scene_steps[0]), steps)
    # the handoff is the first step past a pad-clearance threshold, so the two programs' rounding can
    # move it by one step (measured: 0.400 against 0.399 s once kinematics.inverse_dynamics wrote its
    # 3x3 products out as multiply-adds, 559bf8a); more than one step is a real difference
    assert float(out.handoff_time[0]) == pytest.approx(float(throw_result.handoff_time), abs=1.5 * DT)
    for flag in ("contact_after_release", "torque_saturated", "saturated_before_release", "not_released", "valid"):
        assert bool(getattr(out, flag)[0]) == bool(getattr(throw_result, flag)), flag
    assert int(out.scene_steps[1]) == steps  # the diverged lane never hands off: it runs to the horizon
    assert bool(out.diverged[1]) and not bool(out.valid[1])
    assert np.isinf(float(out.error[1])) and int(out.points[1]) == 0
    assert not bool(out.diverged[0]) and not bool(out.diverged[2])
    # the NaN lane changes nothing in its neighbours: rerun without it, bit-identical
    clean = jax.tree.map(lambda x: x.at[1].set(x[0]), batch)
    out2 = run(clean, boards)
    assert np.array_equal(np.asarray(out.hit_board)[[0, 2]], np.asarray(out2.hit_board)[[0, 2]])
    # a batch too large for one call runs in chunks: 4 lanes (the 3 and a copy of the reference throw)
    # in chunks of 3, the last one padded. The chunks run the batch's own program at its width (shared:
    # not compiled again), so the first chunk is the batch bit for bit; the copy, alone in its padded
    # chunk, lands within 1 mm of the reference lane (a lane's place in the vmap can change XLA:CPU's
    # rounding, which the contact release amplifies: 0.001-0.62 mm measured between widths); the NaN
    # lane stays NaN.
    four = jax.tree.map(lambda x: jnp.concatenate([x, x[:1]]), (batch, boards))
    chunked = rollout.chunked_throws(scene, s["chain"], cfg, s["drag"], chunk=3)(*four)
    assert np.array_equal(np.asarray(chunked.hit_board)[[0, 2]], np.asarray(out.hit_board)[[0, 2]])
    np.testing.assert_allclose(np.asarray(chunked.hit_board)[3], np.asarray(out.hit_board)[0], atol=1e-3)
    np.testing.assert_array_equal(np.asarray(chunked.diverged), np.append(np.asarray(out.diverged), False))


def test_diverged_throw_is_restarted_from_a_held_state_and_stays_flagged(throw_setup, throw_result):
    """A NaN state runs MJX's solver to its caps every step and a vmapped batch waits for its worst
    lane, so a diverged lane goes on from a finite held state (here: NaN from the start, so the held
    dart at the scene's reference pose), still flagged diverged with no hit and no score."""
    s = throw_setup
    bad = s["params"].replace(v_release=s["params"].v_release.at[3].set(jnp.nan))
    r = s["one"](bad, jax.tree.map(jnp.asarray, s["board"]), s["drag"])  # the recording program, compiled once
    assert bool(r.diverged) and not bool(r.valid) and np.isinf(float(r.error)) and int(r.points) == 0
    assert np.all(np.isnan(np.asarray(r.hit_board)))
    path = np.asarray(r.series["dart_pos"])
    assert np.all(np.isnan(path[0]))  # the step it diverged on
    assert np.all(np.isfinite(path[1:]))  # restarted from the next step on
    assert np.max(np.linalg.norm(path[1:] - path[1], axis=1)) < 0.01  # and held there, not thrown
    clean = np.asarray(throw_result.series["dart_pos"])
    assert np.all(np.isfinite(clean))


def test_grasp_holds_during_the_ramp(throw_result):
    """Under the throw's ramp (peak tool acceleration ~15 m/s^2) the dart moves < 1 mm / 1 deg in the grasp."""
    r = throw_result
    assert float(np.max(np.asarray(r.series["slip_translation"]))) < 1e-3
    assert float(np.max(np.asarray(r.series["slip_angle"]))) < np.deg2rad(1.0)


def test_fast_dart_is_never_missed_by_hit_detection():
    """10 m/s at the scene timestep: the segment crossing catches it, at the closed-form point."""
    body = flight.DartBody()
    board = jax.tree.map(jnp.asarray, board_mod.facing_robot([2.0, 0.0, 1.5]))
    for y0 in np.linspace(-0.05, 0.05, 7):
        s0 = flight.state_from_tip_velocity(body, jnp.array([0.0, y0, 1.5]), jnp.array([1.0, 0, 0.05]),
                                            jnp.array([10.0, 0.0, 0.5]))  # fmt: skip
        r = flight.simulate_flight(body, drag_mod.no_drag(), board, s0, dt=DT)
        ref = flight.vacuum_hit(body, board, s0)
        assert bool(r.crossed)
        assert float(jnp.linalg.norm(r.hit_board - ref.hit_board)) < 1e-4


def test_release_solver_handles_unreachable_board(scene):
    chain, body = kinematics.chain_from_scene(scene), flight.dart_body_from_scene(scene)
    from mjxdart.planning.limits import get_limits

    problem = release.ReleaseProblem.from_limits(get_limits("iiwa14"))
    opts = release.SolverOptions(outer_iterations=2, inner_iterations=5, phase1_iterations=5, descent_iterations=2)
    sol = release.solve_release(jax.random.PRNGKey(0), problem, chain, body, board_mod.facing_robot([8.0, 0, 1.5]),
                                n_starts=8, options=opts)  # fmt: skip
    assert sol.status == "infeasible"
    assert sol.binding and "infeasible" in sol.message
    assert np.all(np.isfinite(sol.q)) and np.all(np.isfinite(sol.v))


def test_a_step_from_the_carried_state_alone_equals_the_step_from_the_whole_data(scene, throw_setup):
    """The throw loops carry only rollout.STATE_FIELDS of each step's mjx.Data and start the next step
    from the model's blank Data with them: mjx.step must read nothing else from the step before. Here,
    mid-ramp with the pads gripping (step 150 of the reference throw's commands), every field of the
    next step's Data is bit-equal either way."""
    from mujoco import mjx

    s = throw_setup
    mx = scene.mjx_model
    _, ctrl, qpos0 = rollout.shared_commands(scene, s["chain"], s["cfg"].trajectory)(s["params"])
    step = jax.jit(lambda d, u: mjx.step(mx, d.replace(ctrl=u)))
    d = jax.lax.fori_loop(0, 150, lambda k, d: mjx.step(mx, d.replace(ctrl=ctrl[k])), mjx.make_data(mx).replace(qpos=qpos0))
    assert np.all(np.asarray(d._impl.contact.dist[:4]) < 0)  # all four pads in contact: a loaded step
    blank = mjx.make_data(mx).replace(**{f: getattr(d, f) for f in rollout.STATE_FIELDS})
    whole, rebuilt = step(d, ctrl[150]), step(blank, ctrl[150])
    paths = [jax.tree_util.keystr(p) for p, _ in jax.tree_util.tree_flatten_with_path(whole)[0]]
    differing = [p for p, a, b in zip(paths, jax.tree.leaves(whole), jax.tree.leaves(rebuilt), strict=True)
                 if not np.array_equal(np.asarray(a), np.asarray(b), equal_nan=True)]  # fmt: skip
    assert differing == []
    assert not np.array_equal(np.asarray(blank.xpos), np.asarray(d.xpos))  # the blank Data really is blank


def test_a_batch_wider_than_the_lane_cap_runs_in_chunks_inside_the_program(scene, throw_setup, batched_static, monkeypatch):
    """Where one MJX call must stay narrow (chunking.lane_cap: jaxlib 0.10's CPU LAPACK hangs on wide
    batches), simulate_throws runs the batch as a lax.map over chunks of the cap. Forced here to 2
    lanes: the three lanes of batched_static run as chunks (0, 1) and (2, padding), each lane still
    gets its own throw (the later opening releases later than the reference), the NaN lane stays
    diverged and isolated, and the hits match the one-chunk program's up to the float rounding of
    another program width (1.5 mm, as between the vmapped and the unbatched programs)."""
    from mjxdart.runtime import chunking

    s = throw_setup
    _, batch, boards, cfg, out = batched_static
    monkeypatch.setattr(chunking, "lane_cap", lambda device=None: 2)
    chunked = rollout.throw_program(scene, s["chain"], cfg)(batch, boards, s["drag"])  # traced with the cap
    ok = np.array([0, 2])
    hits, ref = np.asarray(chunked.hit_board)[ok], np.asarray(out.hit_board)[ok]
    np.testing.assert_allclose(hits, ref, atol=1.5e-3)
    rel, rel_ref = np.asarray(chunked.release_time)[ok], np.asarray(out.release_time)[ok]
    np.testing.assert_allclose(rel, rel_ref, atol=1.01 * DT)
    assert abs(rel_ref[1] - rel_ref[0]) > 5 * DT, rel_ref  # the two clean lanes are different throws: no lane mix-up
    np.testing.assert_allclose(np.asarray(chunked.handoff_time)[ok], np.asarray(out.handoff_time)[ok], atol=1.01 * DT)
    assert bool(chunked.diverged[1]) and not bool(chunked.valid[1]) and not np.any(np.asarray(chunked.diverged)[ok])
    assert np.asarray(chunked.hit_board).shape == np.asarray(out.hit_board).shape
