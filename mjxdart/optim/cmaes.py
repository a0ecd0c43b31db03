"""CMA-ES in JAX: pure ask/tell on an explicit state, vmappable over independent problems.

(mu/mu_w, lambda)-CMA-ES with cumulative step-size adaptation, rank-one and rank-mu covariance
updates, after N. Hansen, "The CMA Evolution Strategy: A Tutorial" (arXiv:1604.00772), equations
and default constants of its Table 1. Everything is a pure function of (state, key); jit and
`jax.vmap` over a leading axis of states (one per target) work as for any JAX function. Fitness is
minimised; non-finite fitness counts as +inf (ranked last).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np


@dataclasses.dataclass(frozen=True)
class CMAConfig:
    """Static strategy constants for dimension n and population lambda (Hansen's defaults)."""

    n: int
    popsize: int
    mu: int
    weights: np.ndarray
    mueff: float
    cc: float
    cs: float
    c1: float
    cmu: float
    damps: float
    chi_n: float

    @staticmethod
    def default(n: int, popsize: int | None = None) -> CMAConfig:
        lam = popsize or 4 + int(3 * np.log(n))
        mu = lam // 2
        w = np.log(mu + 0.5) - np.log(np.arange(1, mu + 1))
        w = w / w.sum()
        mueff = 1.0 / np.sum(w**2)
        cc = (4 + mueff / n) / (n + 4 + 2 * mueff / n)
        cs = (mueff + 2) / (n + mueff + 5)
        c1 = 2 / ((n + 1.3) ** 2 + mueff)
        cmu = min(1 - c1, 2 * (mueff - 2 + 1 / mueff) / ((n + 2) ** 2 + mueff))
        damps = 1 + 2 * max(0.0, np.sqrt((mueff - 1) / (n + 1)) - 1) + cs
        chi_n = np.sqrt(n) * (1 - 1 / (4 * n) + 1 / (21 * n**2))
        return CMAConfig(n, lam, mu, w, float(mueff), float(cc), float(cs), float(c1), float(cmu), float(damps),
                         float(chi_n))  # fmt: skip


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class CMAState:
    """Search state (add a leading axis to batch problems).

    Attributes:
      mean: (n,) distribution mean.  sigma: step size.  C: (n, n) covariance.
      p_c, p_s: (n,) evolution paths.  generation: int32.
      best_x: (n,) best point seen.  best_f: its fitness.
    """

    mean: jax.Array
    sigma: jax.Array
    C: jax.Array
    p_c: jax.Array
    p_s: jax.Array
    generation: jax.Array
    best_x: jax.Array
    best_f: jax.Array


def init(mean: jax.Array, sigma: float | jax.Array) -> CMAState:
    """Initial state around `mean` (n,) with step size `sigma` and identity covariance."""
    n = mean.shape[-1]
    return CMAState(
        mean=mean,
        sigma=jnp.asarray(sigma, mean.dtype),
        C=jnp.eye(n, dtype=mean.dtype),
        p_c=jnp.zeros(n, mean.dtype),
        p_s=jnp.zeros(n, mean.dtype),
        generation=jnp.zeros((), jnp.int32),
        best_x=mean,
        best_f=jnp.asarray(jnp.inf, mean.dtype),
    )


def _eig(C: jax.Array) -> tuple[jax.Array, jax.Array]:
    C = 0.5 * (C + C.T)
    d2, B = jnp.linalg.eigh(C)
    return jnp.sqrt(jnp.maximum(d2, 1e-20)), B


def ask(cfg: CMAConfig, state: CMAState, key: jax.Array) -> jax.Array:
    """(popsize, n) candidates x = m + sigma B D z, z ~ N(0, I)."""
    D, B = _eig(state.C)
    z = jax.random.normal(key, (cfg.popsize, cfg.n), state.mean.dtype)
    return state.mean + state.sigma * (z * D) @ B.T


def tell(cfg: CMAConfig, state: CMAState, x: jax.Array, fitness: jax.Array) -> CMAState:
    """Updates the state from candidates x (popsize, n) and their fitness (popsize,)."""
    f = jnp.where(jnp.isfinite(fitness), fitness, jnp.inf)
    order = jnp.argsort(f)
    w = jnp.asarray(cfg.weights, x.dtype)
    xs = x[order[: cfg.mu]]
    old = state.mean
    mean = w @ xs
    D, B = _eig(state.C)
    y = (mean - old) / state.sigma
    C_inv_sqrt = B @ jnp.diag(1.0 / D) @ B.T
    p_s = (1 - cfg.cs) * state.p_s + np.sqrt(cfg.cs * (2 - cfg.cs) * cfg.mueff) * (C_inv_sqrt @ y)
    gen = state.generation + 1
    norm_ps = jnp.linalg.norm(p_s)
    h_sig = norm_ps / jnp.sqrt(1 - (1 - cfg.cs) ** (2 * gen)) / cfg.chi_n < 1.4 + 2 / (cfg.n + 1)
    p_c = (1 - cfg.cc) * state.p_c + h_sig * np.sqrt(cfg.cc * (2 - cfg.cc) * cfg.mueff) * y
    ys = (xs - old) / state.sigma
    rank_mu = (ys * w[:, None]).T @ ys
    delta = (1 - h_sig) * cfg.cc * (2 - cfg.cc)
    C = (1 - cfg.c1 - cfg.cmu) * state.C + cfg.c1 * (jnp.outer(p_c, p_c) + delta * state.C) + cfg.cmu * rank_mu
    sigma = state.sigma * jnp.exp((cfg.cs / cfg.damps) * (norm_ps / cfg.chi_n - 1))
    i = order[0]
    better = f[i] < state.best_f
    return CMAState(
        mean=mean,
        sigma=sigma,
        C=0.5 * (C + C.T),
        p_c=p_c,
        p_s=p_s,
        generation=gen,
        best_x=jnp.where(better, x[i], state.best_x),
        best_f=jnp.where(better, f[i], state.best_f),
    )


def minimize(cfg: CMAConfig, fun, key: jax.Array, mean: jax.Array, sigma: float, generations: int) -> CMAState:
    """Runs `generations` of ask/evaluate/tell with a vectorised `fun` ((popsize, n) -> (popsize,))."""

    def step(state, k):
        x = ask(cfg, state, k)
        return tell(cfg, state, x, fun(x)), None

    state, _ = jax.lax.scan(step, init(mean, sigma), jax.random.split(key, generations))
    return state
