"""mjxdart.runtime.straggler_loop: a vmapped while loop that finishes its slow lanes in gathered
rounds gives every lane the plain loop's result; the Newton solve run that way is the lockstep one's."""

from __future__ import annotations

import copy
import pathlib

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from mujoco import mjx

from mjxdart.io import plan_io
from mjxdart.physics import kinematics, newton
from mjxdart.runs import bench
from mjxdart.runtime import straggler_loop
from mjxdart.runtime.straggler_loop import StragglerPolicy

PLAN = pathlib.Path(__file__).resolve().parent.parent / "experiments" / "results" / "converged_plan_1.25m_cpu.json"


def _halve(limit, carry):  # halve x until it is at most the lane's limit, counting the halvings
    x, n = carry
    return x * 0.5, n + 1


def _above(limit, carry):
    return carry[0] > limit


def _halvings(policy, x, limit, limit_axis):
    f = lambda xi, li: straggler_loop.while_loop(_above, _halve, (xi, jnp.int32(0)), li, policy)  # noqa: E731
    return jax.jit(jax.vmap(f, in_axes=(0, limit_axis)))(x, limit)


@pytest.mark.parametrize("policy", [StragglerPolicy(1, 0.05, 1), StragglerPolicy(2, 0.25, 1), StragglerPolicy(3, 1.0, 1),
                                    StragglerPolicy(1, 0.05, 1000), StragglerPolicy(2, 0.05, 1, unrolled=True),
                                    StragglerPolicy(1, 0.05, 1, round_iterations=1),
                                    StragglerPolicy(2, 0.25, 1, unrolled=True, round_iterations=3),
                                    StragglerPolicy(1, 0.05, 1, round_iterations=1, first_round_share=0.5)])  # fmt: skip
@pytest.mark.parametrize("batched_limit", [False, True])
def test_every_lane_gets_the_plain_loops_result(policy, batched_limit):
    """Lanes that need 0 to 14 halvings: each lane's count and value are the plain vmapped loop's,
    with rounds far smaller than the stragglers (several rounds), rounds of the whole batch, a
    lockstep that covers most lanes, a batch below min_lanes (the plain loop), and the straight-line
    forms: unrolled lockstep iterations, rounds of a fixed count of iterations; and a wide first round."""
    x = jnp.asarray(np.random.default_rng(0).uniform(0.5, 1e4, 100), jnp.float32)
    limit = jnp.linspace(1.0, 3.0, 100) if batched_limit else jnp.float32(1.0)
    axis = 0 if batched_limit else None
    want_x, want_n = _halvings(None, x, limit, axis)
    got_x, got_n = _halvings(policy, x, limit, axis)
    assert len(np.unique(np.asarray(want_n))) > 5  # the lanes' counts spread, so rounds do run
    np.testing.assert_array_equal(np.asarray(got_n), np.asarray(want_n))
    np.testing.assert_array_equal(np.asarray(got_x), np.asarray(want_x))


def test_one_lane_without_vmap_is_the_plain_loop():
    got = straggler_loop.while_loop(_above, _halve, (jnp.float32(100.0), jnp.int32(0)), jnp.float32(1.0), StragglerPolicy())
    assert int(got[1]) == 7 and float(got[0]) == pytest.approx(100.0 / 128)


@pytest.mark.parametrize("bad, field", [(dict(lockstep=0), "lockstep"), (dict(lockstep=1.5), "lockstep"),
                                        (dict(round_share=0.0), "round_share"), (dict(round_share=1.5), "round_share"),
                                        (dict(min_lanes=0), "min_lanes"), (dict(min_lanes=True), "min_lanes"),
                                        (dict(unrolled=1), "unrolled"), (dict(round_iterations=0), "round_iterations"),
                                        (dict(round_iterations=2.0), "round_iterations"),
                                        (dict(first_round_share=0.0), "first_round_share")])  # fmt: skip
def test_bad_policies_are_rejected(bad, field):
    with pytest.raises(ValueError, match=field):
        StragglerPolicy(**bad)


def test_round_lanes():
    assert StragglerPolicy(round_share=1 / 16).round_lanes(32768) == 2048
    assert StragglerPolicy(round_share=1 / 16).round_lanes(10) == 1
    assert StragglerPolicy(round_share=1.0).round_lanes(7) == 7


def _throw_states(scene, n: int):
    """n float64 MjData (stacked mjx.Data) of the converged 1.25 m plan's throw in C MuJoCo at 1/8 ms
    (its commands held 1 ms), half of them states whose next Newton solve takes two or more
    iterations and half one, in throw order."""
    scene8 = copy.copy(scene.mj_model)
    scene8.opt.timestep = scene.timestep / 8
    chain = kinematics.chain_from_scene(scene)
    work = bench.plan_work(scene, chain, plan_io.read_plan(PLAN), "converged 1.25 m", True, 8)
    d = mujoco.MjData(scene8)
    d.qpos[:] = work.qpos0
    mujoco.mj_forward(scene8, d)
    spec = mujoco.mjtState.mjSTATE_INTEGRATION  # qpos, qvel, act, ctrl, the warm start: a step's inputs
    state = np.empty(mujoco.mj_stateSize(scene8, spec))
    many, one = [], []  # the states (not MjData: thousands of those would hold gigabytes) before each step
    for u in work.ctrl[:400]:
        d.ctrl[:] = u
        for _ in range(8):
            mujoco.mj_getState(scene8, d, state, spec)
            before = state.copy()
            mujoco.mj_step(scene8, d)
            (many if d.solver_niter[0] >= 2 else one if d.solver_niter[0] == 1 else []).append(before)
    assert len(many) >= n // 2 and len(one) >= n // 2, (len(many), len(one))
    pick = lambda xs: [xs[i] for i in np.linspace(0, len(xs) - 1, n // 2).astype(int)]  # noqa: E731

    def data(x):
        di = mujoco.MjData(scene8)
        mujoco.mj_setState(scene8, di, x, spec)
        return mjx.put_data(scene8, di)

    return scene8, jax.tree.map(lambda *xs: jnp.stack(xs), *[data(x) for x in pick(many) + pick(one)])


def test_the_newton_solve_in_rounds_is_the_lockstep_solve(scene):
    """newton.step over 24 states of a converged plan's throw at 1/8 ms (float64), half of them states
    whose solve took two or more iterations in C MuJoCo (the same Newton solver): the whole batch
    one iteration together and the rest in rounds of 4 lanes gives the lockstep batch's
    accelerations to 1e-12 (relative to the largest), so the rounds carry those lanes' iterations;
    so do the straight-line forms (two unrolled iterations, rounds of one iteration each)."""
    with jax.enable_x64(True):
        m8, dx = _throw_states(scene, 24)
        mx = mjx.put_model(m8)

        def run(policy):
            return jax.jit(jax.vmap(lambda d: newton.step(mx, d, stragglers=policy)))(dx)

        want = run(None)
        gots = [run(StragglerPolicy(lockstep=1, round_share=4 / 24, min_lanes=1)),
                run(StragglerPolicy(lockstep=1, round_share=4 / 24, min_lanes=1, unrolled=True, round_iterations=1,
                                    first_round_share=12 / 24))]  # fmt: skip
    scale = max(1.0, float(np.max(np.abs(want.qacc))))
    for got in gots:
        np.testing.assert_allclose(np.asarray(got.qacc), np.asarray(want.qacc), rtol=0, atol=1e-12 * scale)
        np.testing.assert_allclose(np.asarray(got.qpos), np.asarray(want.qpos), rtol=0, atol=1e-14)
