"""The unloaded release (mjxdart.physics.unloading, the `unloaded` trajectory kind): through its coast the held
dart's point moves as a free dart would, so the pads carry nothing while they open."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjxdart.physics import kinematics, unloading
from mjxdart.planning import trajectory

# A feasible release state of the search's release NLP for the board at (1.25, -0.3, 1.2) m (rad,
# rad/s; key 0, 256 starts, the one of least unloading torque: 0.33 of the limits).
Q_R = np.array([-2.861, 0.867, 0.777, 1.256, 1.638, 1.151, 0.276])
V_R = np.array([-0.047, -5.333, -3.593, -4.238, -2.48, -4.535, -0.343])


@pytest.fixture(scope="module")
def chain(scene):
    return kinematics.chain_from_scene(scene)


def test_the_coast_keeps_the_dart_point_on_the_free_parabola(chain):
    """coast_nodes' (q, qd) against an independent reading: the dart point's position by forward
    kinematics at each node; its second difference (float64) is gravity, where the constant-velocity
    coast through the same state accelerates it by tens of m/s^2."""
    with jax.enable_x64(True):
        tau, q, qd, qdd = unloading.coast_nodes(chain, jnp.asarray(Q_R), jnp.asarray(V_R), 0.03, chain.torque_limit, 60)
        pos = np.asarray(jax.vmap(lambda x: kinematics.forward(chain, x).dart_pos)(q))
        h = float(tau[1] - tau[0])
        acc = (pos[2:] - 2 * pos[1:-1] + pos[:-2]) / h**2
        np.testing.assert_allclose(acc, np.broadcast_to(chain.gravity, acc.shape), atol=0.05)
        np.testing.assert_allclose(np.asarray(qd[60]), V_R, atol=1e-12)
        b, _ = unloading.pad_load(chain, jnp.asarray(Q_R), jnp.asarray(V_R))
        assert float(jnp.linalg.norm(b)) > 10.0


def test_the_unloaded_plan_is_smooth_and_its_coast_is_the_unloaded_one(chain):
    """The `unloaded` plan (float64, 0.1 ms grid): through the coast it is coast_nodes' motion; at the
    release it is the release state; it starts and ends at rest; q, qd and qdd are continuous (no
    acceleration step where the ramps meet the coast: the ramps end in the coast's acceleration) and
    consistent with each other by finite differences."""
    dt = 1e-4
    with jax.enable_x64(True):
        c64 = jax.tree.map(lambda x: jnp.asarray(x, jnp.float64) if jnp.issubdtype(jnp.asarray(x).dtype, jnp.floating) else x, chain)
        params = trajectory.ThrowParams(q_release=jnp.asarray(Q_R), v_release=jnp.asarray(V_R), t_up=0.35, t_coast=0.06,
                                        t_down=0.35, open_lead=0.033)  # fmt: skip
        cfg = trajectory.TrajectoryConfig(kind="unloaded", dt=dt, steps=9000)
        plan = trajectory.make_plan(params, cfg, chain=c64)
        q, qd, qdd = (np.asarray(x) for x in (plan.q, plan.qd, plan.qdd))
        t = np.asarray(plan.t) - float(plan.release_time)
        k = int(np.argmin(np.abs(t)))
        np.testing.assert_allclose(q[k], Q_R, atol=1e-9)
        np.testing.assert_allclose(qd[k], V_R, atol=1e-9)
        tau, qn, qdn, qddn = unloading.coast_nodes(c64, jnp.asarray(Q_R), jnp.asarray(V_R), 0.03, c64.torque_limit, cfg.nodes)
        for i in (0, len(tau) // 4, len(tau) - 1):
            j = int(np.argmin(np.abs(t - float(tau[i]))))
            assert abs(t[j] - float(tau[i])) < 1e-9
            np.testing.assert_allclose(q[j], np.asarray(qn[i]), atol=1e-9)
            np.testing.assert_allclose(qdd[j], np.asarray(qddn[i]), atol=1e-6)
        assert np.abs(qd[0]).max() == 0.0 and np.abs(qd[-1]).max() < 1e-12 and np.abs(qdd[-1]).max() < 1e-9
        np.testing.assert_allclose(np.gradient(q, dt, axis=0)[1:-1], qd[1:-1], atol=1e-4)
        np.testing.assert_allclose(np.gradient(qd, dt, axis=0)[1:-1], qdd[1:-1], atol=0.1)  # jerk corners: O(dt x jerk)
        assert np.abs(np.diff(qdd, axis=0)).max() < 0.2  # no acceleration step: under 2000 rad/s^3 x 0.1 ms


def test_trapezoid_ramp_to_ends_in_the_asked_velocity_and_acceleration():
    """trapezoid_ramp_to against its definition: from rest to (v, a_end) at T, its acceleration
    piecewise linear (integrated numerically here), and trapezoid_ramp where a_end = 0."""
    v, a_end, T = np.array([2.0, -1.5, 0.5]), np.array([-8.0, 3.0, 0.0]), 0.4
    s = np.linspace(0.0, T, 40001)
    p, pd, pdd = (np.asarray(x) for x in trajectory.trapezoid_ramp_to(jnp.asarray(v), jnp.asarray(a_end), T, jnp.asarray(s)[:, None]))
    np.testing.assert_allclose(pd[-1], v, atol=1e-5)
    np.testing.assert_allclose(pdd[-1], a_end, atol=1e-4)
    np.testing.assert_allclose(p[0], 0.0, atol=1e-7)
    np.testing.assert_allclose(pdd[0], 0.0, atol=1e-7)
    ds = s[1] - s[0]
    vel = np.concatenate([[np.zeros(3)], np.cumsum(0.5 * (pdd[1:] + pdd[:-1]) * ds, axis=0)])
    np.testing.assert_allclose(vel, pd, atol=1e-4)
    pos = np.concatenate([[np.zeros(3)], np.cumsum(0.5 * (pd[1:] + pd[:-1]) * ds, axis=0)])
    np.testing.assert_allclose(pos, p, atol=1e-4)
    base = np.asarray(trajectory.trapezoid_ramp(jnp.asarray(v), T, jnp.asarray(s)[:, None])[0])
    np.testing.assert_allclose(p[:, 2], base[:, 2], atol=1e-7)


def test_the_unloaded_kind_needs_the_chain():
    params = trajectory.ThrowParams(q_release=jnp.asarray(Q_R), v_release=jnp.asarray(V_R))
    with pytest.raises(ValueError, match="chain"):
        trajectory.make_plan(params, trajectory.TrajectoryConfig(kind="unloaded", steps=10))
