"""Held replays in worker processes (mjxdart.reference.replay_pool): the same rows as in this process,
handed to held_hits' memo, and a failed worker costs time, not the check."""

import pathlib
import subprocess
import sys

import numpy as np
import pytest

from mjxdart.io import plan_io
from mjxdart.reference import c_reference, convergence, replay_pool

PLAN = pathlib.Path(__file__).resolve().parent.parent / "experiments" / "results" / "converged_plan_1.25m_cpu.json"


def _no_stepping(*args, **kwargs):
    raise AssertionError("held_hits stepped a replay the pool had run")


def test_pooled_replays_equal_the_replays_here_and_fill_the_memo(monkeypatch, tmp_path):
    d = plan_io.read_plan(PLAN)
    monkeypatch.setattr(c_reference, "_REPLAYS", {})
    here = c_reference.held_hits(d, [8, 16], tmp_path)
    monkeypatch.setattr(c_reference, "_REPLAYS", {})
    jobs = c_reference.missing_replays(d, [8, 16]) + c_reference.missing_replays(d, [8], pad_time_constant=0.004)
    assert len(jobs) == 3
    assert replay_pool.prefetch(jobs, workers=2) == 3
    monkeypatch.setattr(c_reference, "c_mujoco_hit", _no_stepping)
    pooled = c_reference.held_hits(d, [8, 16], tmp_path)
    assert pooled == here  # the same float64 C computation in another process
    soft = c_reference.held_hits(d, [8], tmp_path, pad_time_constant=0.004)[0]
    assert np.linalg.norm(np.subtract(soft["hit_board_m"], here[0]["hit_board_m"])) > 1e-5  # the variant ran
    assert c_reference.missing_replays(d, [8, 16]) == []
    assert replay_pool.prefetch(jobs[:1], workers=2) == 0  # one job: nothing is started
    # what check_plan needs beyond those (1/32 ms, 4 ms pads at 1/16 ms) runs in the pool: it steps nothing
    assert convergence.prefetch_checks([d], workers=2) == 2
    check = convergence.check_plan(d)
    assert check["converged"] and check["pad_sensitivity"]["shift_m"] < 6.35e-3
    replay_pool.shutdown()


def test_a_worker_that_dies_leaves_its_replays_to_this_process(monkeypatch, tmp_path):
    d = plan_io.read_plan(PLAN)
    monkeypatch.setattr(c_reference, "_REPLAYS", {})

    def dead_worker():  # exits at once: answers nothing
        return subprocess.Popen([sys.executable, "-c", "pass"], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)

    monkeypatch.setattr(replay_pool, "_start", dead_worker)
    jobs = c_reference.missing_replays(d, [8, 16])
    with pytest.warns(RuntimeWarning, match="2 of 2 replays did not come back"):
        assert replay_pool.prefetch(jobs, workers=2) == 0
    assert len(c_reference.missing_replays(d, [8, 16])) == 2
    rows = c_reference.held_hits(d, [8, 16], tmp_path)  # stepped here instead
    assert all(np.isfinite(r["hit_board_m"]).all() for r in rows)
    replay_pool.shutdown()
