"""mjxdart.physics.chain_kinematics: the body-by-body kinematics gives mjx.kinematics' fields in
float64 on the scene at random joint positions (an unnormalized dart quaternion and mocap
quaternion included), batched; a model it does not cover is named."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from mujoco import mjx

from mjxdart.physics import chain_kinematics

FIELDS = ("qpos", "xanchor", "xaxis", "xpos", "xquat", "xmat", "xipos", "ximat", "geom_xpos", "geom_xmat", "site_xpos",
          "site_xmat")  # fmt: skip


def test_matches_mjx_kinematics_in_float64(scene):
    with jax.enable_x64(True):
        mx = mjx.put_model(scene.mj_model)
        assert mx.nmocap >= 1  # the scene's mocap body is covered too
        rng = np.random.default_rng(3)
        q = np.tile(scene.mj_model.qpos0, (6, 1)) + rng.normal(0.0, 0.7, (6, scene.mj_model.nq))
        mq = rng.normal(0.0, 1.0, (6, mx.nmocap, 4))  # unnormalized mocap quaternions
        d = jax.vmap(lambda qi, mqi: mjx.make_data(mx).replace(qpos=qi, mocap_quat=mqi))(
            jnp.asarray(q, jnp.float64), jnp.asarray(mq, jnp.float64))
        want = jax.jit(jax.vmap(lambda di: mjx.kinematics(mx, di)))(d)
        got = jax.jit(jax.vmap(lambda di: chain_kinematics.kinematics(mx, di)))(d)
    assert got.qpos.dtype == jnp.float64
    for f in FIELDS:
        w, g = np.asarray(getattr(want, f)), np.asarray(getattr(got, f))
        assert g.shape == w.shape, f
        np.testing.assert_allclose(g, w, rtol=0, atol=1e-12, err_msg=f)
    assert np.ptp(np.asarray(want.xpos), axis=0).max() > 0.1  # the lanes' poses differ: a real check


def test_a_mocap_body_with_children_is_named():
    xml = ("<mujoco><worldbody><body mocap='true'><geom size='0.1'/><body><joint/><geom size='0.1'/></body></body>"
           "</worldbody></mujoco>")  # fmt: skip
    mx = mjx.put_model(mujoco.MjModel.from_xml_string(xml))
    assert "mocap" in chain_kinematics.supported(mx)
    with pytest.raises(ValueError, match="mocap"):
        chain_kinematics.kinematics(mx, mjx.make_data(mx))


@pytest.mark.parametrize("factorization", ["library", "small"])
def test_newton_step_with_chain_kinematics_is_the_same_step(scene, factorization):
    """newton.step(kinematics="chain") over 4 float64 states of the scene (joints perturbed, moving)
    gives the default step's qpos and qvel to 1e-12; an unknown kinematics is named."""
    from mjxdart.physics import newton

    with jax.enable_x64(True):
        mx = mjx.put_model(scene.mj_model)
        rng = np.random.default_rng(5)
        q = np.tile(scene.mj_model.qpos0, (4, 1)) + rng.normal(0.0, 0.3, (4, scene.mj_model.nq))
        v = rng.normal(0.0, 0.5, (4, scene.mj_model.nv))
        d = jax.vmap(lambda qi, vi: mjx.make_data(mx).replace(qpos=qi, qvel=vi))(jnp.asarray(q), jnp.asarray(v))
        run = lambda kin: jax.jit(jax.vmap(lambda di: newton.step(mx, di, factorization, kinematics=kin)))(d)  # noqa: E731
        want, got = run("mjx"), run("chain")
    for f in ("qpos", "qvel"):
        np.testing.assert_allclose(np.asarray(getattr(got, f)), np.asarray(getattr(want, f)), rtol=0, atol=1e-12, err_msg=f)
    with pytest.raises(ValueError, match="kinematics"):
        newton.step(mx, mjx.make_data(mx), kinematics="tree")
