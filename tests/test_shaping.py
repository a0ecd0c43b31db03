"""Throw shaping (mjxdart.planning.shaping): a ramp that overloads the arm is made executable, hit kept on the aim."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjxdart.physics import flight, kinematics, rollout
from mjxdart.planning import limits, release, shaping, trajectory

CFG = shaping.ShapingConfig(kind="smooth", samples=32, iterations=25)


@pytest.fixture(scope="module")
def setup(scene):
    chain = kinematics.chain_from_scene(scene)
    body = flight.dart_body_from_scene(scene)
    params, board = rollout.reference_throw(scene, chain)
    lim_preset = limits.get_limits("paper")
    problem = release.ReleaseProblem.from_limits(lim_preset, omega_max=1.0)
    lim = shaping.ShapingLimits.from_problem(problem, lim_preset.torque)
    shaper = shaping.make_shaper(scene, chain, body, CFG)
    return chain, body, params, board, lim, shaper, lim_preset


def _batch(tree, k=1):
    return jax.tree.map(lambda x: jnp.broadcast_to(jnp.asarray(x, jnp.float32), (k,) + jnp.shape(x)), tree)


def test_theta_round_trip():
    p = trajectory.ThrowParams(q_release=jnp.arange(7.0) * 0.1, v_release=-jnp.arange(7.0), t_up=0.3, t_down=0.7)
    back = shaping.params_from_theta(shaping.theta_from_params(p, CFG), CFG)
    np.testing.assert_allclose(back.q_release, p.q_release)
    np.testing.assert_allclose([back.t_up, back.t_down], [0.3, 0.7], rtol=1e-5)


def test_overloaded_ramp_is_repaired_and_keeps_its_hit(scene, setup):
    chain, body, params, board, lim, shaper, preset = setup
    fast = params.replace(t_up=0.1, t_down=0.1, open_lead=rollout.default_open_lead(0.08, "smooth"))
    before = rollout.ramp_limit_report(scene, fast, preset, "smooth")
    assert before.torque > 1.0  # the start really overloads a joint (the wrist at 0.1 s ramps)
    out = jax.tree.map(lambda x: x[0], shaper(_batch(fast), lim, _batch(board), jnp.zeros((1, 2))))
    assert bool(out.feasible), str({k: round(float(v), 3) for k, v in out.worst.items()})
    after = rollout.ramp_limit_report(scene, out.params, preset, "smooth")
    assert after.torque <= CFG.torque_margin + 0.01 and after.position < 1.0 and after.velocity <= 1.0
    assert float(out.params.t_up) > 0.1 and float(out.params.t_down) > 0.1  # it slowed the ramps down
    # The hit is that of the rigid release of the shaped state, on the aim (the board centre).
    z = jnp.concatenate([out.params.q_release, out.params.v_release])
    hit, *_ = release.predict(chain, body, release.ReleaseTarget(jax.tree.map(jnp.asarray, board), jnp.zeros(2)), z)
    assert float(jnp.linalg.norm(hit.hit_board)) < 1e-4


def test_feasible_throw_is_left_alone(scene, setup):
    chain, body, params, board, lim, shaper, preset = setup
    slow = params.replace(t_up=0.4, t_down=0.4, open_lead=rollout.default_open_lead(0.08, "smooth"))
    assert not rollout.ramp_limit_report(scene, slow, preset, "smooth").violated
    out = jax.tree.map(lambda x: x[0], shaper(_batch(slow), lim, _batch(board), jnp.zeros((1, 2))))
    assert bool(out.feasible)
    np.testing.assert_allclose(out.params.q_release, params.q_release, atol=2e-3)
    np.testing.assert_allclose(out.params.v_release, params.v_release, atol=2e-2)
