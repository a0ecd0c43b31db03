"""The closed loop's Gauss-Newton step on the simulated miss (mjxdart.optim.search): checked against the drag
flight predictor it linearises, and the batched loop against a stand-in 'simulation' with a bias."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjxdart.optim import search
from mjxdart.physics import drag as drag_mod
from mjxdart.physics import flight, kinematics, rollout
from mjxdart.planning import trajectory


@pytest.fixture(scope="module")
def setup(scene):
    chain, body = kinematics.chain_from_scene(scene), flight.dart_body_from_scene(scene)
    params, board = rollout.reference_throw(scene, chain, tool_speed=3.0, distance=1.2)
    board_j = jax.tree.map(jnp.asarray, board)
    drag = drag_mod.WeathervaneDrag()
    predict = jax.jit(jax.vmap(lambda z: flight.simulate_flight(
        body, drag, board_j, kinematics.dart_release_state(chain, z[:7], z[7:])).hit_board))  # fmt: skip
    step = search.make_gauss_newton_step(chain, body)
    z0 = jnp.concatenate([params.q_release, params.v_release]).astype(jnp.float32)
    return params, board_j, drag, predict, step, z0


def test_step_cancels_the_linearised_miss(setup):
    """Full steps on the predictor's own miss converge quadratically (Newton: 40-90 mm -> < 10 mm ->
    < 0.5 mm), keep q_r, are zero for a zero miss and keep the speed bound."""
    _, board, drag, predict, step, z0 = setup
    Z = jnp.stack([z0.at[7:].multiply(1.02), z0.at[7:].multiply(0.985).at[8].add(0.05)])
    miss = predict(Z)
    assert np.all(np.linalg.norm(np.asarray(miss), axis=1) > 5e-3)  # a real miss to start from
    Zn = step(Z, board, drag, miss, jnp.ones(2), jnp.full(7, 10.0))
    after = np.linalg.norm(np.asarray(predict(Zn)), axis=1)
    assert np.all(after < 0.2 * np.linalg.norm(np.asarray(miss), axis=1))
    Zn2 = step(Zn, board, drag, predict(Zn), jnp.ones(2), jnp.full(7, 10.0))
    assert np.all(np.linalg.norm(np.asarray(predict(Zn2)), axis=1) < 5e-4)
    np.testing.assert_array_equal(np.asarray(Zn[:, :7]), np.asarray(Z[:, :7]))
    # a zero miss is a zero step, and the speed bound is kept
    same = step(Z, board, drag, jnp.zeros((2, 2)), jnp.ones(2), jnp.full(7, 10.0))
    np.testing.assert_allclose(np.asarray(same), np.asarray(Z), atol=1e-6)
    capped = step(Z, board, drag, 50 * miss, jnp.ones(2), jnp.full(7, 1.0))
    assert float(jnp.max(jnp.abs(capped[:, 7:]))) <= 1.0


def test_limit_aware_step_slows_the_limited_joint_and_keeps_the_hit(setup):
    """With J6 planned 5 % over a limit, the step on a zero miss slows J6 by about the excess while the
    other joints keep the predicted hit (to first order: it moves < 20 % of what the J6 cut alone
    would move it); with J2 near a limit, J2 moves much less than in the plain step and the step
    still cancels a real miss (to < 10 %)."""
    _, board, drag, predict, step, z0 = setup
    Z = z0[None].at[:, 7:].multiply(1.02)
    use = jnp.array([[0.5, 0.97, 0.5, 0.5, 0.5, 1.05, 0.5]])
    hit0 = np.asarray(predict(Z))
    Zn = step(Z, board, drag, jnp.zeros((1, 2)), jnp.ones(1), jnp.full(7, 10.0), use)
    v0, v1 = np.asarray(Z[0, 7:]), np.asarray(Zn[0, 7:])
    cut = 1.0 - abs(v1[5]) / abs(v0[5])
    assert 0.5 * 0.05 / 1.05 < cut < 3 * 0.05 / 1.05  # J6 slowed by about its excess
    alone = Z.at[0, 12].set(Zn[0, 12])  # the same J6 cut with the other joints unchanged
    moved_alone = np.linalg.norm(np.asarray(predict(alone)) - hit0)
    assert np.linalg.norm(np.asarray(predict(Zn)) - hit0) < 0.2 * moved_alone  # the others keep the hit
    np.testing.assert_array_equal(np.asarray(Zn[:, :7]), np.asarray(Z[:, :7]))
    miss = jnp.asarray(hit0)
    plain = np.asarray(step(Z, board, drag, miss, jnp.ones(1), jnp.full(7, 10.0)))[0, 7:]
    near = use.at[0, 5].set(0.5)  # only J2 near a limit (none over): no speed cut, just weights
    aware = np.asarray(step(Z, board, drag, miss, jnp.ones(1), jnp.full(7, 10.0), near))[0, 7:]
    assert abs(aware[1] - v0[1]) < 0.2 * abs(plain[1] - v0[1])  # J2 (use 0.97) stays out of the correction
    Zn = jnp.concatenate([Z[:, :7], aware[None]], axis=1)
    assert np.linalg.norm(np.asarray(predict(Zn))) < 0.1 * np.linalg.norm(hit0)  # and the miss is cancelled
    # use = 0 is the plain step
    zero = step(Z, board, drag, miss, jnp.ones(1), jnp.full(7, 10.0), jnp.zeros((1, 7)))
    np.testing.assert_allclose(np.asarray(zero)[0, 7:], plain, atol=1e-6)


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class _Sim:
    error: jax.Array
    valid: jax.Array
    hit_board: jax.Array
    torque_saturated: jax.Array
    contact_after_release: jax.Array


def test_closed_loop_converges_on_a_biased_simulation_and_keeps_each_lanes_best(setup):
    """Stand-in simulation = predictor + a fixed 40 mm bias (what the contact release adds); one lane is
    invalid (NaN) and must stay untouched. The loop stops once a lane is below 1 mm; the other valid lane
    must have improved too."""
    params, board, drag, predict, step, z0 = setup
    bias = jnp.array([0.04, -0.03])

    def sim(p, boards):
        hit = predict(jnp.concatenate([p.q_release, p.v_release], axis=1)) + bias
        hit = hit.at[2].set(jnp.nan)
        ok = jnp.all(jnp.isfinite(hit), axis=1)
        no = jnp.zeros(hit.shape[0], bool)
        return _Sim(error=jnp.where(ok, jnp.linalg.norm(hit, axis=1), jnp.inf), valid=ok, hit_board=hit,
                    torque_saturated=no, contact_after_release=no)  # fmt: skip

    k = 3
    params_k = jax.tree.map(lambda x: jnp.broadcast_to(jnp.asarray(x, jnp.float32), (k,) + jnp.shape(x)), params)
    params_k = params_k.replace(v_release=params_k.v_release * jnp.array([[1.0], [1.01], [1.0]]))
    options = search.SearchOptions(refine_iterations=6, tol=1e-3)
    stats = dict(rollouts=0)
    start = np.asarray(sim(params_k, None).error)
    best_p, best_r, err = search._refine_gauss_newton(search.LoopSetup(options, None, sim, step, board, drag, jnp.full(7, 10.0), stats, lambda s: None), params_k, sim(params_k, None))  # fmt: skip
    assert min(err[0], err[1]) < 1e-3 and err[0] < 0.1 * start[0] and err[1] < 0.1 * start[1]
    assert np.isinf(err[2])
    np.testing.assert_array_equal(np.asarray(best_p.v_release[2]), np.asarray(params_k.v_release[2]))
    assert stats["rollouts"] % k == 0 and stats["rollouts"] > 0


def test_a_lane_whose_trial_diverges_is_retired_and_simulated_as_a_live_lanes_copy(setup):
    """Lane 1 is valid at the start but every trial that moves it diverges (NaN): after its first such
    trial it takes no more steps and is re-simulated as a copy of a live lane (a diverged lane keeps
    MJX's vmapped solver at its caps for the whole batch), keeps its starting throw, and lane 0 still
    converges."""
    params, board, drag, predict, step, z0 = setup
    bias = jnp.array([0.04, -0.03])
    calls = []

    def sim(p, boards):
        calls.append(np.asarray(p.v_release))
        hit = predict(jnp.concatenate([p.q_release, p.v_release], axis=1)) + bias
        moved = jnp.max(jnp.abs(p.v_release[1] - v1)) > 1e-6
        hit = hit.at[1].set(jnp.where(moved, jnp.nan, hit[1]))
        ok = jnp.all(jnp.isfinite(hit), axis=1)
        no = jnp.zeros(hit.shape[0], bool)
        return _Sim(error=jnp.where(ok, jnp.linalg.norm(hit, axis=1), jnp.inf), valid=ok, hit_board=hit,
                    torque_saturated=no, contact_after_release=no)  # fmt: skip

    params_k = _lanes(params, 2, [1.0, 1.02])
    v1 = params_k.v_release[1]
    start = sim(params_k, None)
    calls.clear()
    options = search.SearchOptions(refine_iterations=6, tol=1e-3)
    best_p, best_r, err = search._refine_gauss_newton(search.LoopSetup(options, None, sim, step, board, drag, jnp.full(7, 10.0), dict(rollouts=0), lambda s: None), params_k, start)  # fmt: skip
    assert len(calls) >= 2
    assert np.max(np.abs(calls[0][1] - np.asarray(v1))) > 1e-6  # its first trial moved (and diverged)
    for v in calls[1:]:
        np.testing.assert_array_equal(v[1], v[0])  # then only a copy of the live lane
    np.testing.assert_array_equal(np.asarray(best_p.v_release[1]), np.asarray(v1))
    assert err[1] == pytest.approx(float(start.error[1])) and err[0] < 1e-3


def test_loop_stops_once_its_best_accepted_lane_stalls(setup):
    """Lane 0 is clean and 3 mm off whatever it does (accepted by the pick, nothing left to gain);
    lane 1 converges but is saturated (the pick rejects it), so tol never ends the loop. With
    stall_iterations=3 the loop stops after 3 iterations; with 0 it runs all 10."""
    params, board, drag, predict, step, z0 = setup
    calls = []

    def sim(p, boards):
        calls.append(1)
        hit = predict(jnp.concatenate([p.q_release, p.v_release], axis=1)) + jnp.array([0.04, -0.03])
        hit = hit.at[0].set(jnp.array([0.003, 0.0]))
        ok = jnp.all(jnp.isfinite(hit), axis=1)
        return _Sim(error=jnp.linalg.norm(hit, axis=1), valid=ok, hit_board=hit,
                    torque_saturated=jnp.array([False, True]), contact_after_release=jnp.zeros(2, bool))  # fmt: skip

    params_k = _lanes(params, 2, [1.0, 1.02])
    for stall, want in ((3, 3), (0, 10)):
        options = search.SearchOptions(refine_iterations=10, tol=1e-3, stall_iterations=stall)
        start = sim(params_k, None)
        calls.clear()
        lines = []
        _, _, err = search._refine_gauss_newton(search.LoopSetup(options, None, sim, step, board, drag, jnp.full(7, 10.0), dict(rollouts=0), lines.append), params_k, start)  # fmt: skip
        assert len(calls) == want, (stall, lines)
        assert err[0] == pytest.approx(0.003) and err[1] < 0.01  # lane 1 did converge meanwhile
        assert any("stalled" in s for s in lines) == (stall > 0)


def test_loop_goes_on_until_lanes_within_tol_lanes_are_within_tol(setup):
    """SearchOptions.lanes_within_tol: four lanes converge on the biased stand-in at different speeds
    (their start scales). With 1 the loop ends at the first lane below tol, the others short of it;
    with 3 it goes on until three are."""
    params, board, drag, predict, step, z0 = setup
    sim = _stand_in(predict, jnp.array([0.04, -0.03]))
    params_k = _lanes(params, 4, [1.0, 0.9, 0.8, 0.7])
    results = {}
    for n in (1, 3):
        options = search.SearchOptions(refine_iterations=12, tol=1e-3, lanes_within_tol=n)
        lines = []
        stats = dict(rollouts=0)
        _, _, err = search._refine_gauss_newton(search.LoopSetup(options, None, sim, step, board, drag, jnp.full(7, 10.0), stats, lines.append), params_k, sim(params_k, None))  # fmt: skip
        results[n] = (stats["rollouts"], np.sort(err))
        assert np.sum(err < 1e-3) >= n, (n, err, lines)
    assert results[3][0] > results[1][0]  # more iterations for more lanes
    assert results[1][1][2] >= 1e-3  # the first run stopped with the third lane short of tol
    # more lanes asked for than there are (throw --candidates 2 --robust-*): all of them, no error
    options = search.SearchOptions(refine_iterations=12, tol=1e-3, lanes_within_tol=10)
    stats = dict(rollouts=0)
    _, _, err = search._refine_gauss_newton(search.LoopSetup(options, None, sim, step, board, drag, jnp.full(7, 10.0), stats, lambda s: None), params_k, sim(params_k, None))  # fmt: skip
    assert np.all(err < 1e-3) and stats["rollouts"] < 12 * 4  # stopped once all four were within tol


def test_limit_aware_loop_ends_within_the_limits_where_the_plain_loop_does_not(setup):
    """Stand-in simulation (predictor + 40 mm bias) and a stand-in limit use: each joint's speed over
    a cap, J6's cap 3 % below its starting speed. The plain loop hits the target over the limit; the
    limit-aware loop must end within 1 mm AND within every cap."""
    params, board, drag, predict, step, z0 = setup
    sim = _stand_in(predict, jnp.array([0.04, -0.03]))
    k = 2
    params_k = _lanes(params, k, [1.0, 1.005])
    cap = np.maximum(np.abs(np.asarray(params_k.v_release[0])), 1e-3) * 1.5
    cap[5] = 0.97 * abs(float(params_k.v_release[0, 5]))
    use = lambda p: jnp.abs(p.v_release) / jnp.asarray(cap, jnp.float32)  # noqa: E731
    options = search.SearchOptions(refine_iterations=12, tol=1e-3)
    run = lambda ju: search._refine_gauss_newton(search.LoopSetup(options, None, sim, step, board, drag, jnp.full(7, 10.0), dict(rollouts=0), lambda s: None), params_k, sim(params_k, None), joint_use=ju)  # fmt: skip
    plain_p, _, plain_err = run(None)
    aware_p, _, aware_err = run(use)
    assert plain_err.min() < 1e-3 and np.max(np.asarray(use(plain_p))[np.argmin(plain_err)]) > 1.0
    j = int(np.argmin(aware_err))
    assert aware_err[j] < 1e-3 and np.max(np.asarray(use(aware_p))[j]) <= 1.0


def _stand_in(predict, bias, nan_lane=None, saturated_if=None):
    """Stand-in batched 'simulation': predictor + a fixed bias, optional NaN lane and saturation rule."""

    def sim(p, boards):
        hit = predict(jnp.concatenate([p.q_release, p.v_release], axis=1)) + bias
        # the gripper-open time moves the hit too (as a release-timing error does): 2 cm per ms
        hit = hit + jnp.stack([20.0 * (p.open_lead - 0.05), jnp.zeros_like(p.open_lead)], axis=1)
        if nan_lane is not None:
            hit = hit.at[nan_lane].set(jnp.nan)
        ok = jnp.all(jnp.isfinite(hit), axis=1)
        sat = saturated_if(p) if saturated_if is not None else jnp.zeros(hit.shape[0], bool)
        return _Sim(error=jnp.where(ok, jnp.linalg.norm(hit, axis=1), jnp.inf), valid=ok, hit_board=hit,
                    torque_saturated=sat, contact_after_release=jnp.zeros(hit.shape[0], bool))  # fmt: skip

    return sim


def _lanes(params, k, scales):
    params_k = jax.tree.map(lambda x: jnp.broadcast_to(jnp.asarray(x, jnp.float32), (k,) + jnp.shape(x)), params)
    return params_k.replace(v_release=params_k.v_release * jnp.asarray(scales, jnp.float32)[:, None],
                            open_lead=jnp.full(k, 0.05, jnp.float32))  # fmt: skip


def test_cmaes_closes_the_loop_without_derivatives(setup):
    """CMA-ES over the stand-in simulation (predictor + 40 mm bias the predictor does not know, plus a
    gripper-open-time effect it does not model): 8 lanes -> one population of 8; from ~50 mm it must get a
    throw below 2 mm in 40 generations, count its rollouts, and be reproducible from the same key."""
    params, board, drag, predict, step, z0 = setup
    sim = _stand_in(predict, jnp.array([0.04, -0.03]))
    k = 8
    params_k = _lanes(params, k, np.linspace(0.99, 1.01, k))
    options = search.SearchOptions(refine_iterations=40, tol=2e-3)
    start = sim(params_k, None)
    out = []
    for _ in range(2):
        stats = dict(rollouts=0)
        best_p, best_r, err = search._refine_cmaes(search.LoopSetup(options, None, sim, step, board, drag, jnp.full(7, 10.0), stats, lambda s: None), jax.random.PRNGKey(3), params_k, start)  # fmt: skip
        out.append(err)
    assert np.min(np.asarray(start.error)) > 0.02
    assert np.min(err) < 2e-3, np.min(err)
    np.testing.assert_allclose(np.asarray(best_r.error), err, rtol=1e-6)  # the kept throws carry their results
    assert stats["rollouts"] == k * stats["cma_generations"] > 0
    np.testing.assert_array_equal(out[0], out[1])


def test_cmaes_keeps_the_batch_width_when_k_is_not_a_multiple_of_the_population(setup):
    """k = 11 lanes: one population of 8, three spare slots that re-run their best throw; every batch the
    simulation sees has width 11 (the compiled rollout's), and the spare slots never get worse."""
    params, board, drag, predict, step, z0 = setup
    inner = _stand_in(predict, jnp.array([0.02, 0.01]))
    widths = []

    def sim(p, boards):
        widths.append(int(p.v_release.shape[0]))
        return inner(p, boards)

    k = 11
    params_k = _lanes(params, k, np.linspace(0.99, 1.01, k))
    start = sim(params_k, None)
    _, _, err = search._refine_cmaes(search.LoopSetup(search.SearchOptions(refine_iterations=5, tol=1e-6), None, sim, step, board, drag, jnp.full(7, 10.0), dict(rollouts=0), lambda s: None), jax.random.PRNGKey(1), params_k, start)  # fmt: skip
    assert set(widths) == {k} and len(widths) == 6
    assert err.shape == (k,) and np.all(err <= np.asarray(start.error) + 1e-9)


def test_cmaes_avoids_a_penalised_region_the_gradient_step_walks_into(setup):
    """Saturation (penalised) whenever the shoulder's release speed is above its start: the bias needs the
    hit moved, and the unconstrained minimum-norm step is free to go there; CMA-ES must end on a clean
    throw within tol; the Gauss-Newton loop, blind to the penalty, cancels the miss on saturated throws only."""
    params, board, drag, predict, step, z0 = setup
    v1 = float(params.v_release[1])
    sat = lambda p: p.v_release[:, 1] > v1 + 0.002  # noqa: E731
    sim = _stand_in(predict, jnp.array([0.03, 0.02]), saturated_if=sat)
    k = 8
    params_k = _lanes(params, k, np.ones(k))
    start = sim(params_k, None)
    assert not np.any(np.asarray(start.torque_saturated))
    options = search.SearchOptions(refine_iterations=40, tol=3e-3)
    _, best_r, err = search._refine_cmaes(search.LoopSetup(options, None, sim, step, board, drag, jnp.full(7, 10.0), dict(rollouts=0), lambda s: None), jax.random.PRNGKey(0), params_k, start)  # fmt: skip
    clean = ~np.asarray(best_r.torque_saturated)
    assert np.min(np.where(clean, err, np.inf)) < 3e-3
    _, gn_r, gn_err = search._refine_gauss_newton(search.LoopSetup(options, None, sim, step, board, drag, jnp.full(7, 10.0), dict(rollouts=0), lambda s: None), params_k, start)  # fmt: skip
    assert np.min(gn_err) < 1e-3 and np.all(np.asarray(gn_r.torque_saturated))


def test_batched_limit_excess_matches_the_host_limit_report(scene):
    """rollout.batched_limit_excess (the CMA-ES fitness term) and batched_joint_use against
    ramp_limit_report lane by lane: a gentle throw within every limit (0) and the same throw at 3x
    speed (beyond several)."""
    from mjxdart.planning.limits import get_limits

    chain = kinematics.chain_from_scene(scene)
    params, _ = rollout.reference_throw(scene, chain)
    limits = get_limits("paper")
    lanes = [params, params.replace(v_release=3.0 * params.v_release)]
    batched = jax.tree.map(lambda *x: jnp.stack([jnp.asarray(v, jnp.float32) for v in x]), *lanes)
    got = np.asarray(rollout.batched_limit_excess(scene, limits, "smooth")(batched))
    want = []
    for p in lanes:
        r = rollout.ramp_limit_report(scene, p, limits, "smooth")
        want.append(sum(max(getattr(r, f) - 1.0, 0.0) for f in ("position", "velocity", "acceleration", "torque")))
    assert want[0] == 0.0 and want[1] > 0.5
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-6)
    # the per-joint use (the Gauss-Newton loop's) peaks at the report's worst ratio of each lane
    use = np.asarray(rollout.batched_joint_use(scene, limits, "smooth")(batched))
    worst = [max(getattr(r, f) for f in ("position", "velocity", "acceleration", "torque"))
             for r in (rollout.ramp_limit_report(scene, p, limits, "smooth") for p in lanes)]  # fmt: skip
    assert use.shape == (2, 7)
    np.testing.assert_allclose(use.max(axis=1), worst, rtol=1e-5)
    # and the k reports of one device call (the search's) are the lane-by-lane reports
    reports = rollout.batched_limit_reports(scene, batched, limits, "smooth")
    for r, p in zip(reports, lanes, strict=True):
        w = rollout.ramp_limit_report(scene, p, limits, "smooth")
        assert r.violated == w.violated
        np.testing.assert_allclose([getattr(r, f) for f in trajectory.LIMIT_FIELDS],
                                   [getattr(w, f) for f in trajectory.LIMIT_FIELDS], rtol=1e-5)  # fmt: skip


@pytest.mark.parametrize("at_once", [False, True], ids=["call-per-length", "one-call"])
def test_batched_ramp_planner_picks_what_the_one_lane_search_picks(scene, at_once):
    """rollout.plan_ramp_times_batched (one device call per ramp length for all lanes, or with at_once
    every length of every lane in one call, the GPU default) against the
    planner's definition run one lane and one length at a time with ramp_limit_report: start at
    max(0.1, 1.1 min_ramp_time), lengthen by 1.25 until a ramp keeps every limit, else keep the least
    violating. Three lanes: within the limits at once, torque-limited (a_max 3x too high: two
    lengthenings), and too fast for any length (the fallback); the batched reports match too."""
    from mjxdart.planning.limits import get_limits

    chain = kinematics.chain_from_scene(scene)
    params, _ = rollout.reference_throw(scene, chain)
    limits = get_limits("paper")
    a_one = rollout.torque_limited_acceleration(scene, limits)
    lanes = [(1.0, 1.0), (1.0, 3.0), (3.0, 1.0)]  # (speed scale, a_max scale)
    Z = np.stack([np.r_[np.asarray(params.q_release), s * np.asarray(params.v_release)] for s, _ in lanes]).astype(np.float32)
    a_max = np.stack([m * a_one for _, m in lanes])

    def one_lane(z, a):
        t_up, best = max(0.1, 1.1 * trajectory.min_ramp_time(z[7:], a, "smooth")), None
        for _ in range(7):
            p = params.replace(q_release=jnp.asarray(z[:7]), v_release=jnp.asarray(z[7:]), t_up=jnp.float32(t_up),
                               t_down=jnp.float32(t_up), t_coast=jnp.float32(0.08),
                               open_lead=jnp.float32(rollout.default_open_lead(0.08, "smooth")))  # fmt: skip
            rep = rollout.ramp_limit_report(scene, p, limits, "smooth")
            worst = max(getattr(rep, f) for f in trajectory.LIMIT_FIELDS)
            if best is None or worst < best[2]:
                best = (t_up, rep, worst)
            if not rep.violated:
                return t_up, rep
            t_up *= 1.25
        return best[0], best[1]

    want = [one_lane(z, a) for z, a in zip(Z, a_max, strict=True)]
    got, reports = rollout.plan_ramp_times_batched(scene, Z, limits, "smooth", a_max=a_max, at_once=at_once)
    np.testing.assert_allclose(np.asarray(got.t_up), [t for t, _ in want], rtol=1e-6)
    np.testing.assert_array_equal(np.asarray(got.t_down), np.asarray(got.t_up))
    assert [r.violated for r in reports] == [r.violated for _, r in want]
    assert not reports[0].violated and not reports[1].violated and reports[2].violated
    assert np.isclose(float(got.t_up[1]), 0.1 * 1.25**2, rtol=1e-6)  # two lengthenings from the 0.1 s floor
    for r, (_, w) in zip(reports, want, strict=True):
        np.testing.assert_allclose([getattr(r, f) for f in trajectory.LIMIT_FIELDS],
                                   [getattr(w, f) for f in trajectory.LIMIT_FIELDS], rtol=1e-5)  # fmt: skip
