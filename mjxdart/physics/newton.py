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

What it needs of MJX: the JAX implementation, the Newton solver, no sensors and no capstan tendons
(mujoco-mjx 4.2 refreshes their reference tension before the solve, which this one does not); the
integrator must be Euler or implicitfast. It also uses the solver module's internals (`Context`,
`_update_constraint`, `_update_gradient`, `_linesearch`, `_rescale`), so it runs only on the
mujoco-mjx versions in CHECKED_MJX_VERSIONS, where tests/test_newton.py held `step` to `mjx.step` in
float64. `step` falls back to `mjx.step`, with one warning naming the reason, on any other version,
where a name is missing or where the model is not covered, so such a model or MJX version still
steps as MJX does.
"""

from __future__ import annotations

import importlib.metadata
import warnings

import jax
import jax.numpy as jnp
from mujoco import mjx
from mujoco.mjx._src import solver as _mjx_solver

CHECKED_MJX_VERSIONS = ("3.17.0", "4.2.0")  # where tests/test_newton.py held `step` to `mjx.step`
_INTERNALS = ("Context", "_update_constraint", "_update_gradient", "_linesearch", "_rescale")
_warned: set[str] = set()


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
    missing = [n for n in _INTERNALS if not hasattr(_mjx_solver, n)]
    if missing:
        return f"this mujoco-mjx lacks the solver internals {missing}"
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


def solve(m: mjx.Model, d: mjx.Data) -> mjx.Data:
    """`mjx.solve` for a Newton-solver model (unsupported_reason(m) is None), with the Newton
    direction formed at the start of each iteration that runs. Returns d with qacc,
    qfrc_constraint and the constraint forces set. Shapes are mjx.Data's (one lane; vmap for a
    batch)."""
    if m.opt.solver != mjx.SolverType.NEWTON:  # the CG direction also reads the previous gradient
        raise ValueError(f"newton.solve: opt.solver is {m.opt.solver!r}; only Newton is covered (use mjx.solve)")
    S = _mjx_solver

    def gradient(ctx):  # the master cost's gradient at ctx.qacc (MJX's _update_gradient, no Hessian)
        return ctx.replace(grad=ctx.Ma - d.qfrc_smooth - ctx.qfrc_constraint)

    def running(ctx) -> jax.Array:
        improvement = S._rescale(m, d, ctx.prev_cost - ctx.cost)
        grad_norm = S._rescale(m, d, jnp.linalg.norm(ctx.grad))
        stop = (ctx.solver_niter >= m.opt.iterations) | (improvement < m.opt.tolerance) | (grad_norm < m.opt.tolerance)
        return ~stop

    def iteration(ctx):
        ctx = S._update_gradient(m, d, ctx)  # Hessian and its factor at this point: Mgrad = H^-1 grad
        ctx = S._linesearch(m, d, ctx.replace(search=-ctx.Mgrad))
        ctx = S._update_constraint(m, d, ctx)
        return gradient(ctx).replace(solver_niter=ctx.solver_niter + 1)

    # MJX's warm start: start from the cheaper of qacc_warmstart and qacc_smooth. MJX builds both
    # contexts, compares their costs and then builds a third at the chosen qacc; a context is a
    # function of qacc alone here (d's other fields are shared), so the chosen one is kept instead.
    ctx = S.Context.create(m, d.replace(qacc=d.qacc_smooth), grad=False)
    if not m.opt.disableflags & mjx.DisableBit.WARMSTART:
        warm = S.Context.create(m, d.replace(qacc=d.qacc_warmstart), grad=False)
        use_warm = warm.cost < ctx.cost
        ctx = jax.tree.map(lambda w, s: jnp.where(use_warm, w, s), warm, ctx)
    d = d.replace(qacc=ctx.qacc)
    ctx = gradient(ctx)
    ctx = jax.lax.while_loop(running, iteration, ctx)
    return d.tree_replace({"qfrc_constraint": ctx.qfrc_constraint, "qacc": ctx.qacc, "_impl.efc_force": ctx.efc_force})


def forward(m: mjx.Model, d: mjx.Data) -> mjx.Data:
    """`mjx.forward` with `solve` (a supported model: unsupported_reason(m) is None)."""
    d = mjx.fwd_position(m, d)
    d = mjx.fwd_velocity(m, d)
    d = mjx.fwd_actuation(m, d)
    d = mjx.fwd_acceleration(m, d)
    if d._impl.efc_J.size == 0:
        return d.replace(qacc=d.qacc_smooth)
    return solve(m, d)


def step(m: mjx.Model, d: mjx.Data) -> mjx.Data:
    """One `mjx.step` of model m from d, with the lazily formed Newton direction; `mjx.step` itself
    (one warning per reason) where unsupported_reason(m) names one."""
    reason = unsupported_reason(m)
    if reason is not None:
        if reason not in _warned:
            _warned.add(reason)
            warnings.warn(f"mjxdart.physics.newton.step falls back to mjx.step: {reason}", stacklevel=2)
        return mjx.step(m, d)
    d = forward(m, d)
    return mjx.implicit(m, d) if m.opt.integrator == mjx.IntegratorType.IMPLICITFAST else mjx.euler(m, d)
