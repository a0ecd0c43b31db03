"""The unloaded release (mjxdart.unloading, the `unloaded` trajectory kind): through its coast the held
dart's point moves as a free dart would, so the pads carry nothing while they open."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjxdart import kinematics, trajectory, unloading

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


def test_the_unloaded_kind_is_the_trapezoid_plus_a_correction_that_vanishes_at_rest(chain):
    """The `unloaded` plan: q, qd continuous, the same rest ends and release state as the trapezoid of the
    same parameters, and a different path only around the release."""
    params = trajectory.ThrowParams(q_release=jnp.asarray(Q_R, jnp.float32), v_release=jnp.asarray(V_R, jnp.float32),
                                    t_up=0.35, t_coast=0.06, t_down=0.35, open_lead=0.033)  # fmt: skip
    plans = {}
    for kind in ("trapezoid", "unloaded"):
        cfg = trajectory.TrajectoryConfig(kind=kind, dt=0.001, steps=900)
        plans[kind] = trajectory.make_plan(params, cfg, chain=chain)
    a, b = plans["trapezoid"], plans["unloaded"]
    k = int(round(float(a.release_time) / 0.001))
    np.testing.assert_allclose(np.asarray(b.q[k]), Q_R, atol=2e-4)
    np.testing.assert_allclose(np.asarray(b.q[0]), np.asarray(a.q[0]), atol=1e-6)
    np.testing.assert_allclose(np.asarray(b.q[-1]), np.asarray(a.q[-1]), atol=1e-5)
    assert float(np.max(np.abs(np.diff(np.asarray(b.q), axis=0)))) < 0.02  # no jump: under 20 rad/s x 1 ms
    assert float(np.max(np.abs(np.diff(np.asarray(b.qd), axis=0)))) < 0.2  # no velocity step: under 200 rad/s^2
    assert float(np.max(np.abs(np.asarray(b.q) - np.asarray(a.q)))) > 1e-3


def test_the_unloaded_kind_needs_the_chain():
    params = trajectory.ThrowParams(q_release=jnp.asarray(Q_R), v_release=jnp.asarray(V_R))
    with pytest.raises(ValueError, match="chain"):
        trajectory.make_plan(params, trajectory.TrajectoryConfig(kind="unloaded", steps=10))
