"""`mjxdart sweep --engine ray` (mjxdart.runs.ray_engine) on a local Ray cluster of 2 CPU workers: every
board once, the driver alone writing; a killed worker loses no board and solves none twice; a stopped
driver resumes; --deterministic gives the process backend's boards and warm starts; the Slurm dry run.

The scheduling tests use a solver that stands in for the search (it writes a plan file and returns
an outcome made from the board and its warm start, after a short sleep so that two workers overlap);
one test runs the real search on 4 boards with a tiny budget through both engines.
"""

import json
import os
import sys
import time

import numpy as np
import pytest
import ray  # in the [test] extra: these tests fail, not skip, without it

from mjxdart import cli
from mjxdart.io import journal
from mjxdart.runs import ray_engine, sweep

ray.cloudpickle.register_pickle_by_value(sys.modules[__name__])  # the workers cannot import this test module


class SleepySolver:
    """Stands in for sweep.SearchSolver in a Ray worker: writes board_dir/plan.json, sleeps, returns an
    outcome that records the board, the warm start it got and the worker's pid."""

    def __init__(self, sleep_s: float = 0.3):
        self.sleep_s = sleep_s

    def __call__(self, index, centre, warm, board_dir):
        time.sleep(self.sleep_s)
        board_dir.mkdir(parents=True, exist_ok=True)
        (board_dir / "plan.json").write_text(json.dumps({"index": index, "pid": os.getpid()}))
        warm_of = None if warm is None else float(np.asarray(warm)[0, 0])
        return {"error_mm": 1.0 + index, "score": "x", "clean": True, "warm_start": warm is not None, "rollouts": 1,
                "device": "fake", "release_states": np.full((2, 14), float(index)), "warm_of": warm_of,
                "cuda_visible": os.environ.get("CUDA_VISIBLE_DEVICES")}  # fmt: skip


CENTRES = sweep.grid([1.0, 1.3, 2], [-0.4, -0.1, 2], [1.2])  # 4 boards, 0.3 m apart


@pytest.fixture(scope="module")
def cluster():
    """One local Ray cluster for the module (2 CPUs, and 2 GPUs declared as resources so that the GPU
    actor path runs: Ray gives each GPU actor its own CUDA_VISIBLE_DEVICES; no GPU is used); the
    engine finds it initialised and keeps it."""
    ray.init(num_cpus=2, num_gpus=2, include_dashboard=False, log_to_driver=False, configure_logging=False,
             namespace="mjxdart-tests")  # fmt: skip
    yield
    ray.shutdown()


CPU_ACTORS = {"num_cpus": 1}  # the CPU worker path, on the module's cluster that also declares GPUs


def _journal(out):
    return journal.read(out / ray_engine.JOURNAL)


def test_every_board_is_solved_once_and_only_the_driver_writes(cluster, tmp_path):
    info = ray_engine.run_sweep(CENTRES, tmp_path, SleepySolver(), workers=2, progress=lambda s: None,
                                actor_options=CPU_ACTORS)
    recs = _journal(tmp_path)
    assert sorted(r["index"] for r in recs) == [0, 1, 2, 3]  # each once
    assert len({r["worker_pid"] for r in recs}) == 2  # both workers took boards
    for r in recs:  # the driver wrote each worker's plan file where the process backend puts it
        plan = json.loads((tmp_path / "boards" / f"{r['index']:04d}" / "plan.json").read_text())
        assert plan == {"index": r["index"], "pid": r["worker_pid"]}
    # the two boards handed out first (one per worker, nothing solved yet) start cold, every later one warm
    # from a finished board; which two finish last depends on the workers' start-up, so count, not order
    cold = [r for r in recs if r["warm_from"] is None]
    assert recs[0]["warm_from"] is None and len(cold) == 2
    assert all(r["warm_of"] == float(r["warm_from"]) for r in recs if r["warm_from"] is not None)
    assert [w["boards"] for w in info["workers"]] and sum(w["boards"] for w in info["workers"]) == 4
    assert all(0.0 <= w["idle_share"] < 1.0 for w in info["workers"]) and info["restarts"] == 0
    assert sweep.summarise(CENTRES, tmp_path)["done"] == 4


def test_a_killed_worker_loses_no_board_and_solves_none_twice(cluster, tmp_path):
    killed = []

    def kill_once(index, number, handle):
        if not killed and index == sweep.chain_order(CENTRES)[2]:  # the third board handed out, while it runs
            killed.append(index)
            ray.kill(handle, no_restart=True)

    info = ray_engine.run_sweep(CENTRES, tmp_path, SleepySolver(1.0), workers=2, progress=lambda s: None, on_submit=kill_once,
                                actor_options=CPU_ACTORS)
    recs = _journal(tmp_path)
    assert killed and info["restarts"] == 1
    assert sorted(r["index"] for r in recs) == [0, 1, 2, 3]  # the killed board once, by the new worker
    assert len({r["worker_pid"] for r in recs}) == 3  # two workers and the one that replaced the killed


def test_a_stopped_driver_resumes_from_the_journal(cluster, tmp_path):
    handed = []

    def stop_after_two(index, number, handle):
        handed.append(index)
        if len(handed) == 3:  # the third hand-out: two boards are in flight or done, stop the driver
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        ray_engine.run_sweep(CENTRES, tmp_path, SleepySolver(), workers=2, progress=lambda s: None, on_submit=stop_after_two,
                             actor_options=CPU_ACTORS)
    first = {r["index"] for r in _journal(tmp_path)}
    assert len(first) < 4
    again = ray_engine.run_sweep(CENTRES, tmp_path, SleepySolver(), workers=2, progress=lambda s: None, actor_options=CPU_ACTORS)
    assert {r["index"] for r in again["new"]} == {0, 1, 2, 3} - first  # only what was missing
    assert sorted(r["index"] for r in _journal(tmp_path)) == [0, 1, 2, 3]


def test_deterministic_gives_the_process_backends_assignment_and_warm_starts(cluster, tmp_path):
    ray_engine.run_sweep(CENTRES, tmp_path / "ray", SleepySolver(0.0), workers=2, deterministic=True, progress=lambda s: None,
                         actor_options=CPU_ACTORS)
    by_proc = {}
    for k in (0, 1):  # the process backend, --workers 2: shard k of 2, both starting on an empty journal
        sweep.run_shard(CENTRES, tmp_path / f"proc{k}", SleepySolver(0.0), k, 2, progress=lambda s: None)
        by_proc.update(sweep.records(tmp_path / f"proc{k}"))
    by_ray = {r["index"]: r for r in _journal(tmp_path / "ray")}
    assert sorted(by_ray) == sorted(by_proc) == [0, 1, 2, 3]
    for i in range(4):
        assert by_ray[i]["warm_from"] == by_proc[i]["warm_from"] and by_ray[i]["warm_of"] == by_proc[i]["warm_of"]
        k = int(by_proc[i]["shard"].split("/")[0])
        assert by_ray[i]["shard"] == f"ray worker {k}/2"


def test_on_a_cluster_with_gpus_each_worker_gets_its_own_gpu(cluster, tmp_path):
    """The default actor options on a cluster with GPUs: one GPU per worker, a different one each."""
    ray_engine.run_sweep(CENTRES, tmp_path, SleepySolver(), workers=2, progress=lambda s: None)
    by_pid = {r["worker_pid"]: r["cuda_visible"] for r in _journal(tmp_path)}
    assert len(by_pid) == 2 and sorted(by_pid.values()) == ["0", "1"]


def test_sweep_cli_checks_the_engine_options(tmp_path, capsys):
    assert cli.main(["sweep", "--deterministic", "--out", str(tmp_path / "a")]) == 2
    assert "--deterministic" in capsys.readouterr().err
    assert cli.main(["sweep", "--address", "127.0.0.1:1", "--out", str(tmp_path / "b")]) == 2
    assert "--address" in capsys.readouterr().err
    assert cli.main(["sweep", "--engine", "ray", "--shard", "1/2", "--out", str(tmp_path / "c")]) == 2
    assert "--shard" in capsys.readouterr().err


def test_slurm_dry_run_prints_a_job_array_of_shards(tmp_path, capsys):
    out = tmp_path / "sw"
    assert cli.main(["sweep", "--x", "1.0", "1.4", "3", "--starts", "64", "--slurm", "4", "--out", str(out)]) == 0
    script = capsys.readouterr().out.splitlines()
    assert script[0] == "#!/bin/bash" and "#SBATCH --array=1-4" in script
    run = next(line for line in script if line.startswith("mjxdart sweep"))
    assert "--shard ${SLURM_ARRAY_TASK_ID}/4" in run and f"--out {out}" in run and "--starts 64" in run
    assert "--slurm" not in run and not out.exists()  # a dry run: nothing made


@pytest.mark.slow
def test_the_real_search_gives_the_same_boards_through_both_engines(tmp_path):
    """4 boards, a tiny search budget, 2 workers: `--engine ray --deterministic` and the process backend
    (`--workers 2`) solve the same boards, each once, from the same warm starts. Slow: 5 min 41 s on
    the 2-core dev host (four processes compile the search)."""
    import subprocess

    base = [sys.executable, "-m", "mjxdart.cli", "sweep", "--x", "1.0", "1.3", "2", "--y", "-0.4", "-0.1", "2", "--z", "1.2",
            "--starts", "16", "--candidates", "2", "--refine", "1", "--no-check", "--json"]  # fmt: skip
    runs = {}
    for name, extra in (("proc", ["--workers", "2"]), ("ray", ["--engine", "ray", "--workers", "2", "--deterministic"])):
        r = subprocess.run([*base, *extra, "--out", str(tmp_path / name)], capture_output=True, text=True, timeout=1500)
        assert r.returncode == 0, r.stderr[-3000:]
        assert json.loads(r.stdout.strip().splitlines()[-1])["done"] == 4
        runs[name] = sweep.records(tmp_path / name)
    assert sorted(runs["ray"]) == sorted(runs["proc"]) == [0, 1, 2, 3]
    assert len(_journal(tmp_path / "ray")) == 4
    for i in range(4):
        assert runs["ray"][i]["warm_from"] == runs["proc"][i]["warm_from"]
        assert (tmp_path / "ray" / "boards" / f"{i:04d}" / "plan.json").exists()
