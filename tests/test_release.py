"""Release NLP against a reference optimiser (SciPy SLSQP) from the same starts, and the flight
predictor's gradients against central finite differences."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjxdart.physics import board as board_mod
from mjxdart.physics import drag as drag_mod
from mjxdart.physics import flight, kinematics, unloading
from mjxdart.planning import release
from mjxdart.planning.limits import get_limits


@pytest.fixture(scope="module")
def problem_setup(scene):
    chain, body = kinematics.chain_from_scene(scene), flight.dart_body_from_scene(scene)
    return chain, body


def test_flight_gradients_match_finite_differences(problem_setup):
    chain, body = problem_setup
    with jax.enable_x64(True):
        board = jax.tree.map(lambda x: jnp.asarray(x, jnp.float64), board_mod.default_board())
        model = drag_mod.WeathervaneDrag()

        def hit(z):
            s = kinematics.dart_release_state(chain, z[:7], z[7:])
            return flight.simulate_flight(body, model, board, s, dt=2e-3, horizon=0.8).hit_board

        z = jnp.array([0.3, 0.9, -0.2, -1.0, 0.4, 1.1, 0.2, 1.5, -2.5, 0.5, 3.0, -0.5, 2.0, 0.1])
        J = jax.jacfwd(hit)(z)
        Jr = jax.jacrev(hit)(z)
        h = 1e-6
        fd = jnp.stack([(hit(z + h * e) - hit(z - h * e)) / (2 * h) for e in jnp.eye(14)], axis=1)
        assert np.all(np.isfinite(np.asarray(J)))
        np.testing.assert_allclose(J, fd, rtol=1e-5, atol=1e-7)
        np.testing.assert_allclose(Jr, J, rtol=1e-10, atol=1e-12)


@pytest.mark.slow  # ~3 min on 2 cores (20 SLSQP solves in x64 + the solver's compile): `pytest -m slow`
def test_release_nlp_matches_slsqp_from_the_same_starts(problem_setup):
    """20 starts, the paper's problem with the speed bound relaxed to 8 rad/s (5 is infeasible)."""
    scipy_optimize = pytest.importorskip("scipy.optimize", reason="scipy is a test dependency")
    chain, body = problem_setup
    lim = get_limits("paper")
    with jax.enable_x64(True):
        prob = jax.tree.map(jnp.asarray, release.ReleaseProblem.from_limits(lim, v_max=np.full(7, 8.0)))
        target = release.ReleaseTarget(jax.tree.map(jnp.asarray, board_mod.default_board()), jnp.zeros(2))
        z0 = release.starts(jax.random.PRNGKey(1), prob, chain, target, 20, dtype=jnp.float64)
        res = release.make_solver(chain, body)(prob, target, z0)
        i, ok, _ = release.pick_best(res, 1e-5)
        rows = jax.jit(lambda z: jnp.concatenate(release.constraint_rows(prob, chain, body, target, z)))
        jrows = jax.jit(jax.jacfwd(lambda z: jnp.concatenate(release.constraint_rows(prob, chain, body, target, z))))
        ev = jax.jit(lambda z: release.evaluate(prob, chain, body, target, z))
        hi = np.concatenate([lim.position, np.full(7, 8.0)])
        n_g = release.N_G
        cons = [
            {"type": "ineq", "fun": lambda z: -np.asarray(rows(z))[:n_g], "jac": lambda z: -np.asarray(jrows(z))[:n_g]},
            {"type": "eq", "fun": lambda z: np.asarray(rows(z))[n_g:], "jac": lambda z: np.asarray(jrows(z))[n_g:]},
        ]
        best = np.inf
        for z in np.asarray(z0):
            r = scipy_optimize.minimize(
                lambda z: float(np.sum(z[7:] ** 2)),
                z,
                jac=lambda z: np.concatenate([np.zeros(7), 2 * z[7:]]),
                bounds=list(zip(-hi, hi, strict=True)),
                constraints=cons,
                method="SLSQP",
                options=dict(maxiter=500, ftol=1e-10),
            )
            e = ev(jnp.asarray(r.x))
            if float(e.max_violation) <= 1e-5:
                best = min(best, float(e.cost))
    print(f"mjxdart best |v|^2 {float(res.cost[i]):.3f} (feasible {ok}), SLSQP best {best:.3f}")
    assert np.isfinite(best), "SLSQP found no feasible point from the 20 starts"
    assert ok and float(res.cost[i]) <= 1.01 * best


def test_cmaes_second_method_finds_a_feasible_release(problem_setup):
    """CMA-ES (16 restarts, penalty + the same polish) returns a feasible solution and its report."""
    chain, body = problem_setup
    prob = jax.tree.map(jnp.asarray, release.ReleaseProblem.from_limits(get_limits("paper"), v_max=np.full(7, 8.0)))
    target = release.ReleaseTarget(jax.tree.map(jnp.asarray, board_mod.default_board()), jnp.zeros(2))
    z0 = release.starts(jax.random.PRNGKey(1), prob, chain, target, 16)
    res = release.make_cmaes_solver(chain, body)(prob, target, z0, jax.random.PRNGKey(0))
    i, ok, frac = release.pick_best(res, 1e-5)
    print(f"CMA-ES: {frac:.0%} of restarts feasible, best |v|^2 {float(res.cost[i]):.1f}")
    assert ok
    assert all(float(v[i]) <= 1e-5 for v in res.violations.values())


def test_solver_options_name_the_allowed_values():
    for field, bad, allowed in (
        ("linesearch", "wolfe", "'backtracking', 'zoom'"),
        ("inner", "bfgs", "'lbfgs', 'adam'"),
    ):
        with pytest.raises(ValueError, match=f"SolverOptions.{field}='{bad}': allowed {allowed}"):
            release.SolverOptions(**{field: bad})


def test_cpu_parts_is_one_per_core_dividing_the_starts():
    assert jax.default_backend() == "cpu"  # the suite's backend: the split applies
    assert release.cpu_parts(512, cores=2) == 2
    assert release.cpu_parts(512, cores=16) == 4  # at most 4
    assert release.cpu_parts(6, cores=4) == 3  # the largest that divides the starts
    assert release.cpu_parts(7, cores=2) == 1
    assert release.cpu_parts(512, cores=1) == 1


def test_pad_load_is_the_coast_acceleration_less_gravity(scene):
    """unloading.pad_load's b against a central second difference of the dart's COM position along the
    constant joint-velocity path q + v t (float64), minus gravity; alpha against the first difference
    of the gripper's angular velocity J_r(q + v t) v."""
    chain = kinematics.chain_from_scene(scene)
    q = np.array([-1.76, 1.28, 1.36, -1.20, 1.49, 1.24, -2.74])
    v = np.array([5.8, -4.8, 2.0, 5.3, 4.1, -4.8, 1.4])
    h = 1e-4
    with jax.enable_x64(True):
        qj, vj = jnp.asarray(q), jnp.asarray(v)
        b, alpha = unloading.pad_load(chain, qj, vj)
        pos = lambda t: kinematics.forward(chain, qj + vj * t).dart_pos  # noqa: E731
        acc = (pos(h) - 2 * pos(0.0) + pos(-h)) / h**2
        omega = lambda t: kinematics.point_jacobian(kinematics.forward(chain, qj + vj * t), jnp.zeros(3))[1] @ vj  # noqa: E731
        dw = (omega(h) - omega(-h)) / (2 * h)
        np.testing.assert_allclose(np.asarray(b), np.asarray(acc) - chain.gravity, rtol=1e-5, atol=1e-3)
        np.testing.assert_allclose(np.asarray(alpha), np.asarray(dw), rtol=1e-5, atol=1e-3)
    assert float(np.linalg.norm(np.asarray(b))) > 20.0  # a whip-like release state: the pads carry tens of m/s^2


def test_unloading_torque_frees_the_dart_at_least_cost(scene):
    """unloading.unloading_torque's qdd makes the dart point accelerate at g (the pad load b vanishes) and
    no other qdd that does so costs less in |tau / tau_max|^2 (null-space moves of it, float64)."""
    chain = kinematics.chain_from_scene(scene)
    q = np.array([-1.76, 1.28, 1.36, -1.20, 1.49, 1.24, -2.74])
    v = np.array([5.8, -4.8, 2.0, 5.3, 4.1, -4.8, 1.4])
    tau_max = np.array([320.0, 320, 176, 176, 110, 40, 40])
    with jax.enable_x64(True):
        qj, vj = jnp.asarray(q), jnp.asarray(v)
        tau, qdd = unloading.unloading_torque(chain, qj, vj, tau_max)

        def twist(qq, vv):
            p = kinematics.forward(chain, qq)
            return kinematics.point_jacobian(p, p.dart_pos)[0] @ vv

        acc = jax.jvp(lambda qq, vv: twist(qq, vv), (qj, vj), (vj, qdd))[1]
        np.testing.assert_allclose(np.asarray(acc), chain.gravity, atol=1e-6)
        np.testing.assert_allclose(np.asarray(tau), np.asarray(kinematics.inverse_dynamics(chain, qj, vj, qdd)), atol=1e-8)
        J = np.asarray(jax.jacfwd(lambda vv: twist(qj, vv))(vj))
        null = np.linalg.svd(J)[2][3:].T  # (7, 4) directions that leave the dart point's acceleration alone
        cost = lambda x: float(np.sum((np.asarray(kinematics.inverse_dynamics(chain, qj, vj, jnp.asarray(x))) / tau_max) ** 2))  # noqa: E731
        base = cost(np.asarray(qdd))
        rng = np.random.default_rng(0)
        for _ in range(8):
            assert cost(np.asarray(qdd) + null @ rng.normal(0, 2.0, 4)) >= base - 1e-9
