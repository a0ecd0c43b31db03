"""mjxdart.physics.small_cholesky against numpy's float64 Cholesky and solve."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjxdart.physics import small_cholesky


def _spd(rng, n: int, cond: float) -> np.ndarray:
    """A random SPD (n, n) matrix with condition number ~cond (a mass matrix with armature spans ~1e4)."""
    q, _ = np.linalg.qr(rng.normal(size=(n, n)))
    return (q * np.geomspace(1.0, 1.0 / cond, n)) @ q.T


@pytest.mark.parametrize("n, cond", [(1, 1.0), (3, 10.0), (15, 1e4), (15, 1e8)])
def test_factor_and_solve_match_numpy_in_float64(n, cond):
    rng = np.random.default_rng(n)
    a = _spd(rng, n, cond)
    b = rng.normal(size=n)
    with jax.enable_x64(True):
        L = np.asarray(jax.jit(small_cholesky.factor)(jnp.asarray(a)))
        x = np.asarray(jax.jit(small_cholesky.solve)(jnp.asarray(L), jnp.asarray(b)))
    np.testing.assert_allclose(L, np.linalg.cholesky(a), rtol=0, atol=1e-12 * np.sqrt(np.abs(a).max()))
    assert np.all(np.triu(L, 1) == 0)
    want = np.linalg.solve(a, b)
    assert np.linalg.norm(x - want) <= 1e-15 * cond * 10 * np.linalg.norm(want)


def test_batched_float32_matches_the_library_factor():
    """vmapped over a batch in float32, as the throw program runs it: x agrees with
    jax.scipy.linalg.cho_solve to float32 rounding."""
    rng = np.random.default_rng(0)
    a = np.stack([_spd(rng, 15, 1e3) for _ in range(64)]).astype(np.float32)
    b = rng.normal(size=(64, 15)).astype(np.float32)
    got = jax.jit(jax.vmap(lambda a, b: small_cholesky.solve(small_cholesky.factor(a), b)))(a, b)
    want = jax.vmap(lambda a, b: jax.scipy.linalg.cho_solve(jax.scipy.linalg.cho_factor(a), b))(a, b)
    scale = np.max(np.abs(np.asarray(want)), axis=1)
    assert np.all(np.max(np.abs(np.asarray(got - want)), axis=1) < 1e-3 * scale)


def test_only_the_lower_triangle_is_read():
    rng = np.random.default_rng(1)
    a = _spd(rng, 6, 10.0)
    junk = a + np.triu(rng.normal(size=(6, 6)), 1)
    with jax.enable_x64(True):
        np.testing.assert_array_equal(np.asarray(small_cholesky.factor(jnp.asarray(junk))), np.asarray(small_cholesky.factor(jnp.asarray(a))))


def test_an_indefinite_matrix_gives_nan_not_a_wrong_answer():
    a = np.diag([1.0, -1.0, 2.0])
    assert np.isnan(np.asarray(small_cholesky.factor(jnp.asarray(a)))).any()


def test_wrong_shapes_are_refused_with_the_shapes_named():
    with pytest.raises(ValueError, match=r"\(2, 3\)"):
        small_cholesky.factor(jnp.zeros((2, 3)))
    with pytest.raises(ValueError, match=r"b \(4,\)"):
        small_cholesky.solve(jnp.eye(3), jnp.zeros(4))
