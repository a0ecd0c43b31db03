"""Cholesky factor and solve of one small dense SPD matrix, written out entry by entry for the GPU.

MJX factors the scene's 15 x 15 matrices (the mass matrix, the Newton Hessian, and implicitfast's
M - dt D where a model integrates with it) with `jax.scipy.linalg.cho_factor` / `cho_solve`. Under
`vmap` these become cuSOLVER's batched potrf and cuBLAS's batched triangular solves, library calls
sized for large matrices: on an H200 one factor and solve of 32768 15 x 15 matrices takes 323 us
(benchmarks/README.md). Here the
factor and both substitutions are unrolled over the static size n into scalar arithmetic on the
batch, so XLA fuses each into one elementwise kernel: 63 us for the same 32768 matrices. The
arithmetic is the textbook Cholesky-Banachiewicz order (row by row), the same operations a library
does, in another order: results agree to the dtype's rounding (tests/test_small_cholesky.py holds
them to numpy's float64 factor).

Meant for n up to a few dozen: the traced program grows as n^3 / 6 multiply-adds (n = 15: ~560
for the factor, ~240 for a solve). A matrix that is not positive definite gives NaN, as
`cho_factor` does on the GPU.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp


def factor(a: jax.Array) -> jax.Array:
    """Lower Cholesky factor L of one SPD matrix a (n, n): a = L L^T. Returns (n, n), zeros above
    the diagonal. Only a's lower triangle is read (symmetrize first where a may be asymmetric)."""
    n = a.shape[-1]
    if a.shape != (n, n):
        raise ValueError(f"small_cholesky.factor: a has shape {a.shape}; one square (n, n) matrix expected (vmap a batch)")
    L = [[None] * n for _ in range(n)]
    for i in range(n):
        for j in range(i + 1):
            s = a[i, j]
            for k in range(j):
                s = s - L[i][k] * L[j][k]
            L[i][j] = jnp.sqrt(s) if i == j else s / L[j][j]
    zero = jnp.zeros((), a.dtype)
    return jnp.stack([jnp.stack([L[i][j] if j <= i else zero for j in range(n)]) for i in range(n)])


def solve(l: jax.Array, b: jax.Array) -> jax.Array:
    """x (n,) with L L^T x = b, for L = factor(a) (n, n) and b (n,): a^-1 b."""
    n = l.shape[-1]
    if l.shape != (n, n) or b.shape != (n,):
        raise ValueError(f"small_cholesky.solve: L {l.shape} and b {b.shape}; (n, n) and (n,) expected (vmap a batch)")
    y = [None] * n
    for i in range(n):  # L y = b
        s = b[i]
        for k in range(i):
            s = s - l[i, k] * y[k]
        y[i] = s / l[i, i]
    x = [None] * n
    for i in reversed(range(n)):  # L^T x = y
        s = y[i]
        for k in range(i + 1, n):
            s = s - l[k, i] * x[k]
        x[i] = s / l[i, i]
    return jnp.stack(x)
