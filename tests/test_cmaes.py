"""CMA-ES on standard functions, against pycma on the same problem, batched over targets, and on Eq. (2)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjxdart.optim import cmaes


def sphere(x):
    return jnp.sum(x**2, axis=-1)


def rosenbrock(x):
    return jnp.sum(100 * (x[..., 1:] - x[..., :-1] ** 2) ** 2 + (1 - x[..., :-1]) ** 2, axis=-1)


def test_sphere_converges():
    cfg = cmaes.CMAConfig.default(10)
    with jax.enable_x64(True):
        s = jax.jit(lambda k: cmaes.minimize(cfg, sphere, k, jnp.full(10, 3.0), 1.0, 400))(jax.random.PRNGKey(0))
        assert float(s.best_f) < 1e-12


def test_rosenbrock_converges_like_pycma():
    """Evaluations to reach f < 1e-8 on 6-D Rosenbrock: mjxdart vs pycma, medians over 5 seeds, same x0/sigma."""
    cma = pytest.importorskip("cma", reason="pycma is a test dependency")
    n, x0, sigma0 = 6, np.zeros(6), 0.5
    cfg = cmaes.CMAConfig.default(n)

    @jax.jit
    def run(key):
        def step(state, k):
            x = cmaes.ask(cfg, state, k)
            return cmaes.tell(cfg, state, x, rosenbrock(x)), state.best_f

        _, best = jax.lax.scan(step, cmaes.init(jnp.asarray(x0), sigma0), jax.random.split(key, 1500))
        return best

    ours, ref = [], []
    with jax.enable_x64(True):
        for seed in range(5):
            best = np.asarray(run(jax.random.PRNGKey(seed)))
            hit = np.nonzero(best < 1e-8)[0]
            assert len(hit), f"seed {seed}: mjxdart CMA-ES did not reach 1e-8 in 1500 generations"
            ours.append((hit[0] + 1) * cfg.popsize)
            es = cma.CMAEvolutionStrategy(x0, sigma0, {"seed": seed + 1, "verbose": -9, "ftarget": 1e-8,
                                                         "popsize": cfg.popsize, "maxfevals": 1e5})  # fmt: skip
            es.optimize(lambda x: float(rosenbrock(np.asarray(x))))
            assert es.result.fbest < 1e-8
            ref.append(es.result.evaluations)
    print(f"evaluations to 1e-8: mjxdart {np.median(ours):.0f}, pycma {np.median(ref):.0f}")
    assert np.median(ours) <= 1.5 * np.median(ref)


def test_vmap_over_targets():
    cfg = cmaes.CMAConfig.default(4)
    centres = jnp.array([[1.0, 2.0, 3.0, 4.0], [-1.0, 0.5, 0.0, 2.0], [3.0, -3.0, 1.0, 0.0]])

    def solve(c, k):
        return cmaes.minimize(cfg, lambda x: jnp.sum((x - c) ** 2, axis=-1), k, jnp.zeros(4), 1.0, 200).best_x

    with jax.enable_x64(True):
        xs = jax.jit(jax.vmap(solve))(centres, jax.random.split(jax.random.PRNGKey(0), 3))
        np.testing.assert_allclose(xs, centres, atol=1e-5)


def test_nonfinite_fitness_is_ranked_last():
    cfg = cmaes.CMAConfig.default(3)
    fun = lambda x: jnp.where(x[..., 0] > 2.0, jnp.nan, jnp.sum((x - 1.0) ** 2, axis=-1))  # noqa: E731
    with jax.enable_x64(True):
        s = cmaes.minimize(cfg, fun, jax.random.PRNGKey(1), jnp.zeros(3), 1.0, 150)
        assert np.isfinite(float(s.best_f)) and float(s.best_f) < 1e-8
