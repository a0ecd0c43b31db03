"""MJX's Newton constraint solver with each iteration's Newton direction computed only when that
iteration runs, and the full-scene step that uses it.

`mujoco.mjx.solve` (mjx/_src/solver.py) ends every Newton iteration by preparing the next one's
direction: the Hessian H = M + J^T diag(D * active) J, its Cholesky factor, and H^-1 grad. After
the last iteration that direction is never used. So a step that needs n iterations factors n + 1
Hessians, and a step that needs one (the held dart, every lane of a batch) factors two. Under `vmap`
that last factorization is paid by the whole batch every step.

Here an iteration begins by factoring the Hessian at the current point and ends with the gradient
alone, which is all the stopping test reads. The iterates, the warm start, the stopping test
(cost improvement or gradient norm below `opt.tolerance`, rescaled by tr M) and the cap
`opt.iterations` are MJX's, so the results are MJX's. The same operations are fused differently,
so they can differ in float rounding, and the default plan's release amplifies rounding: on the
GPU two runs of one MJX executable already put 28 % of its perturbed throws more than 1 mm apart
(docs/history-benchmarks-1ms.md).

The warm start also builds one constraint context fewer: MJX builds the contexts at qacc_warmstart
and qacc_smooth, compares their costs and builds a third at the cheaper one's qacc; `solve` keeps
the cheaper one (the same values: a context is a function of qacc here).

Against `mjx.step` on an H200 (default plan, 32768 lanes): whole throws +12 %, a 100-step held-dart
scan +12-14 % (the runs: docs/history-benchmarks-1ms.md; current rows: benchmarks/results.csv).

On a GPU every dense factorization of the step (the mass matrix, each iteration's Hessian and,
under implicitfast, M - dt D; the scene's Euler with eulerdamp off has none) is
`mjxdart.physics.small_cholesky`'s, written out entry by entry, instead of
`jax.scipy.linalg.cho_factor` / `cho_solve`: under `vmap` those are batched library calls that
cost 5x more for 15 x 15 matrices (small_cholesky's docstring; whole throws 1.15x on an H200). So
`forward` runs MJX's position stages itself, in `mjx.fwd_position`'s order, with this factor in
place of `smooth.factor_m`. On the CPU the library's factorizations stay (`factorization="auto"`):
there the written-out code gains nothing measurable for a search's lanes and its compile made the
2-core test suite 14 -> 18 min.

What it needs of MJX: the JAX implementation, the Newton solver, no sensors and no capstan tendons
(mujoco-mjx 4.2 refreshes their reference tension before the solve, which this one does not); the
integrator must be Euler or implicitfast. small_cholesky serves pyramidal cones and a dense mass
matrix only; other models keep the library's factorizations. It also uses the internals of MJX's
solver (`Context`, `_update_constraint`, `_update_gradient`, `_linesearch`, `_rescale`) and of its
forward pass (`fwd_position`'s stages, `_advance`), so it runs only on the mujoco-mjx versions in
CHECKED_MJX_VERSIONS, where tests/test_newton.py held `step` to `mjx.step` in float64. `step` falls
back to `mjx.step`, with one warning naming the reason, on any other version, where a name is
missing or where the model is not covered, so such a model or MJX version still steps as MJX does.
"""

from __future__ import annotations

import importlib.metadata
import warnings

import jax
import jax.numpy as jnp
from mujoco import mjx
from mujoco.mjx._src import collision_driver as _mjx_collision
from mujoco.mjx._src import constraint as _mjx_constraint
from mujoco.mjx._src import derivative as _mjx_derivative
from mujoco.mjx._src import forward as _mjx_forward
from mujoco.mjx._src import smooth as _mjx_smooth
from mujoco.mjx._src import solver as _mjx_solver
from mujoco.mjx._src import support as _mjx_support

from mjxdart.physics import chain_kinematics, small_cholesky
from mjxdart.runtime import straggler_loop

# where tests/test_newton.py held `step` to `mjx.step` (3.17.0 too, before the factorizations were
# small_cholesky's; the project pins 4.2 since, so 3.17 was not checked again)
CHECKED_MJX_VERSIONS = ("4.2.0",)
_INTERNALS = {
    _mjx_solver: ("Context", "_update_constraint", "_update_gradient", "_linesearch", "_rescale"),
    _mjx_smooth: ("kinematics", "com_pos", "camlight", "tendon", "crb", "tendon_armature", "transmission"),
    _mjx_collision: ("collision",),
    _mjx_constraint: ("make_constraint",),
    _mjx_forward: ("_advance",),
    _mjx_derivative: ("deriv_smooth_vel",),
    _mjx_support: ("xfrc_accumulate", "is_sparse"),
}
_warned: set[str] = set()
FACTORIZATIONS = ("auto", "small", "library")  # auto: small on a GPU, the library's elsewhere
KINEMATICS = ("mjx", "chain")  # mjx.kinematics, or mjxdart.physics.chain_kinematics (not measured on a GPU yet)


def _written_out(m: mjx.Model, factorization: str) -> bool:
    """Whether this trace of model m factors with small_cholesky (factorization: one of
    FACTORIZATIONS). Elliptic cones (their Hessian blocks) and a sparse mass matrix keep the
    library's factorizations whatever is asked: small_cholesky covers dense, pyramidal models only."""
    if factorization not in FACTORIZATIONS:
        raise ValueError(f"newton: factorization {factorization!r}, allowed {', '.join(FACTORIZATIONS)}")
    if m.opt.cone != mjx.ConeType.PYRAMIDAL or _mjx_support.is_sparse(m):
        return False
    return factorization == "small" or (factorization == "auto" and jax.default_backend() == "gpu")


def _installed_mjx_version() -> str:
    try:
        return importlib.metadata.version("mujoco-mjx")
    except importlib.metadata.PackageNotFoundError:
        return "unknown"


def unsupported_reason(m: mjx.Model, mjx_version: str | None = None) -> str | None:
    """Why `step` must fall back to `mjx.step` for model m, or None when it need not. mjx_version:
    the mujoco-mjx version to judge (default: the installed one)."""
    version = mjx_version or _installed_mjx_version()
    if version not in CHECKED_MJX_VERSIONS:
        return f"mujoco-mjx {version} is not one this solver was checked on ({', '.join(CHECKED_MJX_VERSIONS)})"
    missing = [f"{mod.__name__.rsplit('.', 1)[-1]}.{n}" for mod, names in _INTERNALS.items() for n in names if not hasattr(mod, n)]
    if missing:
        return f"this mujoco-mjx lacks the internals {missing}"
    if m.impl != mjx.Impl.JAX:
        return f"impl is {m.impl}, not mjx.Impl.JAX"
    if m.opt.solver != mjx.SolverType.NEWTON:
        return f"opt.solver is {m.opt.solver!r}, not Newton (CG's direction reads the previous gradient)"
    if m.opt.integrator not in (mjx.IntegratorType.EULER, mjx.IntegratorType.IMPLICITFAST):
        return f"opt.integrator is {m.opt.integrator!r}, not Euler or implicitfast"
    if m.nsensor:
        return f"the model has {m.nsensor} sensors (this forward pass computes none)"
    ncap = int(getattr(getattr(m, "_impl", None), "ncap", 0) or 0)
    if ncap:
        return f"the model has {ncap} capstan tendon bends (their reference tension is refreshed in mjx.solve only)"
    return None


def solve(m: mjx.Model, d: mjx.Data, factorization: str = "auto",
          stragglers: straggler_loop.StragglerPolicy | None = None) -> mjx.Data:  # fmt: skip
    """`mjx.solve` for a Newton-solver model (unsupported_reason(m) is None), with the Newton
    direction formed at the start of each iteration that runs. Returns d with qacc,
    qfrc_constraint and the constraint forces set. Shapes are mjx.Data's (one lane; vmap for a
    batch). factorization: one of FACTORIZATIONS (the Hessian's factor). stragglers: how a vmapped
    batch runs the iterations (`mjxdart.runtime.straggler_loop`: the whole batch together for the
    first few, then the lanes still running gathered into smaller batches; each lane's iterates are
    the same); None: the whole batch in lockstep until its slowest lane stops."""
    small = _written_out(m, factorization)
    if m.opt.solver != mjx.SolverType.NEWTON:  # the CG direction also reads the previous gradient
        raise ValueError(f"newton.solve: opt.solver is {m.opt.solver!r}; only Newton is covered (use mjx.solve)")
    S = _mjx_solver

    def gradient(d, ctx):  # the master cost's gradient at ctx.qacc (MJX's _update_gradient, no Hessian)
        return ctx.replace(grad=ctx.Ma - d.qfrc_smooth - ctx.qfrc_constraint)

    def running(md, ctx) -> jax.Array:
        m, d = md
        improvement = S._rescale(m, d, ctx.prev_cost - ctx.cost)
        grad_norm = S._rescale(m, d, jnp.linalg.norm(ctx.grad))
        stop = (ctx.solver_niter >= m.opt.iterations) | (improvement < m.opt.tolerance) | (grad_norm < m.opt.tolerance)
        return ~stop

    def direction(d, ctx):  # MJX's _update_gradient for pyramidal cones: H = M + J^T diag(D active) J, H^-1 grad
        J = d._impl.efc_J
        h = d._impl.M + (J.T * d._impl.efc_D * ctx.active) @ J
        h = (h + h.T) * 0.5
        return ctx.replace(Mgrad=small_cholesky.solve(small_cholesky.factor(h), ctx.grad))

    def iteration(md, ctx):
        m, d = md
        # the Hessian and its factor at this point (grad is this point's already)
        ctx = direction(d, ctx) if small else S._update_gradient(m, d, ctx)
        ctx = S._linesearch(m, d, ctx.replace(search=-ctx.Mgrad))
        ctx = S._update_constraint(m, d, ctx)
        return gradient(d, ctx).replace(solver_niter=ctx.solver_niter + 1)

    # MJX's warm start: start from the cheaper of qacc_warmstart and qacc_smooth. MJX builds both
    # contexts, compares their costs and then builds a third at the chosen qacc; a context is a
    # function of qacc alone here (d's other fields are shared), so the chosen one is kept instead.
    ctx = S.Context.create(m, d.replace(qacc=d.qacc_smooth), grad=False)
    if not m.opt.disableflags & mjx.DisableBit.WARMSTART:
        warm = S.Context.create(m, d.replace(qacc=d.qacc_warmstart), grad=False)
        use_warm = warm.cost < ctx.cost
        ctx = jax.tree.map(lambda w, s: jnp.where(use_warm, w, s), warm, ctx)
    d = d.replace(qacc=ctx.qacc)
    ctx = straggler_loop.while_loop(running, iteration, gradient(d, ctx), (m, d), stragglers)
    return d.tree_replace({"qfrc_constraint": ctx.qfrc_constraint, "qacc": ctx.qacc, "_impl.efc_force": ctx.efc_force})


def _mass_factor(d: mjx.Data) -> jax.Array:
    """The lower Cholesky factor L (nv, nv) of the dense mass matrix, from the upper factor U = L^T
    that `_position` leaves in d._impl.qLD (MJX's dense convention: cho_factor(M, lower=False))."""
    return d._impl.qLD.T


def _position(m: mjx.Model, d: mjx.Data, small: bool = True, kinematics: str = "mjx") -> mjx.Data:
    """`mjx.fwd_position`'s stages in its order, the mass matrix factored by small_cholesky (small)
    or the library's, the kinematics MJX's or chain_kinematics' (one of KINEMATICS)."""
    sm = _mjx_smooth
    kin = chain_kinematics.kinematics if kinematics == "chain" else sm.kinematics
    d = sm.tendon(m, sm.camlight(m, sm.com_pos(m, kin(m, d))))
    d = sm.tendon_armature(m, sm.crb(m, d))
    if small:  # cho_factor(M, lower=False) reads M's upper triangle: factor M^T's lower one, the same entries
        d = d.tree_replace({"_impl.qLD": small_cholesky.factor(d._impl.M.T).T})
    else:
        d = sm.factor_m(m, d)
    d = _mjx_constraint.make_constraint(m, _mjx_collision.collision(m, d))
    return sm.transmission(m, d)


def _acceleration(m: mjx.Model, d: mjx.Data) -> mjx.Data:
    """`mjx.fwd_acceleration`: qfrc_smooth and qacc_smooth = M^-1 qfrc_smooth."""
    qfrc_applied = d.qfrc_applied + _mjx_support.xfrc_accumulate(m, d)
    qfrc_smooth = d.qfrc_passive - d.qfrc_bias + d.qfrc_actuator + qfrc_applied
    return d.replace(qfrc_smooth=qfrc_smooth, qacc_smooth=small_cholesky.solve(_mass_factor(d), qfrc_smooth))


def _implicit(m: mjx.Model, d: mjx.Data) -> mjx.Data:
    """`mjx.implicit` (implicitfast's velocity step): qacc = (M - dt D)^-1 (qfrc_smooth + qfrc_constraint)."""
    qderiv = _mjx_derivative.deriv_smooth_vel(m, d)
    qacc = d.qacc
    if qderiv is not None:
        qm = d._impl.M - m.opt.timestep * qderiv
        qacc = small_cholesky.solve(small_cholesky.factor(qm.T), d.qfrc_smooth + d.qfrc_constraint)
    return _mjx_forward._advance(m, d, d.act_dot, qacc)


def forward(m: mjx.Model, d: mjx.Data, factorization: str = "auto",
            stragglers: straggler_loop.StragglerPolicy | None = None, kinematics: str = "mjx") -> mjx.Data:  # fmt: skip
    """`mjx.forward` with `solve` (a supported model: unsupported_reason(m) is None), factoring
    with small_cholesky or the library's as `factorization` (one of FACTORIZATIONS) says, the
    solve's batch run as `stragglers` says (`solve`), the kinematics as `kinematics` (one of
    KINEMATICS) says."""
    small = _written_out(m, factorization)
    if kinematics not in KINEMATICS:
        raise ValueError(f"newton: kinematics {kinematics!r}, allowed {', '.join(KINEMATICS)}")
    if kinematics == "chain" and (reason := chain_kinematics.supported(m)):
        raise ValueError(f"newton: kinematics 'chain' does not cover this model: {reason}")
    d = _position(m, d, small, kinematics) if small or kinematics == "chain" else mjx.fwd_position(m, d)
    d = mjx.fwd_velocity(m, d)
    d = mjx.fwd_actuation(m, d)
    d = _acceleration(m, d) if small else mjx.fwd_acceleration(m, d)
    if d._impl.efc_J.size == 0:
        return d.replace(qacc=d.qacc_smooth)
    return solve(m, d, "small" if small else "library", stragglers)


def step(m: mjx.Model, d: mjx.Data, factorization: str = "auto",
         stragglers: straggler_loop.StragglerPolicy | None = None, kinematics: str = "mjx") -> mjx.Data:  # fmt: skip
    """One `mjx.step` of model m from d, with the lazily formed Newton direction; `mjx.step` itself
    (one warning per reason) where unsupported_reason(m) names one. factorization: one of
    FACTORIZATIONS ("auto": small_cholesky on a GPU, the library's elsewhere). stragglers: how a
    vmapped batch runs the solve's iterations (`solve`; None: in lockstep). kinematics: one of
    KINEMATICS ("chain": mjxdart.physics.chain_kinematics, not yet measured on a GPU)."""
    small = _written_out(m, factorization)
    reason = unsupported_reason(m)
    if reason is not None:
        if reason not in _warned:
            _warned.add(reason)
            warnings.warn(f"mjxdart.physics.newton.step falls back to mjx.step: {reason}", stacklevel=2)
        return mjx.step(m, d)
    d = forward(m, d, "small" if small else "library", stragglers, kinematics)
    if m.opt.integrator != mjx.IntegratorType.IMPLICITFAST:
        return mjx.euler(m, d)
    return _implicit(m, d) if small else mjx.implicit(m, d)
