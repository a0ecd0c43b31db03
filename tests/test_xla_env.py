"""The XLA:CPU fusion-emitter workaround: the version rule, and a guard against the slowdown."""

import time

import jax
import jax.numpy as jnp
import numpy as np

from mjxdart._xla_env import FUSION_FLAG, configured_xla_flags, needs_fusion_flag


def test_version_rule():
    assert not needs_fusion_flag("0.7.0")
    assert needs_fusion_flag("0.7.1")
    assert needs_fusion_flag("0.10.2")
    assert not needs_fusion_flag("0.11.0")
    assert not needs_fusion_flag("0.11.2")


def test_flag_appended_and_removed():
    assert configured_xla_flags("--xla_foo=1", "0.10.2") == f"--xla_foo=1 {FUSION_FLAG}"
    assert configured_xla_flags(f"--xla_foo=1 {FUSION_FLAG}", "0.11.2") == "--xla_foo=1"
    assert configured_xla_flags(FUSION_FLAG, "0.10.2") == FUSION_FLAG  # not duplicated
    assert configured_xla_flags(None, "0.11.2") == ""


def test_mjx_kinematics_is_not_pathologically_slow(scene):
    """vmap-16 kinematics of the arm: ~2 ms when XLA:CPU is healthy, ~900 ms with the bug."""
    from mujoco import mjx

    mx = scene.mjx_model
    dx = mjx.make_data(mx)
    batch = jax.tree.map(lambda x: jnp.broadcast_to(x, (16,) + x.shape), dx)
    qpos = jnp.asarray(np.random.default_rng(0).uniform(-1, 1, (16, scene.mj_model.nq)), jnp.float32)
    fk = jax.jit(jax.vmap(lambda d, q: mjx.kinematics(mx, d.replace(qpos=q)).xpos))
    jax.block_until_ready(fk(batch, qpos))
    t0 = time.perf_counter()
    for _ in range(5):
        jax.block_until_ready(fk(batch, qpos))
    per_call = (time.perf_counter() - t0) / 5
    msg = f"mjx.kinematics at vmap 16 took {per_call * 1e3:.0f} ms (XLA_FLAGS workaround lost?)"
    assert per_call < 0.1, msg
