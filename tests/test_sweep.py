"""Board sweeps (mjxdart.runs.sweep, `mjxdart sweep`): grid and input checks, the shard split, resuming an
interrupted sweep, warm starts from the nearest solved board; one slow test runs the real search on
two boards in two worker processes and resumes a third solve warm."""

from __future__ import annotations

import json

import numpy as np
import pytest

from mjxdart import cli
from mjxdart.io import journal
from mjxdart.runs import sweep


def test_grid_is_every_combination_x_slowest():
    c = sweep.grid([1.6, 2.4, 3], [-0.6, 0.0, 2], [1.5])
    assert c.shape == (6, 3)
    np.testing.assert_allclose(c[:, 0], [1.6, 1.6, 2.0, 2.0, 2.4, 2.4])
    np.testing.assert_allclose(c[:, 1], [-0.6, 0.0] * 3)
    np.testing.assert_allclose(c[:, 2], 1.5)
    assert sweep.grid([2.0], ["-0.3"], [1.5, 1.5, 1]).tolist() == [[2.0, -0.3, 1.5]]


@pytest.mark.parametrize(
    ("args", "field"),
    [
        (["--x", "1", "2", "0"], "--x: COUNT 0"),
        (["--x", "1", "2", "2.5"], "--x: COUNT 2.5"),
        (["--y", "0", "1"], "--y: expected START or START STOP COUNT"),
        (["--z", "nan"], "--z"),
        (["--x", "abc"], "--x"),
        (["--x", "0.2"], "board 0 at (0.2"),
        (["--z", "1", "5", "3"], "--x/--y/--z: board 2"),
        (["--x", "2", "2", "2"], "listed twice"),
        (["--shard", "0/2"], "--shard"),
        (["--shard", "two"], "--shard"),
        (["--workers", "2", "--shard", "1/2"], "--workers"),
        (["--workers", "0"], "--workers"),
        (["--preset", "nope"], "--preset"),
        (["--starts", "0"], "--starts"),
    ],
)
def test_sweep_rejects_bad_input_naming_the_field(tmp_path, capsys, args, field):
    out = tmp_path / "sw"
    with pytest.raises(SystemExit) as e:
        raise SystemExit(cli.main(["sweep", "--out", str(out), *args]))
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert field in err and "Traceback" not in err and len(err.strip().splitlines()) == 1
    assert not out.exists()


def test_boards_file_errors_name_the_file_field(tmp_path):
    bad = tmp_path / "b.json"
    bad.write_text("[[2.0, 0.0]")
    with pytest.raises(sweep.SweepError, match="--boards: cannot read"):
        sweep.read_boards_file(bad)
    bad.write_text(json.dumps([[2.0, 0.0, 1.5], [2.0, 0.0]]))
    with pytest.raises(sweep.SweepError, match="--boards"):
        sweep.read_boards_file(bad)
    bad.write_text(json.dumps({"centres": [[2.0, 0.0, 1.5], [12.0, 0.0, 1.5]]}))
    with pytest.raises(sweep.SweepError, match="--boards: board 1"):
        sweep.read_boards_file(bad)
    bad.write_text(json.dumps({"centres": [[2.0, 0.0, 1.5], [2.5, 0.1, 1.4]]}))
    assert sweep.read_boards_file(bad).shape == (2, 3)


def _brute_nearest_path(c):
    order, left = [0], set(range(1, len(c)))
    while left:
        last = c[order[-1]]
        nxt = min(left, key=lambda j: (float(np.linalg.norm(c[j] - last)), j))
        order.append(nxt)
        left.remove(nxt)
    return order


@pytest.mark.parametrize("shards", [1, 2, 3, 7])
def test_shards_hold_every_board_once_along_a_nearest_neighbour_path(shards):
    rng = np.random.default_rng(shards)
    c = np.column_stack([rng.uniform(1.5, 3.0, 20), rng.uniform(-1.0, 1.0, 20), rng.uniform(1.0, 2.0, 20)])
    pieces = [sweep.shard_indices(c, s, shards) for s in range(shards)]
    flat = [i for p in pieces for i in p]
    assert sorted(flat) == list(range(20))
    assert max(map(len, pieces)) - min(map(len, pieces)) <= 1
    assert flat == _brute_nearest_path(c) == sweep.chain_order(c)


class FakeSolver:
    """Stands in for the search: records the calls, returns a made-up outcome, can fail on one board."""

    def __init__(self, fail_on=None):
        self.calls, self.fail_on = [], fail_on

    def __call__(self, index, centre, warm, board_dir):
        if index == self.fail_on:
            raise KeyboardInterrupt
        self.calls.append((index, None if warm is None else np.asarray(warm).copy()))
        states = np.full((2, 14), float(index))
        return {"error_mm": 1.0 + index, "score": "x", "clean": index != 3, "warm_start": warm is not None,
                "rollouts": 10, "wall_s": 1.0, "device": "fake", "release_states": states,
                "converged": index != 2, "converged_error_mm": 1.5 + index}  # fmt: skip


def test_interrupted_sweep_resumes_and_warm_starts_from_the_nearest_solved_board(tmp_path):
    centres = sweep.grid([1.8, 2.2, 3], [-0.4, 0.0, 2], [1.5])  # 6 boards, 0.2 and 0.4 m apart
    order = sweep.chain_order(centres)
    first = FakeSolver(fail_on=order[3])
    with pytest.raises(KeyboardInterrupt):
        sweep.run_shard(centres, tmp_path, first, progress=lambda s: None)
    assert [i for i, _ in first.calls] == order[:3]
    assert first.calls[0][1] is None  # the first board starts cold
    for k in (1, 2):  # then each warm-starts from the nearest board solved before it
        i, warm = first.calls[k]
        solved = order[:k]
        near = min(solved, key=lambda j: (np.linalg.norm(centres[j] - centres[i]), j))
        np.testing.assert_array_equal(warm, np.full((2, 14), float(near)))
    assert sorted(sweep.records(tmp_path)) == sorted(order[:3])
    with open(sweep.journal_path(tmp_path, 0, 1), "a") as f:  # a kill in the middle of a write
        f.write('{"index": 5, "err')
    again = FakeSolver()
    new = sweep.run_shard(centres, tmp_path, again, progress=lambda s: None)
    assert [i for i, _ in again.calls] == order[3:] and [r["index"] for r in new] == order[3:]
    assert all(w is not None for _, w in again.calls)  # warm from the journal's boards
    recs = sweep.records(tmp_path)
    assert sorted(recs) == list(range(6)) and len(journal.read(sweep.journal_path(tmp_path, 0, 1))) == 6
    s = sweep.write_summary(centres, tmp_path)
    # 1..6 mm at the search's step, #3 flagged; converged 1.5..6.5 mm, #2 unconverged: within the goal only
    # clean AND converged, at the converged hit (#0, #1)
    assert (s["done"], s["hit_board"], s["within_goal_clean"], s["missing"]) == (6, 6, 2, [])
    assert (s["within_goal_at_search_step"], s["checked"], s["converged"]) == (4, 6, 5)
    assert s["error_mm_median"] == pytest.approx(3.5) and s["error_mm_max"] == pytest.approx(6.0)
    assert all(pathlib_exists(f) for f in s["figures"])
    assert json.loads((tmp_path / sweep.SUMMARY_FILE).read_text())["done"] == 6
    assert sweep.run_shard(centres, tmp_path, FakeSolver(), progress=lambda s: None) == []  # nothing left


def pathlib_exists(path) -> bool:
    import pathlib

    return pathlib.Path(path).exists()


def test_shards_write_their_own_journals_and_the_summary_merges_them(tmp_path):
    centres = sweep.grid([1.8, 2.2, 3], [-0.4, 0.0, 2], [1.5])
    solvers = [FakeSolver(), FakeSolver()]
    for s in (0, 1):
        sweep.run_shard(centres, tmp_path, solvers[s], s, 2, progress=lambda m: None)
    assert [i for i, _ in solvers[0].calls] + [i for i, _ in solvers[1].calls] == sweep.chain_order(centres)
    assert {p.name for p in tmp_path.glob("*.jsonl")} == {"sweep-1-of-2.jsonl", "sweep-2-of-2.jsonl"}
    assert sweep.summarise(centres, tmp_path)["done"] == 6
    # a far board (beyond WARM_RADIUS from every solved one) starts cold
    far = np.array([[2.0, -0.2, 1.5], [2.0, -0.2 + sweep.WARM_RADIUS + 0.1, 1.5]])
    solver = FakeSolver()
    sweep.run_shard(far, tmp_path / "far", solver, progress=lambda m: None)
    assert [w is None for _, w in solver.calls] == [True, True]


def test_a_rerun_with_other_boards_or_settings_is_refused(tmp_path, capsys):
    spec = {"centres": [[2.0, -0.3, 1.5]], "preset": "paper", "seed": 0, "options": {"n_starts": 512}}
    sweep.write_spec(tmp_path, spec)
    sweep.write_spec(tmp_path, dict(spec))  # the same sweep: accepted
    with pytest.raises(sweep.SweepError, match="--out: .* holds another sweep"):
        sweep.write_spec(tmp_path, dict(spec, seed=1))
    # the CLI says so in one line (sweep.json there is another grid)
    assert cli.main(["sweep", "--out", str(tmp_path), "--x", "2.0", "--y", "-0.3", "--z", "1.5", "--starts", "8"]) == 2
    err = capsys.readouterr().err
    assert "--out" in err and "another sweep" in err


def test_worker_command_lines_drop_only_the_workers_option():
    argv = ["sweep", "--out", "sweep", "--workers", "4", "--x", "2", "--workers=3", "--seed", "1"]
    assert cli._without_option(argv, "--workers") == ["--out", "sweep", "--x", "2", "--seed", "1"]


def test_workers_are_told_their_share_of_the_cores(monkeypatch):
    """On a CPU machine N workers share the cores: each gets cores // N (at least 1) in $MJXDART_CORES,
    which the release NLP's split then uses instead of every core of the machine."""
    from mjxdart.planning import release
    from mjxdart.runtime import cpu_cores

    started = []

    class FakeProcess:
        def __init__(self, cmd, env):
            started.append((cmd, env))
            self.pid = len(started)

        def wait(self):
            return 0

    monkeypatch.setattr(sweep.subprocess, "Popen", FakeProcess)
    monkeypatch.delenv("CUDA_VISIBLE_DEVICES", raising=False)
    monkeypatch.setenv(cpu_cores.CORES_ENV, "8")  # the parent's own share: 8 cores
    assert sweep.spawn_workers(["--out", "x"], 3, progress=lambda m: None) == 0
    assert [env[cpu_cores.CORES_ENV] for _, env in started] == ["2", "2", "2"]
    assert [env["CUDA_VISIBLE_DEVICES"] for _, env in started] == ["0", "1", "2"]
    assert [cmd[-1] for cmd, _ in started] == ["1/3", "2/3", "3/3"]
    started.clear()
    monkeypatch.setenv(cpu_cores.CORES_ENV, "2")
    sweep.spawn_workers(["--out", "x"], 4, progress=lambda m: None)
    assert {env[cpu_cores.CORES_ENV] for _, env in started} == {"1"}  # never 0
    # a worker's NLP splits over its share
    monkeypatch.setenv(cpu_cores.CORES_ENV, "1")
    assert cpu_cores.available_cores() == 1 and release.cpu_parts(512) == 1
    monkeypatch.setenv(cpu_cores.CORES_ENV, "3")
    assert release.cpu_parts(512) == 2  # 3 does not divide 512
    monkeypatch.setenv(cpu_cores.CORES_ENV, "junk")  # not a count: the machine's own cores
    assert cpu_cores.available_cores() == cpu_cores.machine_cores()


@pytest.mark.slow
def test_two_workers_solve_a_sweep_and_a_rerun_resumes_warm(tmp_path):
    """The real search, two boards 0.2 m apart, one per worker process; then one journal is removed
    and a one-worker rerun solves that board again, warm-started from the other."""
    import subprocess
    import sys

    out = tmp_path / "sw"
    base = [sys.executable, "-m", "mjxdart.cli", "sweep", "--out", str(out), "--x", "2.0", "--y", "-0.3", "-0.1", "2",
            "--z", "1.5", "--starts", "64", "--candidates", "4", "--refine", "2", "--json"]  # fmt: skip
    run = subprocess.run([*base, "--workers", "2"], capture_output=True, text=True, timeout=1500)
    assert run.returncode == 0, run.stderr[-2000:]
    summary = json.loads(run.stdout.strip().splitlines()[-1])
    assert summary["done"] == 2 and summary["missing"] == []
    recs = sweep.records(out)
    assert {r["shard"] for r in recs.values()} == {"1/2", "2/2"}
    for r in recs.values():
        assert r["warm_start"] is False and r["warm_from"] is None  # one board per worker: both cold
        assert r["error_mm"] is not None and np.isfinite(r["error_mm"])
        assert (out / "boards" / f"{r['index']:04d}" / "plan.json").exists()
    # drop the journal of a board whose neighbour kept release states to warm-start from
    keep = [r for r in recs.values() if len(r["release_states"])]
    assert keep, "no board kept a feasible release state"
    lost = next(r for r in recs.values() if r["index"] != keep[0]["index"])
    sweep.journal_path(out, *((0, 2) if lost["shard"] == "1/2" else (1, 2))).unlink()
    run = subprocess.run(base, capture_output=True, text=True, timeout=1500)
    assert run.returncode == 0, run.stderr[-2000:]
    redo = journal.read(sweep.journal_path(out, 0, 1))
    assert [r["index"] for r in redo] == [lost["index"]]
    assert redo[0]["warm_from"] == 1 - lost["index"] and redo[0]["warm_start"] in (True, "rejected")
    assert json.loads(run.stdout.strip().splitlines()[-1])["done"] == 2


def test_sweep_defaults_are_the_search_defaults():
    """sweep repeats throw's search options: their defaults must be SearchOptions' (as throw's are)."""
    from mjxdart.optim import search

    args = cli.build_parser().parse_args(["sweep"])
    o = search.SearchOptions()
    assert (args.refine, args.stall, args.candidates, args.starts, args.method, args.kind, args.speed_limit, args.physics_substeps) == (
        o.refine_iterations, o.stall_iterations, o.candidates, o.n_starts, o.method, o.kind, o.speed_limit, o.physics_substeps)  # fmt: skip
    assert len(sweep.grid(args.x, args.y, args.z)) == 9


def test_searchsolver_hardens_each_board_with_its_own_key(tmp_path, monkeypatch):
    """With noise, SearchSolver runs robust.harden_plan on the search's throw with fold_in(board key, 1),
    writes the HARDENED plan, and journals its error with the hardening's rollouts and wall time added
    and robust.report's record (stand-ins for the search, the hardening and the plan writer)."""
    import types

    import jax

    from mjxdart.io import plan_io
    from mjxdart.optim import robust, search
    from mjxdart.physics import board as board_mod
    from mjxdart.physics import rollout

    def result(err):
        flags = {f: False for f in rollout.FLAGS}
        return types.SimpleNamespace(error=err, hit_board=np.array([err, 0.0]), points=50, sector=25,
                                     ring=board_mod.INNER_BULL, valid=True, **flags)  # fmt: skip

    plan = types.SimpleNamespace(limit_report=types.SimpleNamespace(violated=()), release=types.SimpleNamespace(status="feasible"))
    calls, written = [], []

    def fake_solve(key, board, limits, options, drag, scene, log, warm_states=None):
        calls.append(("solve", np.asarray(key)))
        return plan, result(0.004), {"wall_s": 10.0, "rollouts": 100, "device": "fake", "release_states": np.zeros((1, 14)),
                                     "lanes": lanes}  # fmt: skip

    lanes = {"chosen": 0}  # the search's lanes go to the hardening's screen

    def fake_harden(p, r, noise, key, options, scene, drag, log, lanes_in):
        calls.append(("harden", np.asarray(key)))
        assert p is plan and float(r.error) == 0.004 and noise.release_timing == 1e-3 and lanes_in is lanes
        info = {"choice": "final mean", "validation": {"plan": 0.02, "best member": 0.012, "final mean": 0.009},
                "rollouts": 700, "wall_s": 50.0, "noise": {"release_timing_s": 1e-3}}  # fmt: skip
        return plan, result(0.006), info

    monkeypatch.setattr(search, "solve_throw", fake_solve)
    monkeypatch.setattr(robust, "harden_plan", fake_harden)
    monkeypatch.setattr(plan_io, "write_plan", lambda path, p, r, scene, drag: written.append((path, float(r.error))))
    solver = sweep.SearchSolver("paper", search.SearchOptions(), seed=3, noise=rollout.ThrowNoise(release_timing=1e-3),
                                robust_options=robust.RobustOptions(generations=2))  # fmt: skip
    rec = solver(5, np.array([2.0, -0.3, 1.5]), None, tmp_path / "boards" / "0005")
    board_key = jax.random.fold_in(jax.random.PRNGKey(3), 5)
    np.testing.assert_array_equal(calls[0][1], np.asarray(board_key))
    np.testing.assert_array_equal(calls[1][1], np.asarray(jax.random.fold_in(board_key, 1)))
    assert written == [(tmp_path / "boards" / "0005" / "plan.json", 0.006)]  # the hardened throw is saved
    assert rec["error_mm"] == pytest.approx(6.0) and rec["rollouts"] == 800 and rec["wall_s"] == pytest.approx(60.0)
    rb = rec["robust"]
    assert rb["choice"] == "final mean" and rb["search_error_mm"] == pytest.approx(4.0)
    assert rb["validation_fitness_mm"] == pytest.approx({"plan": 20.0, "best member": 12.0, "final mean": 9.0})
    assert sweep.noisy_error_mm(rec) == pytest.approx(9.0)
    json.dumps(rec | {"release_states": []}, allow_nan=False)  # the journal line is finite JSON
    assert "lanes" not in rec  # the search's lanes (device arrays) stay out of the journal


def test_sweep_summary_and_map_show_the_hardened_error(tmp_path):
    centres = sweep.grid([2.0, 2.2, 2], [-0.3], [1.5])

    def solver(index, centre, warm, board_dir):
        fit = {"plan": 30.0, "best member": None, "final mean": 8.0 + index}  # one validation missed: None
        return {"error_mm": 1.0, "score": "x", "clean": True, "rollouts": 1, "wall_s": 1.0, "device": "fake",
                "robust": {"choice": "plan" if index == 0 else "final mean", "objective": "mean",
                           "validation_fitness_mm": fit}}  # fmt: skip

    sweep.run_shard(centres, tmp_path, solver, progress=lambda s: None)
    s = sweep.write_summary(centres, tmp_path)
    assert s["robust_boards"] == 2 and s["robust_objective"] == "mean" and s["robust_kept_plan"] == 1
    assert s["noisy_error_mm_median"] == pytest.approx((30.0 + 9.0) / 2) and s["noisy_error_mm_max"] == pytest.approx(30.0)
    assert len(s["figures"]) == 1 and pathlib_exists(s["figures"][0])
    plain = sweep.summarise(centres, tmp_path, {0: {"error_mm": 1.0, "clean": True}})
    assert "robust_boards" not in plain  # a sweep without hardening has the summary it always had


def test_sweep_robust_options_are_checked_and_part_of_the_spec(tmp_path, capsys):
    with pytest.raises(SystemExit) as e:
        cli.main(["sweep", "--out", str(tmp_path / "a"), "--robust-timing", "0.5"])
    assert e.value.code == 2 and "--robust-timing" in capsys.readouterr().err and not (tmp_path / "a").exists()
    spec = {"centres": [[2.0, -0.3, 1.5]], "preset": "paper", "seed": 0, "options": {"n_starts": 512}}
    sweep.write_spec(tmp_path, spec)
    with pytest.raises(sweep.SweepError, match="another sweep"):  # hardening settings are part of the sweep
        sweep.write_spec(tmp_path, dict(spec, robust={"noise": {"release_timing": 0.001}}))


def test_remaining_seconds_leaves_out_the_compiling_first_board():
    assert sweep.remaining_seconds([100.0, 4.0, 6.0], 10) == 50.0
    assert sweep.remaining_seconds([80.0], 3) == 240.0
    assert sweep.remaining_seconds([80.0, 5.0], 0) is None
    assert sweep.remaining_seconds([], 4) is None
