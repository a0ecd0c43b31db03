"""End to end: `mjxdart throw` on a small budget writes a valid plan that `simulate` reproduces, warm starts (slow); bad warm states are refused; the converged lane pick."""

import json

import numpy as np
import pytest

from mjxdart import cli
from mjxdart.io import plan_io
from mjxdart.optim import search


@pytest.mark.slow
def test_throw_writes_a_plan_that_resimulates(tmp_path, capsys):
    out = tmp_path / "out"
    assert cli.main(["throw", "--out", str(out), "--starts", "64", "--refine", "1", "--reference-step", "5e-4", "--json"]) == 0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert summary["error_mm"] > 0 and summary["release_nlp"] in ("feasible", "infeasible")
    # the plan's check at a finer step, in C MuJoCo float64 (also in summary.json)
    ref = summary["reference"]
    assert ref["reference_step_s"] == 5e-4 and len(ref["reference_hit_board_m"]) == 2
    assert json.loads((out / "summary.json").read_text())["reference"] == ref
    plan = plan_io.read_plan(out / "plan.json")
    assert len(plan["actuator_commands"]["ctrl"]) == plan["trajectory"]["steps"]
    assert cli.main(["simulate", str(out / "plan.json"), "--json"]) == 0
    sim = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert sim["reproduces_recorded_hit"] is True


@pytest.mark.slow
def test_same_seed_writes_the_same_plan(tmp_path, capsys):
    """Determinism: the same command and seed on the same device writes a byte-identical plan.json
    (the second run reuses the first's compiled functions, so this checks the search, not XLA)."""
    args = ["throw", "--starts", "32", "--refine", "1", "--seed", "3", "--json"]
    texts = []
    for name in ("a", "b"):
        assert cli.main([*args, "--out", str(tmp_path / name)]) == 0
        capsys.readouterr()
        texts.append((tmp_path / name / "plan.json").read_text())
    assert texts[0] == texts[1]


@pytest.mark.slow
def test_killed_throw_leaves_no_corrupt_output(tmp_path):
    """`mjxdart throw` SIGKILLed at random moments of its run (compile, search, writing) and once while
    its release NLP runs in two processes: every output file it leaves is complete (plan.json passes
    the loader, summary.json parses, figures decode), the NLP's child process ends too, and a rerun
    into the same folder finishes and overwrites them cleanly."""
    import os
    import subprocess
    import sys
    import time

    import numpy as np
    from PIL import Image

    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "mjxdart.cli", "throw", "--out", str(out), "--starts", "16", "--candidates", "2",
           "--refine", "1", "--json"]  # fmt: skip

    def check():
        for f in out.glob("*"):
            if f.name.startswith("."):
                continue  # a writer's temporary file (never read; replaced or left as debris)
            if f.name == "plan.json":
                plan_io.read_plan(f)
            elif f.suffix == ".json":
                json.loads(f.read_text())
            elif f.suffix == ".png":
                with Image.open(f) as im:
                    im.load()

    # Every run cold (no compilation cache): a cached rerun would be shorter than the first and the
    # kills timed on the first could land after it had finished.
    env = {**os.environ, "MJXDART_CACHE_DIR": "off"}
    t = time.perf_counter()
    assert subprocess.run(cmd, capture_output=True, env=env).returncode == 0  # how long a whole run takes here
    full = time.perf_counter() - t
    check()
    for frac in np.random.default_rng(1).uniform(0.3, 1.0, size=2):
        proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env)
        time.sleep(frac * full)
        proc.kill()
        proc.wait()
        check()
    # Killed while its release NLP runs over two processes (as on a 2-core machine): the worker
    # process sees its parent gone and ends too (mjxdart.planning.nlp_processes), leaving nothing running.
    # The worker starts at the job's top; it is solving while its job file (in1-*) exists.
    jobs = tmp_path / "tmp"
    jobs.mkdir()
    split_env = {**env, "MJXDART_CORES": "2", "TMPDIR": str(jobs)}
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=split_env)

    def nlp_children():
        found = []
        for d in os.listdir("/proc"):
            try:
                argv = open(f"/proc/{d}/cmdline", "rb").read().split(b"\0")
            except OSError:
                continue
            if b"mjxdart.planning.nlp_processes" in argv and argv[-2:-1] == [str(proc.pid).encode()]:
                found.append(int(d))
        return found

    deadline = time.monotonic() + full
    while not list(jobs.glob("mjxdart-nlp-*/in1-*")) and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.2)
    assert list(jobs.glob("mjxdart-nlp-*/in1-*")), "the throw's release NLP sent no job to a worker"
    assert nlp_children(), "the throw's release NLP has no worker process"
    proc.kill()
    proc.wait()
    deadline = time.monotonic() + 10.0
    while nlp_children() and time.monotonic() < deadline:
        time.sleep(0.2)
    assert not nlp_children(), "the release NLP's worker outlived its killed parent by 10 s"
    check()
    assert subprocess.run(cmd, capture_output=True, env=env).returncode == 0
    check()
    assert (out / "plan.json").exists() and (out / "hit.png").exists()


@pytest.mark.slow
def test_warm_start_skips_the_nlp_for_a_nearby_target():
    """A board sweep's next target starts from the last one's feasible release states: the NLP is
    skipped when they stay feasible there; a warm result worse than warm_accept is solved again cold."""
    import dataclasses

    import jax
    import numpy as np

    from mjxdart.optim import search
    from mjxdart.physics import board as board_mod
    from mjxdart.planning.limits import get_limits

    quiet = lambda s: None  # noqa: E731
    lim = get_limits("paper")
    opts = search.SearchOptions(n_starts=256, candidates=4, refine_iterations=2)
    _, _, s0 = search.solve_throw(jax.random.PRNGKey(0), board_mod.board_at((2.0, -0.3, 1.5)), lim, opts, progress=quiet)
    assert s0["warm_start"] is False and s0["nlp_solves"] == 256
    assert len(s0["release_states"]) >= 1, "no feasible state on the default board to warm-start from"
    near = board_mod.board_at((2.0, 0.0, 1.6))
    accept = dataclasses.replace(opts, warm_accept=np.inf, warm_needs_clean=False)
    _, r1, s1 = search.solve_throw(jax.random.PRNGKey(1), near, lim, accept, progress=quiet, warm_states=s0["release_states"])
    assert s1["warm_start"] is True and s1["nlp_solves"] == 0 and bool(r1.valid)
    assert len(s1["release_states"]) >= 1  # feasible on the new board: the next target can chain on
    reject = dataclasses.replace(opts, warm_accept=0.0)  # nothing is good enough: the NLP runs after all
    _, r2, s2 = search.solve_throw(jax.random.PRNGKey(1), near, lim, reject, progress=quiet, warm_states=s0["release_states"])
    assert s2["warm_start"] == "rejected" and s2["nlp_solves"] == 256 and s2["kept"] in ("warm", "cold")
    assert s2["rollouts"] >= 4 + 4  # the warm try's first rollout and the cold solve's are both counted


def _fake_outcome(error, saturated=False, violated=(), warm=True):
    from types import SimpleNamespace

    import numpy as np

    result = SimpleNamespace(valid=np.bool_(True), error=np.float32(error), missed_board=False, contact_after_release=False,
                             not_released=False, diverged=False, torque_saturated=saturated,
                             saturated_before_release=saturated)  # fmt: skip
    plan = SimpleNamespace(limit_report=SimpleNamespace(violated=tuple(violated)))
    stats = {"warm_start": warm, "wall_s": 1.0, "rollouts": 4, "release_states": np.zeros((1, 14)) + error,
             "lanes": {"error": np.array([error])}}  # fmt: skip
    return plan, result, stats


@pytest.mark.parametrize(
    ("warm", "cold", "kept", "runs"),
    [
        ((0.002,), (0.001,), "warm-accepted", 1),  # within warm_accept and clean: no NLP
        ((0.002, True), (0.004,), "cold", 2),  # flagged: solved again; the clean cold throw wins
        ((0.002, False, ("torque",)), (0.030, True), "warm", 2),  # over a limit, but the cold one is flagged too and worse
        ((0.009,), (0.020,), "warm", 2),  # above warm_accept; the cold solve does worse: keep the warm throw
        ((0.009,), (0.003,), "cold", 2),
    ],
)
def test_a_rejected_warm_start_keeps_the_better_of_the_two_throws(monkeypatch, warm, cold, kept, runs):
    """solve_throw's warm-start policy on stand-in solves: a warm throw above warm_accept or flagged
    is solved again from the NLP, and the better one (clean first, then the error) is returned."""
    import numpy as np

    from mjxdart.optim import search

    calls = []

    def fake_solve(key, board, limits, options, drag, scene, progress, warm_states):
        calls.append(warm_states is not None)
        return _fake_outcome(*warm) if warm_states is not None else _fake_outcome(*cold, warm=False)

    monkeypatch.setattr(search, "_solve", fake_solve)
    plan, result, stats = search.solve_throw(None, None, None, search.SearchOptions(), warm_states=np.zeros((1, 14)),
                                             progress=lambda s: None)  # fmt: skip
    assert calls == [True, False][:runs]
    if kept == "warm-accepted":
        assert stats["warm_start"] is True and float(result.error) == np.float32(warm[0])
        return
    assert stats["warm_start"] == "rejected" and stats["kept"] == kept and stats["rollouts"] == 8
    assert float(result.error) == np.float32((warm if kept == "warm" else cold)[0])
    assert float(stats["release_states"][0, 0]) == pytest.approx((warm if kept == "warm" else cold)[0])
    assert float(stats["lanes"]["error"][0]) == pytest.approx((warm if kept == "warm" else cold)[0])  # the kept solve's lanes


def test_warm_states_of_the_wrong_shape_are_refused_before_any_work():
    import jax
    import numpy as np

    from mjxdart.optim import search
    from mjxdart.physics import board as board_mod
    from mjxdart.planning.limits import get_limits

    with pytest.raises(ValueError, match=r"warm_states: shape \(3, 5\)"):
        search.first_rollout(jax.random.PRNGKey(0), board_mod.board_at((2.0, -0.3, 1.5)), get_limits("paper"),
                             warm_states=np.zeros((3, 5)), progress=lambda s: None)  # fmt: skip


def test_best_lane_prefers_clean_then_no_recontact_then_error():
    """The kept lane: a clean one (plan within limits, no saturation, no recontact) within 5 mm beats
    any other; then an accurate one nearest to executable; a clean lane beyond 5 mm loses to an
    accurate unclean one; with none clean, a lane without a pad touch after release beats a more
    accurate one with it."""
    import types

    import numpy as np

    from mjxdart.optim import search
    from mjxdart.planning import trajectory

    def pick(err, violated, saturated, touch, recontact=True, worst=None):
        worst = [1.2 if v else 0.9 for v in violated] if worst is None else worst
        reports = [trajectory.LimitReport(violated=("position",) if v else (), position=w, velocity=0.5,
                                          acceleration=0.3, torque=0.8) for v, w in zip(violated, worst, strict=True)]  # fmt: skip
        results = types.SimpleNamespace(torque_saturated=np.array(saturated), contact_after_release=np.array(touch))
        return search._best_lane(np.array(err), reports, results, recontact)

    # lane 2 is the only clean one: within 5 mm it wins although it is the least accurate finite lane
    j, clean = pick([0.0, 0.001, 0.003, np.inf], [0, 1, 0, 0], [1, 0, 0, 0], [0, 0, 0, 0])
    assert j == 2 and clean.tolist() == [False, False, True, False]
    # a clean lane 11 mm off loses to an accurate one that is over a limit (the error bound is the
    # hard requirement), but beats unclean lanes that are off by more than 5 mm as well
    j, clean = pick([0.0, 0.001, 0.011, np.inf], [0, 1, 0, 0], [1, 0, 0, 0], [0, 0, 0, 0])
    assert j == 0 and clean.tolist() == [False, False, True, False]  # lane 0: worst ratio 0.9 < 1.2
    assert pick([0.008, 0.02, 0.011], [0, 1, 0], [1, 0, 0], [0, 0, 0])[0] == 2
    # in the first rollout's pick (no recontact rule) a clean lane still wins on any error
    assert pick([0.0, 0.001, 0.3], [0, 1, 0], [1, 0, 0], [0, 0, 0], recontact=False)[0] == 2
    # none clean: the recontact lane 0 (0 mm) loses to lane 1 (saturated, 20 mm, released cleanly)
    j, clean = pick([0.0, 0.02, 0.05], [0, 0, 1], [0, 1, 0], [1, 0, 1])
    assert j == 1 and not clean.any()
    # without the recontact rule (the first rollout's pick) the smallest error among the unclean wins
    assert pick([0.0, 0.02, 0.05], [0, 0, 1], [0, 1, 0], [1, 0, 1], recontact=False)[0] == 0
    # none clean, two within 5 mm: the one nearer to executable (worst limit ratio 1.02) beats the
    # more accurate one (1.12); a lane beyond 5 mm competes only on error, after them
    j, clean = pick([0.0001, 0.004, 0.03, 0.006], [1, 1, 0, 1], [1, 1, 1, 1], [0, 0, 0, 0], worst=[1.12, 1.02, 0.9, 1.0])
    assert j == 1 and not clean.any()
    assert pick([0.0001, 0.004, 0.03], [1, 1, 0], [1, 1, 1], [0, 0, 0], recontact=False, worst=[1.12, 1.02, 0.9])[0] == 0
    # every lane invalid (inf): index 0, nothing clean, no NaN
    j, clean = pick([np.inf, np.inf], [0, 0], [0, 0], [0, 0])
    assert j == 0 and clean.tolist() == [False, False]


def test_closed_loop_keeps_invalid_lanes_out_of_the_rollout_batch():
    """A lane without a valid throw takes no step and its re-simulation is discarded, so the batch
    re-simulates a copy of a valid lane in its place (a NaN lane slows the whole vmapped solver down);
    the valid lanes' parameters and the loop's result are as before."""
    import collections

    import jax
    import jax.numpy as jnp
    import numpy as np

    from mjxdart.optim import search
    from mjxdart.planning import trajectory

    R = collections.namedtuple("R", "error valid hit_board torque_saturated contact_after_release")
    k = 3
    params = trajectory.ThrowParams(q_release=jnp.arange(k * 7, dtype=jnp.float32).reshape(k, 7),
                                    v_release=jnp.ones((k, 7)) * jnp.array([[1.0], [jnp.nan], [3.0]]),
                                    t_up=jnp.array([0.2, 0.3, 0.4]), t_coast=jnp.full(k, 0.04),
                                    t_down=jnp.full(k, 0.2), open_lead=jnp.full(k, 0.023),
                                    sep_accel=jnp.full(k, 15.0), sep_distance=jnp.full(k, 0.035))  # fmt: skip
    first = R(error=jnp.array([0.02, jnp.inf, 0.03]), valid=jnp.array([True, False, True]),
              hit_board=jnp.array([[0.02, 0.0], [jnp.nan, jnp.nan], [0.0, 0.03]]),
              torque_saturated=jnp.zeros(k, bool), contact_after_release=jnp.zeros(k, bool))  # fmt: skip
    seen = []

    def sim(p, boards):
        seen.append(p)
        return R(error=jnp.array([0.01, 0.5, 0.02]), valid=jnp.ones(k, bool), hit_board=jnp.zeros((k, 2)),
                 torque_saturated=jnp.zeros(k, bool), contact_after_release=jnp.zeros(k, bool))  # fmt: skip

    step = lambda Z, board, dm, miss, scale, v_max, use=None: Z + 0.5  # noqa: E731
    opts = search.SearchOptions(refine_iterations=1, tol=1e-6)
    stats = {"rollouts": 0}
    best_p, best_r, err = search._refine_gauss_newton(search.LoopSetup(opts, None, sim, step, None, None, np.full(7, 9.0), stats, lambda s: None), params, first)  # fmt: skip
    (p,) = seen
    for a, b in zip(jax.tree.leaves(p), jax.tree.leaves(params), strict=True):
        a, b = np.asarray(a), np.asarray(b)
        assert np.isfinite(a).all()  # the NaN lane is not in the batch
        if a.shape[1:] == (7,):
            np.testing.assert_array_equal(a[1], a[0])  # lane 1 runs lane 0's trial
            np.testing.assert_array_equal(a[[0, 2]], b[[0, 2]] + 0.5)  # the valid lanes' own steps
        else:
            np.testing.assert_array_equal(a, b[[0, 0, 2]])
    # the invalid lane keeps its old (invalid) result; the valid ones improved
    np.testing.assert_allclose(err, [0.01, np.inf, 0.02])
    assert np.isnan(np.asarray(best_p.v_release[1])).all() and stats["rollouts"] == k


def _fake_check(lanes: dict, calls: list):
    """A stand-in for convergence.check_plan over plan dicts {"lane": i}: lanes[i] = (converged,
    converged error m, 4 ms pads' hit (2,) m). Records (lane, pad_sensitivity) per call."""

    def check_plan(d, pad_sensitivity=True):
        ok, err, soft = lanes[d["lane"]]
        calls.append((d["lane"], pad_sensitivity))
        pads = {"substeps": 16, "pad_time_constant_s": 4e-3, "hit_board_m": list(soft),
                "shift_m": float(np.linalg.norm(np.asarray(soft) - np.array([err, 0.0])))} if pad_sensitivity else None  # fmt: skip
        return {"converged": ok, "converged_error_m": err, "halving_shift_m": 1e-4, "recorded_shift_m": 1e-4,
                "pad_sensitivity": pads, "hits": [], "plan_step_s": 1.25e-4, "reference_step_s": 3.125e-5,
                "converged_score": "", "converged_hit_board_m": [err, 0.0], "control_period_s": 1e-3,
                "reference_substeps": 32}  # fmt: skip

    return check_plan


@pytest.mark.parametrize("pad_pick", [True, False])
def test_the_converged_lane_pick_weighs_the_pad_models(monkeypatch, pad_pick):
    """With pad_pick the check runs every candidate lane with the soft-pad replay and keeps the
    converged lane whose worse miss over the two pad models is smallest (lane 2: 0.9 / 3 mm), not
    the most accurate one (lane 0: 0.5 / 9 mm); a lane whose soft-pad replay misses the board (3) is
    worst. Without it the first converged lane is kept after one check."""
    from types import SimpleNamespace

    from mjxdart.reference import convergence

    lanes = {0: (True, 5e-4, (9e-3, 0.0)), 1: (False, 2e-4, (1e-3, 0.0)), 2: (True, 9e-4, (0.0, 3e-3)),
             3: (True, 4e-4, (np.nan, np.nan))}  # fmt: skip
    calls, prefetched = [], []
    monkeypatch.setattr(convergence, "check_plan", _fake_check(lanes, calls))
    monkeypatch.setattr(convergence, "prefetch_checks", lambda ds: prefetched.append([d["lane"] for d in ds]) or 0)
    monkeypatch.setattr(search, "lane_plan_dict", lambda c, p, h: {"lane": int(p["id"])})
    c = SimpleNamespace(options=search.SearchOptions(check_lanes=4, pad_pick=pad_pick))
    params_k, results = {"id": np.arange(4)}, SimpleNamespace(hit_board=np.zeros((4, 2)))
    stats, lines = {}, []
    j = search._converged_lane(c, params_k, results, np.arange(4), 7, stats, lines.append)
    if pad_pick:
        assert j == 2 and calls == [(0, True), (1, True), (2, True), (3, True)]
        assert prefetched == [[0, 1, 2, 3]]  # every lane's replays at once, before the checks read them
        pick = stats["converged_pick"]
        assert pick["lane"] == 2 and pick["tried"] == 4 and pick["converged"]
        assert pick["worst_pad_miss_mm"] == pytest.approx(3.0) and pick["pad_sensitivity_mm"] is not None
        assert "kept lane #2 of 4" in lines[-1]
    else:
        assert j == 0 and calls == [(0, False)] and stats["converged_pick"] == {"tried": 1, "lane": 0, "converged": True}
        assert prefetched == []  # the first converged lane ends it: no replays run ahead


def test_the_converged_lane_pick_keeps_the_given_lane_when_none_converges(monkeypatch):
    from types import SimpleNamespace

    from mjxdart.reference import convergence

    lanes = {i: (False, 1e-3, (1e-3, 0.0)) for i in range(3)}
    monkeypatch.setattr(convergence, "check_plan", _fake_check(lanes, []))
    monkeypatch.setattr(convergence, "prefetch_checks", lambda ds: 0)
    monkeypatch.setattr(search, "lane_plan_dict", lambda c, p, h: {"lane": int(p["id"])})
    c = SimpleNamespace(options=search.SearchOptions(check_lanes=2))
    stats = {}
    j = search._converged_lane(c, {"id": np.arange(3)}, SimpleNamespace(hit_board=np.zeros((3, 2))), np.arange(3), 1,
                               stats, lambda s: None)  # fmt: skip
    assert j == 1 and stats["converged_pick"] == {"tried": 2, "lane": 1, "converged": False}


def test_the_pad_screen_ranks_lanes_by_their_worse_mjx_miss(monkeypatch, scene):
    """SearchOptions.pad_screen: one rollout of every lane in the bundled scene with the 4 ms pads
    (and no other change), then the lanes ranked by the larger of the two MJX misses; a lane that
    misses under the soft pads goes last; another scene is left unscreened."""
    from types import SimpleNamespace

    from mjxdart.physics import rollout
    from mjxdart.reference import convergence

    seen = {}

    def fake_program(s, chain, cfg, dynamic_horizon=False):
        seen["scene"] = s

        def sim(params, boards, drag, n_steps):
            return SimpleNamespace(error=np.array([9e-3, 1e-3, 2e-3, 1e-3]), valid=np.array([True, True, True, False]))

        return sim

    monkeypatch.setattr(rollout, "shared_throw_program", fake_program)
    c = SimpleNamespace(options=search.SearchOptions(check_lanes=2, pad_screen=True), scene=scene, chain=None,
                        cfg=None, boards=None, drag=None, n_steps=10)  # fmt: skip
    results = SimpleNamespace(error=np.array([0.5e-3, 3e-3, 0.8e-3, 0.1e-3]))
    stats, lines = {}, []
    order = search._pad_screened(c, None, results, np.array([3, 0, 2, 1]), stats, lines.append)
    # worse misses: lane 0 9 mm, 1 3 mm, 2 2 mm, 3 inf (its soft-pad rollout missed)
    assert order.tolist() == [2, 1, 0, 3] and stats["pad_screen"]["order"] == [2, 1, 0, 3]
    soft = seen["scene"].mj_model
    np.testing.assert_allclose(soft.pair_solref[:, 0], convergence.SOFT_PAD_TIME_CONSTANT_S)
    np.testing.assert_allclose(scene.mj_model.pair_solref[:, 0], 0.002)  # the search's own scene is untouched
    assert soft.opt.timestep == scene.timestep and soft.nq == scene.mj_model.nq
    assert "pad screen: 4 lanes" in lines[-1]
    other = SimpleNamespace(**{**vars(c), "scene": SimpleNamespace(path="/elsewhere/scene.xml", timestep=1e-3)})
    assert search._pad_screened(other, None, results, np.array([3, 0]), {}, lines.append).tolist() == [3, 0]
    assert "skipped" in lines[-1]
