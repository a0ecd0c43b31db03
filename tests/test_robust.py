"""The robust objective (mjxdart.optim.robust): risk measures against direct computation, the fitness
layout and penalties, option checks, and CMA-ES with common random numbers on a toy throw whose
robust optimum differs from its nominal one; one slow test runs it on a real throw in MJX."""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjxdart.optim import robust
from mjxdart.planning import trajectory


def test_risk_is_the_mean_or_the_tail_mean_and_inf_for_a_lost_draw():
    e = np.array([[1.0, 2.0, 3.0, 10.0], [4.0, 4.0, 4.0, 4.0], [1.0, np.inf, 1.0, 1.0]])
    np.testing.assert_allclose(robust.risk(e, "mean"), [4.0, 4.0, np.inf])
    np.testing.assert_allclose(robust.risk(e, "cvar", 0.75), [10.0, 4.0, np.inf])  # worst 1 of 4
    np.testing.assert_allclose(robust.risk(e, "cvar", 0.5), [6.5, 4.0, np.inf])  # worst 2 of 4
    np.testing.assert_allclose(robust.risk(e, "cvar", 0.0), robust.risk(e, "mean"))
    with pytest.raises(ValueError, match="objective"):
        robust.risk(e, "median")


class FakeResults(NamedTuple):
    error: jax.Array
    valid: jax.Array
    torque_saturated: jax.Array
    contact_after_release: jax.Array


def test_fitness_rows_are_members_and_penalties_add_their_share():
    err = np.arange(6, dtype=float) * 1e-3  # 2 members x 3 draws, member-major
    sat = np.array([False, False, True, False, False, False])
    r = FakeResults(err, np.ones(6, bool), sat, np.zeros(6, bool))
    opts = robust.RobustOptions(samples=3, popsize=2)
    np.testing.assert_allclose(robust.fitness(r, 2, 3, opts), [1e-3 + robust.PENALTY / 3, 4e-3])
    np.testing.assert_allclose(robust.fitness(r, 2, 3, opts, limit_excess=[0.0, 0.5]),
                               [1e-3 + robust.PENALTY / 3, 4e-3 + robust.PENALTY * 1.5])  # fmt: skip
    r = r._replace(valid=np.array([True, True, True, True, False, True]))
    assert robust.fitness(r, 2, 3, opts)[1] == np.inf


@pytest.mark.parametrize(
    ("kw", "field"),
    [({"samples": 0}, "samples"), ({"popsize": 1}, "popsize"), ({"objective": "max"}, "objective"),
     ({"alpha": 1.0}, "alpha"), ({"sigma_v": 0.0}, "sigma_v"), ({"validation": 2.5}, "validation"),
     ({"node_rule": "simpson"}, "node_rule")],
)  # fmt: skip
def test_options_name_the_bad_field(kw, field):
    with pytest.raises(ValueError, match=f"RobustOptions.{field}"):
        robust.RobustOptions(**kw)


def _toy_program(p, b, k):
    """A stand-in rollout: the hit is (q0 - 0.3) + z (v0 - 0.5) with z ~ N(0, 1) from the draw's key,
    so every v0 is nominally perfect at q0 = 0.3 but only v0 = 0.5 is robust to the noise."""
    z = jax.vmap(lambda kk: jax.random.normal(kk))(k)
    err = jnp.abs((p.q_release[:, 0] - 0.3) + z * (p.v_release[:, 0] - 0.5))
    n = err.shape[0]
    return FakeResults(err, jnp.ones(n, bool), jnp.zeros(n, bool), jnp.zeros(n, bool))


def test_harden_finds_the_robust_throw_of_a_toy_problem():
    q = np.zeros(7, np.float32)
    q[0] = 0.3
    v = np.zeros(7, np.float32)
    v[0] = 0.5 + 0.2  # nominally perfect (q0 = 0.3), 0.2 from the robust speed
    base = trajectory.ThrowParams(q_release=jnp.asarray(q), v_release=jnp.asarray(v), open_lead=0.07)
    opts = robust.RobustOptions(samples=8, popsize=8, generations=25, validation=64, sigma_q=0.02, sigma_v=0.05)
    calls = []

    def program(p, b, k):
        calls.append(int(k.shape[0]))
        return _toy_program(p, b, k)

    out = robust.harden(program, base, None, jax.random.PRNGKey(0), opts, progress=lambda s: None)
    assert set(calls) == {(opts.popsize + 1) * opts.samples}  # one width for generations and validation
    assert out["choice"] != "plan"
    val = out["validation"]
    assert val[out["choice"]] < 0.25 * val["plan"]
    assert abs(float(out["params"].v_release[0]) - 0.5) < 0.05 and abs(float(out["params"].q_release[0]) - 0.3) < 0.02
    # only q0, v0 matter here; the other coordinates wander but stay near their start
    np.testing.assert_allclose(np.asarray(out["params"].q_release[1:]), 0.0, atol=0.2)
    assert len(out["history"]) == opts.generations
    again = robust.harden(program, base, None, jax.random.PRNGKey(0), opts, progress=lambda s: None)
    assert again["validation"] == val  # explicit keys: the same key, the same run
    # every finalist's throw and per-draw validation errors come out (what harden_plan's replay check reads)
    assert set(out["finalists"]) == set(val) == set(out["validation_errors"])
    assert out["finalists"][out["choice"]] is out["params"]
    for name, errs in out["validation_errors"].items():  # the toy's draws are clean: the fitness is their mean
        assert errs.shape == (opts.validation,) and float(np.mean(errs)) == pytest.approx(val[name], rel=1e-6)


def test_harden_keeps_a_plan_that_is_already_robust():
    q = np.zeros(7, np.float32)
    q[0] = 0.3
    v = np.zeros(7, np.float32)
    v[0] = 0.5
    base = trajectory.ThrowParams(q_release=jnp.asarray(q), v_release=jnp.asarray(v))
    opts = robust.RobustOptions(samples=4, popsize=4, generations=3, validation=20)
    out = robust.harden(_toy_program, base, None, jax.random.PRNGKey(1), opts, progress=lambda s: None)
    assert out["choice"] == "plan" and out["validation"]["plan"] == 0.0


def _lanes(v0, t_up, eligible, chosen):
    """A search's stats["lanes"] of toy throws: lane i has v0[i] and t_up[i], q0 = 0.3."""
    n = len(v0)
    q = np.zeros((n, 7), np.float32)
    q[:, 0] = 0.3
    v = np.zeros((n, 7), np.float32)
    v[:, 0] = v0
    params = trajectory.ThrowParams(q_release=jnp.asarray(q), v_release=jnp.asarray(v), t_up=jnp.asarray(t_up, jnp.float32),
                                    open_lead=0.07)  # fmt: skip
    return {"params": params, "error": np.zeros(n), "eligible": np.asarray(eligible), "chosen": chosen}


def _ramp_program(p, b, k):
    """_toy_program plus |t_up - 0.35| (each throw's own ramp time: a lane is a whole throw)."""
    r = _toy_program(p, b, k)
    return r._replace(error=r.error + jnp.abs(p.t_up - 0.35))


def test_screen_ranks_the_eligible_lanes_and_the_kept_one_on_the_same_draws():
    lanes = _lanes([0.9, 0.7, 0.5, 0.5, 0.55], [0.35, 0.35, 0.35, 0.45, 0.35], [True, False, False, True, True], chosen=1)
    opts = robust.RobustOptions(samples=8, popsize=2)
    key = jax.random.PRNGKey(3)
    out = robust.screen(_ramp_program, lanes, None, key, opts, width=6)
    assert list(out["lanes"]) == [0, 1, 3, 4]  # the eligible lanes and the search's kept lane 1; lane 2 not compared
    assert out["chosen"] == 1 and out["picked"] == 4  # lane 3 is as robust but 0.1 m off through its own ramp time
    assert out["rollouts"] == 36  # 4 x 8 throws in chunks of 6
    keys = jax.random.split(key, 8)
    for i, f in zip(out["lanes"], out["fitness"], strict=True):  # each lane alone on the same draws
        one = robust._one(lanes["params"], int(i))
        want, _ = robust.evaluate(_ramp_program, one, robust._x_of(one)[None], None, keys, opts)
        assert f == pytest.approx(float(want[0]), rel=1e-5)
    assert out["fitness"][2] == pytest.approx(0.10, rel=1e-5)
    # a tie keeps the search's lane; fewer than two lanes to compare: no screen
    tie = robust.screen(_ramp_program, _lanes([0.5, 0.5], [0.35, 0.35], [True, True], chosen=1), None, key, opts)
    assert tie["picked"] == 1
    assert robust.screen(_ramp_program, _lanes([0.5, 0.7], [0.35, 0.35], [False, True], chosen=1), None, key, opts) is None


def test_two_hardenings_on_one_key_keep_the_better_on_their_common_validation():
    """harden_plan with a screen hardens the plan and the screen's lane with the same key: the same
    validation draws, so better_of compares their kept throws directly."""
    lanes = _lanes([0.9, 0.5], [0.35, 0.35], [True, True], chosen=0)
    plan, lane = robust._one(lanes["params"], 0), robust._one(lanes["params"], 1)
    opts = robust.RobustOptions(samples=4, popsize=2, generations=1, validation=16)
    run = lambda base, name: robust.harden(_ramp_program, base, None, jax.random.PRNGKey(0), opts,  # noqa: E731
                                           progress=lambda s: None, base_name=name)  # fmt: skip
    a, b = run(plan, "plan"), run(lane, "lane 1")
    assert b["validation"]["lane 1"] == 0.0 < a["validation"]["plan"]  # lane 1 is the robust throw (v0 = 0.5)
    out = robust.better_of(a, b, "lane 1")
    assert set(out["validation"]) == {"plan", "best member", "final mean", "lane 1", "lane 1 best member",
                                      "lane 1 final mean"}  # fmt: skip
    assert out["choice"] == "lane 1" and out["params"] is b["params"]
    assert out["rollouts"] == a["rollouts"] + b["rollouts"] and out["history_b"] == b["history"]
    assert set(out["finalists"]) == set(out["validation_errors"]) == set(out["validation"])
    assert out["finalists"]["lane 1 best member"] is b["finalists"]["best member"]
    assert out["finalists"][out["choice"]] is out["params"]
    tie = b | {"validation": {"lane 1": a["validation"][a["choice"]]}, "choice": "lane 1"}
    assert robust.better_of(a, tie, "lane 1")["choice"] == a["choice"]  # a tie keeps the first run's throw
    with pytest.raises(ValueError, match="in both runs"):
        robust.better_of(a, a, "plan")  # both bases named "plan"


class _Replayed(NamedTuple):
    error: float
    valid: bool


def test_a_finalist_whose_replay_leaves_its_validation_range_gives_way_to_the_next():
    """verify_by_replay: finalists in validation order, each replayed noise-free; one whose replay is
    beyond the 90 % quantile of its own validation draws (a rounding-fragile throw) or is not valid is
    rejected; the base is never replayed."""
    draws = np.linspace(0.0, 0.010, 11)  # 0..10 mm: the 90 % quantile is 9 mm
    out = {"validation": {"plan": 0.020, "best member": 0.005, "final mean": 0.006, "lane 1": 0.007},
           "validation_errors": {"plan": draws + 0.015, "best member": draws, "final mean": draws,
                                 "lane 1": np.append(draws, np.inf)},
           "finalists": {"plan": "p", "best member": "b", "final mean": "f", "lane 1": "l"}}  # fmt: skip
    replayed = []

    def replay(replays):
        def run(params):
            replayed.append(params)
            return replays[params]

        return run

    kept = lambda replays: robust.verify_by_replay(out, replay(replays), progress=lambda s: None)  # noqa: E731
    name, res, checks = kept({"b": _Replayed(0.0089, True)})
    assert (name, res, replayed) == ("best member", _Replayed(0.0089, True), ["b"])
    assert checks == [{"name": "best member", "replay_error_m": 0.0089, "bound_m": pytest.approx(0.009), "kept": True}]
    replayed.clear()
    name, res, checks = kept({"b": _Replayed(0.0713, True), "f": _Replayed(0.004, True)})  # the 2.2 m board's case
    assert (name, replayed) == ("final mean", ["b", "f"]) and res.error == 0.004
    assert checks[0] == {"name": "best member", "replay_error_m": 0.0713, "bound_m": pytest.approx(0.009), "kept": False}
    assert [c["kept"] for c in checks] == [False, True]
    replayed.clear()
    # all rejected (an invalid replay too; lane 1's lost draw does not widen its bound): the plan, not replayed
    name, res, checks = kept({"b": _Replayed(0.02, True), "f": _Replayed(0.001, False), "l": _Replayed(0.0095, True)})
    assert (name, res, replayed) == ("plan", None, ["b", "f", "l"])
    assert [r["name"] for r in checks] == ["best member", "final mean", "lane 1"] and not any(c["kept"] for c in checks)
    assert checks[1]["replay_error_m"] == np.inf and checks[2]["bound_m"] == pytest.approx(0.009)
    replayed.clear()
    # the plan first in validation order: kept without any replay
    assert robust.verify_by_replay(out | {"validation": {**out["validation"], "plan": 0.001}}, replay({}),
                                   progress=lambda s: None) == ("plan", None, [])  # fmt: skip
    assert replayed == []
    rep = robust.report({"choice": "plan", "noise": {}, "validation": out["validation"], "rollouts": 0, "wall_s": 0.0,
                         "replay_checks": checks}, robust.RobustOptions(), 0.001)  # fmt: skip
    assert rep["replay_checks"][1] == {"name": "final mean", "replay_error_mm": None, "bound_mm": pytest.approx(9.0),
                                       "kept": False}  # fmt: skip


@pytest.mark.slow
def test_noisy_program_with_zero_noise_is_the_nominal_throw_and_harden_runs_in_mjx(scene, monkeypatch):
    """MJX: with zero noise every draw is the same throw, the nominal program's up to compile rounding;
    with noise the draws differ, and a batch wider than the lane cap (chunking.lane_cap, forced to 4:
    chunks of 4 and 2 + padding) with a traced horizon gives every key its own draw; a two-member,
    one-generation harden runs end to end and returns finite validation fitness."""
    from mjxdart.optim import search
    from mjxdart.physics import drag as drag_mod
    from mjxdart.physics import kinematics, rollout
    from mjxdart.runtime import chunking

    chain = kinematics.chain_from_scene(scene)
    params, board = rollout.reference_throw(scene, chain)
    cfg = search.rollout_config(trajectory.release_clear_time(params, "ballistic"), "ballistic", scene.timestep)
    drag = drag_mod.WeathervaneDrag()
    width = 6
    nominal = rollout.throw_program(scene, chain, cfg)(rollout.widen(params, width), rollout.widen(board, width), drag)
    program = robust.noisy_program(scene, chain, cfg, drag)
    keys = jax.random.split(jax.random.PRNGKey(0), width)
    r = program(rollout.widen(params, width), rollout.widen(board, width), keys, rollout.ThrowNoise())
    hits = np.asarray(r.hit_board)
    assert np.all(hits == hits[0])  # zero noise: every key the same throw
    # another compiled program of the same arithmetic: float32 rounding through the contact release
    # (README: 0.03 mm for most throws, 2-24 mm for a few); this one measured 0.83 mm apart
    assert np.linalg.norm(hits[0] - np.asarray(nominal.hit_board)[0]) < 2e-3
    noise = rollout.ThrowNoise(release_timing=1e-3)
    r = program(rollout.widen(params, width), rollout.widen(board, width), keys, noise)
    assert np.ptp(np.asarray(r.hit_board)[:, 1]) > 1e-4  # 1 ms timing noise moves the hit
    # The robust hardening's widths on a CPU ((samples + 1) x popsize = 72 lanes) exceed the cap of 64:
    # its chunked path, with the search's traced horizon, must keep each key's draw in its lane.
    monkeypatch.setattr(chunking, "lane_cap", lambda device=None: 4)
    chunked = jax.jit(lambda p, b, k, nz, n: rollout.simulate_throws(scene, chain, cfg, p, b, drag, k, nz, n_steps=n))
    wide = rollout.ThrowNoise(joint_velocity=0.02)  # draws far apart next to the rounding of another width
    r = program(rollout.widen(params, width), rollout.widen(board, width), keys, wide)
    rc = chunked(rollout.widen(params, width), rollout.widen(board, width), keys, wide, cfg.trajectory.steps)
    valid = np.asarray(r.valid) & np.asarray(rc.valid)
    assert valid.sum() >= width - 1
    # float rounding of another program width (as between the vmapped and unbatched programs, 1.5 mm)
    hc, hn = np.asarray(rc.hit_board)[valid], np.asarray(r.hit_board)[valid]
    np.testing.assert_allclose(hc, hn, atol=1.5e-3)
    np.testing.assert_allclose(np.asarray(rc.release_time)[valid], np.asarray(r.release_time)[valid], atol=1.01 * scene.timestep)
    gaps = np.linalg.norm(hc[:, None] - hn[None], axis=-1)  # chunked lane i against unchunked lane j
    assert np.all(np.argmin(gaps, axis=1) == np.arange(len(hc))), gaps  # each lane nearest its own draw
    monkeypatch.undo()
    opts = robust.RobustOptions(samples=2, popsize=2, generations=1, validation=6)
    out = robust.harden(lambda p, b, k: program(p, b, k, noise), params, board, jax.random.PRNGKey(0), opts,
                        progress=lambda s: None)  # fmt: skip
    assert all(np.isfinite(v) for v in out["validation"].values())


@pytest.mark.slow
def test_throw_with_robust_timing_writes_a_plan_that_resimulates(tmp_path, capsys):
    """`mjxdart throw --robust-timing`: the hardened plan (or the kept one) is what plan.json holds, and
    `simulate` reproduces its recorded noise-free hit."""
    import json

    from mjxdart import cli
    from mjxdart.io import plan_io

    out = tmp_path / "out"
    assert cli.main(["throw", "--out", str(out), "--starts", "64", "--refine", "1", "--robust-timing", "0.001",
                     "--robust-generations", "2", "--robust-samples", "2", "--json"]) == 0  # fmt: skip
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    rb = summary["robust"]
    assert rb["noise"]["release_timing_s"] == 0.001
    finalists = {"plan", "best member", "final mean"}
    sc = rb.get("screen")  # the search's accurate clean lanes ranked under the noise first
    if sc is not None and sc["picked"] != sc["chosen"]:  # the screen's lane hardened too
        lane = f"lane {sc['picked']}"
        finalists |= {lane, f"{lane} best member", f"{lane} final mean"}
    if sc is not None:
        assert sc["chosen"] in sc["lanes"] and len(sc["fitness_mm"]) == len(sc["lanes"])
    assert set(rb["validation_fitness_mm"]) == finalists and rb["choice"] in finalists
    rejected = {r["name"] for r in rb.get("replay_checks", []) if not r["kept"]}  # noise-free replay failed its check
    assert rb["choice"] not in rejected
    assert rb["validation_fitness_mm"][rb["choice"]] == min(v for n, v in rb["validation_fitness_mm"].items() if n not in rejected)
    if rb["choice"] == "plan":
        assert summary["error_mm"] == pytest.approx(rb["search_error_mm"])
    plan = plan_io.read_plan(out / "plan.json")
    assert len(plan["actuator_commands"]["ctrl"]) == plan["trajectory"]["steps"]
    # the rollouts: each hardening's 2 generations and 3 finalists x 64 validation draws at width (8 + 1) x 2,
    # the screen's lanes x 32 nodes padded to that width, and each replay at the plan's batch width
    width = 18
    hardenings = 2 if sc is not None and sc["picked"] != sc["chosen"] else 1
    screened = 0 if sc is None else -(-len(sc["lanes"]) * 32 // width) * width
    replays = len(rb.get("replay_checks", [])) * plan["trajectory"]["sim_batch"]
    assert rb["rollouts"] == hardenings * (2 * width + 3 * -(-64 // width) * width) + screened + replays
    assert cli.main(["simulate", str(out / "plan.json"), "--json"]) == 0
    sim = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert sim["reproduces_recorded_hit"] is True and sim["commands_match_plan"] is True
    # noise draws of the hardened plan, kept with --out: the report's statistics are the draws'
    draws = tmp_path / "draws"
    assert cli.main(["simulate", str(out / "plan.json"), "--noise-timing", "0.001", "--samples", "6", "--seed", "4",
                     "--json", "--out", str(draws)]) == 0  # fmt: skip
    rep = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    z = np.load(draws / "samples.npz")
    assert z["hit_board_m"].shape == (6, 2) and int(z["seed"]) == 4 and rep["samples"] == 6
    err_mm = z["error_m"] * 1e3
    assert rep["error_mm"]["max"] == pytest.approx(err_mm.max()) and rep["error_mm"]["min"] == pytest.approx(err_mm.min())
    assert rep["on_board_fraction"] == pytest.approx(float(np.mean(~z["missed_board"])))
    assert len(set(np.round(err_mm, 6))) > 1  # the draws differ
    assert json.loads((draws / "simulate.json").read_text())["error_mm"] == rep["error_mm"]


def test_weighted_risk_is_the_quadrature_of_the_error():
    e = np.array([[1.0, 2.0, 3.0, 10.0], [4.0, 4.0, 4.0, 4.0]])
    uniform = np.full(4, 0.25)
    for objective, alpha in (("mean", 0.75), ("cvar", 0.75), ("cvar", 0.5), ("cvar", 0.0)):
        np.testing.assert_allclose(robust.risk(e, objective, alpha, uniform), robust.risk(e, objective, alpha))
    w = np.array([0.1, 0.2, 0.3, 0.4])
    np.testing.assert_allclose(robust.risk(e, "mean", weights=w), [0.1 + 0.4 + 0.9 + 4.0, 4.0])
    # the top 0.5 of the mass: all of 10 (0.4), then 0.1 of the 0.3 on 3
    np.testing.assert_allclose(robust.risk(e, "cvar", 0.5, w), [(0.4 * 10 + 0.1 * 3) / 0.5, 4.0])
    assert robust.risk(np.array([[1.0, np.inf]]), "mean", weights=[0.5, 0.5])[0] == np.inf


def test_timing_nodes_integrate_the_gaussian_and_evaluate_uses_them():
    """The 8-node rule integrates E[x^2] and E[x^4] of N(0, std^2) exactly; evaluate with the nodes
    gives a stand-in rollout whose error is a function of the opening lead exactly its quadrature."""
    std = 1e-3
    x, w = robust.timing_nodes(std, 8)
    assert w.sum() == pytest.approx(1.0) and np.sum(w * x) == pytest.approx(0.0, abs=1e-12)
    assert np.sum(w * x**2) == pytest.approx(std**2) and np.sum(w * x**4) == pytest.approx(3 * std**4)

    def program(p, b, k):  # error = |lead - 0.02| (m per s), no noise of its own
        err = jnp.abs(p.open_lead - 0.02)
        n = err.shape[0]
        return FakeResults(err, jnp.ones(n, bool), jnp.zeros(n, bool), jnp.zeros(n, bool))

    base = trajectory.ThrowParams(q_release=jnp.zeros(7), v_release=jnp.zeros(7), open_lead=0.02)
    X = np.stack([robust._x_of(base), robust._x_of(base.replace(open_lead=0.0215))])
    opts = robust.RobustOptions(samples=8, popsize=2)
    f, _ = robust.evaluate(program, base, X, None, jax.random.split(jax.random.PRNGKey(0), 8), opts, timing=(x, w))
    want = [np.sum(w * np.abs(lead - x - 0.02)) for lead in (0.02, 0.0215)]
    np.testing.assert_allclose(f, want, rtol=1e-4)
    assert f[0] == pytest.approx(std * np.sqrt(2 / np.pi), rel=0.1)  # E|x| of the Gaussian, to the rule's accuracy
    with pytest.raises(ValueError, match="timing"):
        robust.evaluate(program, base, X, None, jax.random.split(jax.random.PRNGKey(0), 4), opts, timing=(x, w))


def test_robust_throws_search_for_lanes_to_screen_unless_told_not_to():
    """`throw --robust-*` searches until search.ROBUST_LANES lanes are within tol (the screen's lanes);
    --robust-no-screen, and a throw without hardening, search as before (1)."""
    from mjxdart import cli
    from mjxdart.optim import search

    def settings(*a):
        args = cli.build_parser().parse_args(["throw", *a])
        args._argv = ["throw", *a]
        _, options, _, ropts = cli._settings(args)
        return options, ropts

    for argv, screen, lanes in ((["--robust-timing", "0.001"], True, search.ROBUST_LANES),
                                (["--robust-timing", "0.001", "--robust-no-screen"], False, 1), ([], None, 1)):  # fmt: skip
        options, ropts = settings(*argv)
        assert (None if ropts is None else ropts.screen_lanes) == screen
        assert options.lanes_within_tol == lanes
    _, ropts = settings("--robust-timing", "0.001")
    assert ropts.screen_nodes == robust.RobustOptions().screen_nodes == 32
    _, ropts = settings("--robust-timing", "0.001", "--robust-screen-nodes", "0")
    assert ropts.screen_nodes == 0
    parse = lambda *a: cli.build_parser().parse_args(["throw", *a])  # noqa: E731
    with pytest.raises(SystemExit):
        parse("--robust-screen-nodes", "-1")


def test_equal_mass_nodes_slice_the_gaussian_and_let_the_screen_see_a_narrow_flagged_window():
    """A lane whose throw recontacts only for openings 0.05-0.3 std late lies between the
    Gauss-Hermite nodes (+-0.54 std nearest the mean): that screen ranks it first; 16 equal-mass
    nodes put two nodes in the window (mass 0.10) and rank the clean lane first."""
    import statistics

    offsets, probs = robust.equal_mass_nodes(2e-3, 16)
    np.testing.assert_allclose(probs, 1 / 16)
    cdf = [statistics.NormalDist(0, 2e-3).cdf(o) for o in offsets]
    np.testing.assert_allclose(cdf, (np.arange(16) + 0.5) / 16, atol=1e-12)
    np.testing.assert_allclose(offsets, -offsets[::-1], atol=1e-15)
    std, lead = 1e-3, 0.07

    def untimed(p, b, k):  # lane 0 (v0 = 0.5): 1 mm error, recontacts in the window; lane 1: 3 mm, clean
        late = lead - p.open_lead  # the node's offset (evaluate_throws opens offset s later)
        window = (late > 0.05 * std) & (late < 0.3 * std) & (p.v_release[:, 0] < 0.6)
        err = jnp.where(p.v_release[:, 0] < 0.6, 1e-3, 3e-3) + 0 * late
        n = err.shape[0]
        return FakeResults(err, jnp.ones(n, bool), jnp.zeros(n, bool), window)

    lanes = _lanes([0.5, 0.7], [0.35, 0.35], [True, True], chosen=0)
    quadrature = (untimed, std)
    key = jax.random.PRNGKey(0)
    gh = robust.screen(None, lanes, None, key, robust.RobustOptions(samples=8, screen_nodes=0), quadrature=quadrature)
    assert gh["picked"] == 0 and gh["fitness"][0] == pytest.approx(1e-3, rel=1e-5)  # the window unseen
    em = robust.screen(None, lanes, None, key, robust.RobustOptions(samples=8, screen_nodes=16), quadrature=quadrature)
    assert em["picked"] == 1 and em["rollouts"] == 32
    assert em["fitness"][0] == pytest.approx(1e-3 + robust.PENALTY * 2 / 16, rel=1e-5)  # 2 of 16 nodes flagged
    with pytest.raises(ValueError, match="RobustOptions.screen_nodes"):
        robust.RobustOptions(screen_nodes=-1)


def test_the_node_rule_sets_the_generations_timing_nodes_and_the_sweep_spec_keeps_old_specs():
    """node_rule "equal-mass": every generation of harden opens the gripper at the equal-mass offsets
    (the stand-in program sees them), "gauss-hermite" at the Gauss-Hermite ones; the screen with
    screen_nodes 0 follows the rule. A sweep spec omits node_rule at the value specs written before
    it implied (so such a sweep resumes), and records it otherwise."""
    std, lead, samples = 1e-3, 0.07, 8
    base = trajectory.ThrowParams(q_release=jnp.zeros(7), v_release=jnp.zeros(7), open_lead=lead)
    for rule, nodes in (("equal-mass", robust.equal_mass_nodes), ("gauss-hermite", robust.timing_nodes)):
        opts = robust.RobustOptions(samples=samples, popsize=2, generations=2, validation=3, node_rule=rule, sigma_lead=1e-9)
        np.testing.assert_array_equal(robust.generation_nodes(std, opts)[0], nodes(std, samples)[0])
        seen = []

        def untimed(p, b, k, seen=seen):
            seen.append(np.asarray(lead - p.open_lead))
            return _toy_program(p, b, k)

        robust.harden(_toy_program, base, None, jax.random.PRNGKey(0), opts, progress=lambda s: None,
                      quadrature=(untimed, std))  # fmt: skip
        assert len(seen) == opts.generations
        for offsets in seen:  # (popsize + 1) members x the same nodes; sigma_lead ~ 0 keeps the lead
            np.testing.assert_allclose(offsets.reshape(opts.popsize + 1, samples), np.tile(nodes(std, samples)[0], (3, 1)),
                                       atol=1e-6)  # fmt: skip
        seen.clear()  # the screen on screen_nodes 0: the same rule's nodes for each of the 2 lanes
        sc = robust.screen(None, _lanes([0.5, 0.7], [0.35, 0.35], [True, True], chosen=0), None, jax.random.PRNGKey(1),
                           dataclasses.replace(opts, screen_nodes=0), quadrature=(untimed, std))  # fmt: skip
        assert sc["rollouts"] == 2 * samples and len(seen) == 1
        np.testing.assert_allclose(seen[0].reshape(2, samples), np.tile(nodes(std, samples)[0], (2, 1)), atol=1e-6)
    from mjxdart import cli  # the CLI's choices (it names them without importing jax) are the library's rules

    action = next(a for a in cli.build_parser()._subparsers._group_actions[0].choices["throw"]._actions
                  if a.dest == "robust_node_rule")  # fmt: skip
    assert tuple(action.choices) == robust.NODE_RULES and action.default == robust.RobustOptions.node_rule
    gh = robust.RobustOptions(node_rule="gauss-hermite").spec()
    assert "node_rule" not in gh and gh["screen_nodes"] == 32
    assert robust.RobustOptions(node_rule="equal-mass").spec()["node_rule"] == "equal-mass"
