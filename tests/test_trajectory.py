"""Ramps pass through the release state, are continuous, keep the WSG's limits; the feed-forward
torques match C MuJoCo's inverse dynamics."""

import dataclasses

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from mjxdart.physics import kinematics
from mjxdart.planning import trajectory
from mjxdart.planning.limits import get_limits

Q_R = np.array([0.3, 0.7, -0.2, -1.2, 0.4, 0.9, -0.3])
V_R = np.array([1.5, -2.0, 0.5, 2.5, -1.0, 3.0, 0.8])


def _params(kind):
    return trajectory.ThrowParams(
        q_release=jnp.asarray(Q_R),
        v_release=jnp.asarray(V_R),
        t_up=0.3,
        t_coast=0.04 if kind in trajectory.COAST_KINDS else 0.0,
        t_down=0.25,
        open_lead=0.02,
    )


@pytest.fixture(scope="module")
def chain(scene):
    return kinematics.chain_from_scene(scene)


@pytest.mark.parametrize("kind", trajectory.KINDS)
def test_passes_through_release_state(kind, chain):
    with jax.enable_x64(True):
        p = _params(kind)
        cfg = trajectory.TrajectoryConfig(kind=kind, steps=700)
        _, t_r, _ = trajectory.joint_trajectory(p, cfg, jnp.zeros(1), chain)
        (q, qd, _), _, _ = trajectory.joint_trajectory(p, cfg, jnp.array([t_r]), chain)
        np.testing.assert_allclose(q[0], Q_R, atol=1e-6)
        np.testing.assert_allclose(qd[0], V_R, atol=1e-6)


def _reference_params(scene, chain, kind):
    """The reference throw's release state. A task-space line is short (0.12 s, 0.18 m each way): the
    0.3 s line of the other kinds runs into a singularity (joint speeds > 200 rad/s), the seed
    paper's reason for abandoning the method."""
    from mjxdart.physics import rollout

    p, _ = rollout.reference_throw(scene, chain, tool_speed=3.0)
    p = jax.tree.map(lambda x: jnp.asarray(x, jnp.float64), p)
    if kind == "task_linear":
        return p.replace(t_coast=jnp.float64(0.0), t_up=jnp.float64(0.12), t_down=jnp.float64(0.12))
    return p.replace(t_coast=jnp.float64(0.0)) if kind not in trajectory.COAST_KINDS else p


@pytest.mark.parametrize("kind", trajectory.KINDS)
def test_continuous_and_at_rest_at_both_ends(kind, chain, scene):
    with jax.enable_x64(True):
        p = _reference_params(scene, chain, kind)
        steps = int((0.05 + trajectory.duration(p, kind)) / 1e-4)  # to rest, then 30 ms at rest
        cfg = trajectory.TrajectoryConfig(kind=kind, dt=1e-4, steps=steps)
        plan = trajectory.make_plan(p, cfg, chain=chain)
        q, qd, qdd = np.asarray(plan.q), np.asarray(plan.qd), np.asarray(plan.qdd)
        # jumps between consecutive samples bounded by the peak derivative times dt (continuity)
        assert np.max(np.abs(np.diff(q, axis=0))) <= np.max(np.abs(qd)) * 1e-4 * 1.01
        assert np.max(np.abs(np.diff(qd, axis=0))) <= np.max(np.abs(qdd)) * 1e-4 * 1.01 + 1e-12
        np.testing.assert_allclose(qd[0], 0, atol=1e-7)
        np.testing.assert_allclose(qd[-1], 0, atol=1e-7)
        # qd is the derivative of q, qdd the derivative of qd
        fd = (q[2:] - q[:-2]) / 2e-4
        np.testing.assert_allclose(fd, qd[1:-1], atol=5e-3)
        fdd = (qd[2:] - qd[:-2]) / 2e-4
        inner = np.all(np.abs(np.diff(qdd, axis=0)) < 1.0, axis=1)  # skip the paper ramps' acceleration steps
        inner = np.convolve(~inner, np.ones(25), mode="same") == 0  # and 1.2 ms either side of them
        inner = inner[1:] & inner[:-1]
        np.testing.assert_allclose(fdd[inner], qdd[1:-1][inner], atol=0.1, rtol=1e-2)


def test_ballistic_coast_moves_the_dart_as_a_free_body(chain):
    """In the coast the held dart's COM is on the gravity parabola of its release state and its axis
    turns at the release angular velocity (differential IK against the closed form; the roll about
    the dart's own axis is deliberately left free)."""
    with jax.enable_x64(True):
        p = _params("ballistic")
        cfg = trajectory.TrajectoryConfig(kind="ballistic", steps=1)
        _, t_r, _ = trajectory.joint_trajectory(p, cfg, jnp.zeros(1), chain)
        tau = jnp.linspace(-0.0199, 0.0199, 7)
        (q, qd, qdd), _, _ = trajectory.joint_trajectory(p, cfg, t_r + tau, chain)
        pose_r = kinematics.forward(chain, jnp.asarray(Q_R))
        J_p, J_r = kinematics.point_jacobian(pose_r, pose_r.dart_pos)
        v_c, w = np.asarray(J_p @ V_R), np.asarray(J_r @ V_R)
        g = np.array([0.0, 0.0, -9.81])
        for k in range(7):
            pose = kinematics.forward(chain, q[k])
            t = float(tau[k])
            c = np.asarray(pose_r.dart_pos) + v_c * t + 0.5 * g * t**2
            np.testing.assert_allclose(np.asarray(pose.dart_pos), c, atol=1e-7)
            Jp, Jr = kinematics.point_jacobian(pose, pose.dart_pos)
            np.testing.assert_allclose(np.asarray(Jp @ qd[k]), v_c + g * t, atol=1e-6)
            E = np.asarray(pose.dart_rot)[:, :2].T  # components perpendicular to the dart axis
            np.testing.assert_allclose(E @ np.asarray(Jr @ qd[k]), E @ w, atol=1e-6)
            axis = np.asarray(pose.dart_rot)[:, 2]
            R_closed = np.asarray(trajectory.task_space._expm_so3(jnp.asarray(w * t))) @ np.asarray(pose_r.dart_rot)
            np.testing.assert_allclose(axis, R_closed[:, 2], atol=1e-7)


@pytest.mark.parametrize("kind", ["smooth", "trapezoid"])
def test_joint_space_coast_has_zero_acceleration(kind):
    with jax.enable_x64(True):
        p = _params(kind)
        cfg = trajectory.TrajectoryConfig(kind=kind, steps=1)
        _, t_r, _ = trajectory.joint_trajectory(p, cfg, jnp.zeros(1))
        t = t_r + jnp.linspace(-0.019, 0.019, 9)
        (_, qd, qdd), _, _ = trajectory.joint_trajectory(p, cfg, t)
        np.testing.assert_allclose(qdd, 0, atol=1e-9)
        np.testing.assert_allclose(qd, np.broadcast_to(V_R, qd.shape), atol=1e-9)


@pytest.mark.parametrize("kind, factor", [("smooth", 1.5), ("trapezoid", 1.25)])
def test_peak_ramp_acceleration_and_travel(kind, factor):
    """Peak ramp acceleration is factor v / T (quintic 1.5, 20 %-jerk trapezoid 1.25) and each ramp
    travels v T / 2, read off the sampled plan (not the formulas the code uses)."""
    with jax.enable_x64(True):
        p = _params(kind)
        cfg = trajectory.TrajectoryConfig(kind=kind, dt=1e-4, steps=7000)
        plan = trajectory.make_plan(p, cfg)
        t, qdd = np.asarray(plan.t), np.asarray(plan.qdd)
        up = (t > cfg.t_start) & (t < cfg.t_start + 0.3)
        down = (t > cfg.t_start + 0.34) & (t < cfg.t_start + 0.59)
        np.testing.assert_allclose(np.max(np.abs(qdd[up]), axis=0), factor * np.abs(V_R) / 0.3, rtol=1e-3)
        np.testing.assert_allclose(np.max(np.abs(qdd[down]), axis=0), factor * np.abs(V_R) / 0.25, rtol=1e-3)
        assert np.all(np.sign(qdd[down]) * np.sign(V_R) <= 0)  # the ramp down only brakes
        accel = np.abs(V_R) * factor / 0.3
        assert trajectory.min_ramp_time(V_R, accel, kind) == pytest.approx(0.3)
        q = np.asarray(plan.q)
        np.testing.assert_allclose(q[-1] - q[0], V_R * (0.3 + 0.04 + 0.25) / 2 + V_R * 0.04 / 2, rtol=1e-9)


@pytest.mark.parametrize("kind", ["smooth", "trapezoid"])
def test_position_limit_keeps_the_ramp_inside_the_range(kind):
    """With a position_limit that the plain ramps would leave (J2 at the start, J1 at the end), the
    fitted plan stays LIMIT_MARGIN inside it, still passes through the release state, is continuous
    with qd the derivative of q, and leaves the joints with room unchanged; a trapezoid joint that
    ramps over its own shorter time reaches the 1.25 v / T_j peak acceleration."""
    with jax.enable_x64(True):
        p = _params(kind)
        cfg = trajectory.TrajectoryConfig(kind=kind, dt=1e-4, steps=7000)
        plain = trajectory.make_plan(p, cfg)
        span = np.abs(np.asarray(plain.q)).max(axis=0)
        lim = np.full(7, 3.0)
        lim[1] = abs(float(plain.q[0, 1])) - 0.03  # J2's rest start is 30 mrad beyond it
        lim[0] = abs(float(plain.q[-1, 0])) - 0.01  # J1's rest end 10 mrad beyond it
        assert span[1] > lim[1] and span[0] > lim[0]  # the plain ramps leave the range
        fit_cfg = dataclasses.replace(cfg, position_limit=tuple(lim))
        plan = trajectory.make_plan(p, fit_cfg)
        q, qd, qdd = np.asarray(plan.q), np.asarray(plan.qd), np.asarray(plan.qdd)
        assert np.all(np.abs(q).max(axis=0) <= lim - trajectory.LIMIT_MARGIN + 1e-9)
        others = [2, 3, 4, 5, 6]
        np.testing.assert_allclose(q[:, others], np.asarray(plain.q)[:, others], atol=1e-12)
        (qr, vr, _), _, _ = trajectory.joint_trajectory(p, fit_cfg, jnp.array([float(plan.release_time)]))
        np.testing.assert_allclose(qr[0], Q_R, atol=1e-9)
        np.testing.assert_allclose(vr[0], V_R, atol=1e-9)
        assert np.max(np.abs(np.diff(q, axis=0))) <= np.max(np.abs(qd)) * 1e-4 * 1.01
        np.testing.assert_allclose((q[2:] - q[:-2]) / 2e-4, qd[1:-1], atol=5e-3)
        if kind == "trapezoid":
            T_up, T_down = (np.asarray(x) for x in trajectory.trapezoid_ramp_times(p, tuple(lim)))
            assert T_up[1] < 0.3 and T_down[0] < 0.25 and T_up[0] == 0.3 and T_down[1] == 0.25
            t = np.asarray(plan.t)
            up = (t > cfg.t_start) & (t < cfg.t_start + 0.3)
            np.testing.assert_allclose(np.max(np.abs(qdd[up, 1])), 1.25 * abs(V_R[1]) / T_up[1], rtol=1e-3)
            assert np.all(qd[t < cfg.t_start + 0.3 - T_up[1] - 1e-4, 1] == 0)  # J2 rests until its ramp


def test_finger_schedule_respects_wsg_limits():
    with jax.enable_x64(True):
        dt = 1e-4
        t = jnp.arange(4000) * dt
        closed, opened = jnp.array([-0.0025, 0.0025]), jnp.array([-0.02, 0.02])
        f = np.asarray(trajectory.finger_schedule(t, 0.05, closed, opened))
        np.testing.assert_allclose(f[: int(0.05 / dt)], np.broadcast_to(closed, (int(0.05 / dt), 2)))
        np.testing.assert_allclose(f[-1], opened, atol=1e-12)
        v = np.diff(f, axis=0) / dt
        a = np.diff(v, axis=0) / dt
        assert np.max(np.abs(v)) <= 0.5 * trajectory.WSG_REL_SPEED * (1 + 1e-6)
        assert np.max(np.abs(a)) <= 0.5 * trajectory.WSG_REL_ACCEL * (1 + 1e-3)
        # opening 17.5 mm per finger takes the time it really takes (>= 2 sqrt(d/a) bound)
        t_done = t[np.argmax(np.all(np.abs(f - opened) < 1e-9, axis=1))] - 0.05
        assert float(t_done) >= 2 * np.sqrt(0.0175 / 2.5) - 1e-3


@pytest.mark.parametrize("unroll", [1, 7], ids=["scan (CPU)", "unrolled (accelerators)"])
def test_inverse_dynamics_matches_c_mujoco(scene, monkeypatch, unroll):
    monkeypatch.setattr(kinematics, "_link_unroll", lambda: unroll)  # both of the backends' link loops
    with jax.enable_x64(True):
        rng = np.random.default_rng(5)
        q, qd, qdd = (rng.uniform(-2, 2, (4, 7)) for _ in range(3))
        if unroll == 1:  # the jitted program the command derivation uses (traced once per shape)
            tau = np.asarray(trajectory.inverse_dynamics(scene, jnp.asarray(q), jnp.asarray(qd), jnp.asarray(qdd)))
        else:  # traced here, with the patched unroll
            one = lambda a, b, c: kinematics.inverse_dynamics(scene.arm_chain, a, b, c)  # noqa: E731
            tau = np.asarray(jax.vmap(one)(jnp.asarray(q), jnp.asarray(qd), jnp.asarray(qdd)))
    m = scene.arm_model
    d = mujoco.MjData(m)
    for k in range(4):
        d.qpos[:7], d.qvel[:7], d.qacc[:7] = q[k], qd[k], qdd[k]
        d.qpos[7:9] = scene.index.finger_contact_q
        d.qvel[7:], d.qacc[7:] = 0, 0
        mujoco.mj_inverse(m, d)
        # float64 Newton-Euler of the lumped chain against C MuJoCo's composite-rigid-body inverse
        np.testing.assert_allclose(tau[k], d.qfrc_inverse[:7], rtol=1e-9, atol=1e-9)


def test_servo_feed_forward_is_the_force_the_c_mujoco_step_applies(scene, chain):
    """The command series' feed-forward (trajectory.servo_torque: inverse dynamics plus the
    integrator's implicit damping times qdd) is the force plain C MuJoCo's servos then produce, float64,
    all through the reference throw's ramp up: within 1 % of each torque limit. The bare inverse
    dynamics is 6.6 % of J6's limit off here (the implicit servo damping's dt kv qdd), which the
    forcerange clamp cut on fast throws."""
    from mjxdart.physics import rollout

    ix, m = scene.index, scene.mj_model
    params, _ = rollout.reference_throw(scene, chain)
    plan = trajectory.make_plan(params, trajectory.TrajectoryConfig(kind="smooth", steps=460), chain=chain)
    ctrl, tau_ff = (np.asarray(x, float) for x in trajectory.actuator_commands(scene, plan))
    n_open = int(float(plan.open_time) / m.opt.timestep)
    d = mujoco.MjData(m)
    d.qpos[:] = np.asarray(rollout.initial_data(scene, chain, plan.q_start).qpos)
    mujoco.mj_forward(m, d)
    force = np.zeros((n_open, 7))
    for k in range(n_open):
        d.ctrl[:] = ctrl[k]
        mujoco.mj_step(m, d)
        force[k] = d.actuator_force[ix.arm_actuators]
    assert np.max(np.abs(np.asarray(plan.qdd))[:, 5]) > 10.0  # J6 accelerates hard enough to tell
    off = np.max(np.abs(force - tau_ff[:n_open]), axis=0) / ix.arm_torque_limit
    assert np.all(off < 0.01), off
    tau_id = np.asarray(trajectory.inverse_dynamics(scene, plan.q, plan.qd, plan.qdd), float)
    np.testing.assert_allclose(tau_ff - tau_id, ix.arm_implicit_inertia * np.asarray(plan.qdd), atol=1e-3)


def test_task_space_kinds_need_the_chain():
    with pytest.raises(ValueError, match="needs the arm chain"):
        trajectory.make_plan(_params("ballistic"), trajectory.TrajectoryConfig(kind="ballistic", steps=10))


def test_limit_report_names_violations(scene):
    p = _params("smooth").replace(t_up=0.05, t_down=0.05)
    cfg = trajectory.TrajectoryConfig(kind="smooth", steps=300)
    plan = trajectory.make_plan(p, cfg)
    _, tau = trajectory.actuator_commands(scene, plan)
    rep = trajectory.limit_report(plan, tau, get_limits("iiwa14"))
    assert "velocity" in rep.violated and "acceleration" in rep.violated and rep.velocity > 1
    assert rep.worst == max(rep.position, rep.velocity, rep.acceleration, rep.torque) > 1


def test_bad_kind_is_rejected():
    with pytest.raises(ValueError, match="trajectory kind"):
        trajectory.TrajectoryConfig(kind="rrt")


def test_linear_endpoint_search_stops_at_limits_collisions_and_the_cap():
    """The paper's endpoint search: back until a joint limit, forward until a (synthetic) collision,
    the follow-through capped by tool travel; durations are twice the free step (Eq. 3)."""
    with jax.enable_x64(True):
        q_r = jnp.zeros(7)
        v_r = jnp.array([1.0, 0, 0, 0, 0, 0, 0])
        lim = jnp.full(7, 0.2)  # joint 1 reaches its limit 0.2 s back
        wall = lambda q: 0.13 - q[:, 0]  # noqa: E731  "collides" beyond q1 = 0.12 (margin 0.01)
        t_up, t_down = trajectory.linear_endpoints(q_r, v_r, lim, wall, tool_speed=1.0, follow_cap=None,
                                                   alpha_max=0.5, samples=500)  # fmt: skip
        assert float(t_up) == pytest.approx(0.4, abs=2e-3)
        assert float(t_down) == pytest.approx(0.24, abs=2e-3)
        _, capped = trajectory.linear_endpoints(q_r, v_r, lim, wall, tool_speed=2.0, follow_cap=0.1,
                                                alpha_max=0.5, samples=500)  # fmt: skip
        assert float(capped) == pytest.approx(0.1, abs=2e-3)  # 0.1 m at 2 m/s = 0.05 s of line
        blocked = trajectory.linear_endpoints(q_r, v_r, lim, lambda q: -jnp.ones(q.shape[0]), follow_cap=None)
        assert float(blocked[0]) == 0.0 and float(blocked[1]) == 0.0


@pytest.mark.parametrize("kind", ["smooth", "trapezoid"])
def test_release_ramp_room_rows_describe_the_ramp_kind(kind):
    """The release NLP's ramp-room rows (ramp time and travel for ReleaseProblem.ramp_factor) agree with
    the sampled ramp of that kind: the ramp of duration release.ramp_time stays within a_max on every
    joint, and its rest end lies release.ramp_excursion before the release configuration."""
    from mjxdart.planning import release

    a_max = np.array([9.0, 7.0, 12.0, 10.0, 15.0, 14.0, 20.0])
    with jax.enable_x64(True):
        problem = release.ReleaseProblem(
            q_max=np.full(7, 3.0), v_max=np.full(7, 6.0), a_max=a_max, t_coast=0.04,
            ramp_factor=trajectory.RAMP_TIME_FACTOR[kind],
        )  # fmt: skip
        v = jnp.asarray(V_R)
        t_up = float(release.ramp_time(problem, v))
        p = _params(kind).replace(t_up=t_up, t_down=t_up)
        cfg = trajectory.TrajectoryConfig(kind=kind, dt=1e-4, steps=int((0.03 + 2 * t_up + 0.04) / 1e-4))
        plan = trajectory.make_plan(p, cfg)
        assert np.all(np.max(np.abs(np.asarray(plan.qdd)), axis=0) <= a_max * (1 + 1e-9))
        # the binding joint uses (nearly) all of its acceleration: the rows are not loose either
        assert np.max(np.max(np.abs(np.asarray(plan.qdd)), axis=0) / a_max) > 0.9
        np.testing.assert_allclose(np.asarray(plan.q_start), Q_R - np.asarray(release.ramp_excursion(problem, v)), atol=1e-9)
