"""mjxdart.physics.newton: MJX's Newton solver with the direction formed lazily, against mjx.step itself."""

from __future__ import annotations

import copy

import jax
import mujoco
import numpy as np
import pytest
from mujoco import mjx

from mjxdart.physics import newton
from mjxdart.physics import scene as scene_mod


def _opening_throw(scene, steps: int):
    """(MjData at the start, ctrl (steps, nu)): the held dart with the arm accelerating and the
    fingers commanded open at the middle step, so the run has held steps (one Newton iteration)
    and release steps (several, as contacts break)."""
    m, ix = scene.mj_model, scene.index
    q0 = np.array([0.1, 0.5, -0.2, -1.2, 0.3, 0.8, 0.1])
    d = mujoco.MjData(m)
    d.qpos[:] = scene_mod.settled_grasp(scene, q0)
    closed, opened = scene_mod.finger_commands()
    ctrl = np.zeros((steps, m.nu))
    ctrl[:, ix.arm_actuators] = scene_mod.arm_hold_command(scene, q0) + 0.01  # 20 N m, unclamped
    ctrl[:, ix.finger_actuators] = closed
    ctrl[steps // 2 :, ix.finger_actuators] = opened
    return d, ctrl


def _run(step, mx, dx, ctrl):
    """qpos, qvel and pad distances after each step of ctrl."""
    out = []
    for u in ctrl:
        dx = step(mx, dx.replace(ctrl=u))
        out.append((np.asarray(dx.qpos), np.asarray(dx.qvel), np.asarray(dx._impl.contact.dist[:4])))
    return [np.stack(x) for x in zip(*out, strict=True)]


@pytest.mark.parametrize("integrator", ["euler", "implicitfast"])
@pytest.mark.parametrize("factorization", ["small", "library"])
def test_lazy_step_follows_mjx_step_through_a_release(scene, factorization, integrator):
    """60 steps in float64, the fingers opening at step 30: the same trajectory as mjx.step's to
    float64 rounding (the iterates are the same; only their fusion and, with small_cholesky, the
    factorizations' order of operations differ). Both integrators newton.step covers: the scene's
    Euler and implicitfast (its own velocity step, `_implicit`)."""
    scene = scene_mod.with_integrator(scene, integrator)
    assert newton.unsupported_reason(scene.mjx_model) is None  # the installed MJX runs the lazy path
    d, ctrl = _opening_throw(scene, 60)
    with jax.enable_x64(True):
        mx = mjx.put_model(scene.mj_model)
        dx = mjx.put_data(scene.mj_model, d)
        want_q, want_v, dist = _run(jax.jit(mjx.step), mx, dx, ctrl)
        got_q, got_v, _ = _run(jax.jit(lambda m, d: newton.step(m, d, factorization)), mx, dx, ctrl)
    assert np.all(dist[:30] < 0) and np.any(dist[-1] > 0), "the pads should hold, then let go"
    assert np.max(np.abs(got_q - want_q)) < 1e-10
    assert np.max(np.abs(got_v - want_v)) < 1e-7


def _count(jaxpr, name: str) -> int:
    """How many equations of primitive `name` a closed jaxpr holds, sub-jaxprs (loop bodies) included."""
    n = 0
    for eqn in jaxpr.eqns:
        n += eqn.primitive.name == name
        for p in eqn.params.values():
            for sub in p if isinstance(p, (tuple, list)) else (p,):
                inner = getattr(sub, "jaxpr", None)
                if inner is not None:
                    n += _count(inner if hasattr(inner, "eqns") else sub.jaxpr, name)
    return n


@pytest.mark.parametrize("integrator", ["euler", "implicitfast"])
def test_lazy_step_factors_one_hessian_fewer_and_none_with_the_library(scene, monkeypatch, integrator):
    """MJX's step factors the mass matrix, the Hessian before its loop and in every iteration, and
    (implicitfast only) M - dt D, each with the library's cholesky; the lazy step factors all but the
    pre-loop Hessian, each with small_cholesky (no library cholesky or triangular solve is left)."""
    from mjxdart.physics import small_cholesky

    mx = scene_mod.with_integrator(scene, integrator).mjx_model
    dx = mjx.make_data(mx)
    stock = _count(jax.make_jaxpr(mjx.step)(mx, dx).jaxpr, "cholesky")
    factored = []
    real = small_cholesky.factor
    monkeypatch.setattr(small_cholesky, "factor", lambda a: factored.append(a.shape) or real(a))
    lazy = jax.make_jaxpr(lambda m, d: newton.step(m, d, "small"))(mx, dx).jaxpr  # a fresh function: traced anew
    assert stock == 3 + (integrator == "implicitfast") and len(factored) == stock - 1, (stock, factored)
    assert _count(lazy, "cholesky") == 0 and _count(lazy, "triangular_solve") == 0
    library = jax.make_jaxpr(lambda m, d: newton.step(m, d, "library"))(mx, dx).jaxpr
    assert _count(library, "cholesky") == stock - 1 and len(factored) == stock - 1


@pytest.mark.parametrize(
    "field, value", [("cone", mujoco.mjtCone.mjCONE_ELLIPTIC), ("jacobian", mujoco.mjtJacobian.mjJAC_SPARSE)]
)
def test_elliptic_cones_and_a_sparse_mass_matrix_keep_the_library_factorizations(scene, field, value):
    """small_cholesky covers pyramidal cones and a dense M: asked for, such a model still takes the
    lazy step (no fallback), factoring with the library as the "library" path does."""
    m = copy.deepcopy(scene.mj_model)
    setattr(m.opt, field, int(value))
    mx = mjx.put_model(m)
    dx = mjx.make_data(mx)
    assert newton.unsupported_reason(mx) is None
    small = jax.make_jaxpr(lambda m, d: newton.step(m, d, "small"))(mx, dx).jaxpr
    library = jax.make_jaxpr(lambda m, d: newton.step(m, d, "library"))(mx, dx).jaxpr
    assert len(small.eqns) == len(library.eqns)
    assert _count(small, "cholesky") == _count(library, "cholesky")


def test_auto_factorization_is_the_library_on_the_cpu_and_a_bad_name_is_refused(scene):
    mx = scene.mjx_model
    dx = mjx.make_data(mx)
    assert jax.default_backend() == "cpu"  # the suite runs on the CPU (CI has no GPU)
    auto = jax.make_jaxpr(lambda m, d: newton.step(m, d))(mx, dx).jaxpr
    assert _count(auto, "cholesky") == _count(jax.make_jaxpr(mjx.step)(mx, dx).jaxpr, "cholesky") - 1
    with pytest.raises(ValueError, match="factorization 'lapack', allowed auto, small, library"):
        newton.step(mx, dx, "lapack")


@pytest.mark.parametrize("warmstart", [True, False])
def test_warm_start_builds_one_context_fewer(scene, monkeypatch, warmstart):
    """MJX's warm start builds the warm and the smooth contexts, then a third at the cheaper one's
    qacc; the lazy solve keeps the cheaper one (2 contexts). Without warm start both build one."""
    from mujoco.mjx._src import solver as mjx_solver

    m = copy.deepcopy(scene.mj_model)
    if not warmstart:
        m.opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_WARMSTART)
    mx = mjx.put_model(m)
    dx = mjx.make_data(mx)
    made = []
    create = mjx_solver.Context.create.__func__
    monkeypatch.setattr(mjx_solver.Context, "create", classmethod(lambda cls, *a, **k: made.append(1) or create(cls, *a, **k)))
    jax.make_jaxpr(lambda m, d: mjx.step(m, d))(mx, dx)  # fresh functions: a cached trace counts none
    stock, made[:] = len(made), []
    jax.make_jaxpr(lambda m, d: newton.step(m, d))(mx, dx)
    assert (stock, len(made)) == ((3, 2) if warmstart else (1, 1))


@pytest.mark.parametrize(
    "field, value, words",
    [
        ("solver", mujoco.mjtSolver.mjSOL_CG, "not Newton"),
        ("integrator", mujoco.mjtIntegrator.mjINT_RK4, "integrator"),
    ],
)
def test_unsupported_model_falls_back_to_mjx_step(scene, monkeypatch, field, value, words):
    monkeypatch.setattr(newton, "_warned", set())
    m = copy.deepcopy(scene.mj_model)
    setattr(m.opt, field, int(value))
    mx = mjx.put_model(m)
    dx = mjx.make_data(mx)
    assert words in newton.unsupported_reason(mx)
    with pytest.warns(UserWarning, match=f"falls back to mjx.step: .*{words}"):
        got = jax.make_jaxpr(newton.step)(mx, dx)
    want = jax.make_jaxpr(mjx.step)(mx, dx)
    assert _count(got.jaxpr, "cholesky") == _count(want.jaxpr, "cholesky")
    assert len(got.jaxpr.eqns) == len(want.jaxpr.eqns)


def test_solve_refuses_a_cg_model(scene):
    m = copy.deepcopy(scene.mj_model)
    m.opt.solver = int(mujoco.mjtSolver.mjSOL_CG)
    mx = mjx.put_model(m)
    with pytest.raises(ValueError, match="only Newton is covered"):
        newton.solve(mx, mjx.make_data(mx))


def test_an_unchecked_mjx_version_falls_back_to_mjx_step(scene, monkeypatch):
    mx = mjx.put_model(scene.mj_model)
    assert newton.unsupported_reason(mx) is None  # the installed pair is one this solver was checked on
    assert "not one this solver was checked on" in newton.unsupported_reason(mx, mjx_version="4.3.0")
    monkeypatch.setattr(newton, "_warned", set())
    monkeypatch.setattr(newton, "_installed_mjx_version", lambda: "9.9.9")
    with pytest.warns(UserWarning, match="falls back to mjx.step: mujoco-mjx 9.9.9"):
        # a fresh function: make_jaxpr caches traces by function and shapes, so newton.step itself, traced
        # by an earlier test on this model, would not run its Python (and its version check) again
        got = jax.make_jaxpr(lambda m, d: newton.step(m, d))(mx, mjx.make_data(mx))
    assert len(got.jaxpr.eqns) == len(jax.make_jaxpr(mjx.step)(mx, mjx.make_data(mx)).jaxpr.eqns)


def test_a_model_with_capstan_bends_falls_back_to_mjx_step(scene):
    mx = mjx.put_model(scene.mj_model)
    if not hasattr(mx._impl, "ncap"):
        pytest.fail("this mujoco-mjx has no capstan tendons; the check reads Model._impl.ncap (mujoco-mjx 4.2)")
    with_bends = mx.tree_replace({"_impl.ncap": 2})
    assert "capstan" in newton.unsupported_reason(with_bends)
