"""The release NLP split over processes (mjxdart.planning.nlp_processes): a chunk solved by a worker process is
bit for bit the chunk solved in this process, rows stay in their places, a worker serves later solves
(started ahead by warm_up or kept from the last solve) and ends with this process, a failed worker
costs only time, and bad splits are refused naming the field."""

import os
import subprocess
import sys
import time
import warnings

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjxdart.physics import board as board_mod
from mjxdart.physics import flight, kinematics
from mjxdart.planning import nlp_processes, release
from mjxdart.planning.limits import get_limits


@pytest.fixture(scope="module")
def nlp(scene):
    chain, body = kinematics.chain_from_scene(scene), flight.dart_body_from_scene(scene)
    problem = jax.tree.map(jnp.asarray, release.ReleaseProblem.from_limits(get_limits("paper"), v_max=np.full(7, 8.0)))
    target = release.ReleaseTarget(board_mod.as_device(board_mod.default_board()), jnp.zeros(2))
    starts = release.starts(jax.random.PRNGKey(3), problem, chain, target, 8)
    # Few iterations: the same program structure (loops are loops), so the same compile, less solving.
    options = release.SolverOptions(outer_iterations=2, inner_iterations=5, descent_iterations=2, polish_iterations=2)
    return chain, body, problem, target, starts, options, release.make_solver(chain, body, options)


@pytest.fixture(autouse=True)
def no_workers_between_tests():
    nlp_processes.shutdown()
    yield
    nlp_processes.shutdown()


def test_a_chunk_solved_in_a_child_process_equals_the_chunk_solved_here(nlp):
    chain, body, problem, target, starts, options, solver = nlp
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)  # a child that failed would fall back with a warning
        split = nlp_processes.solve_in_processes(chain, body, problem, target, starts, 2, options, solver)
    for half, rows in ((starts[:4], slice(0, 4)), (starts[4:], slice(4, 8))):  # the program of the chunk's width
        here = solver(problem, target, half)
        for name, a, b in (("z", split.z, here.z), ("cost", split.cost, here.cost), ("mv", split.max_violation, here.max_violation)):
            np.testing.assert_array_equal(np.asarray(a[rows]), np.asarray(b), err_msg=name)
        for group in here.violations:
            np.testing.assert_array_equal(np.asarray(split.violations[group][rows]), np.asarray(here.violations[group]))
    assert not np.array_equal(np.asarray(split.z[:4]), np.asarray(split.z[4:]))  # the halves differ: no row copied


def test_a_warmed_up_worker_serves_solves_and_ends_with_shutdown(nlp):
    chain, body, problem, target, starts, options, solver = nlp
    nlp_processes.warm_up(1)
    assert nlp_processes.idle_workers() == 1
    (worker,) = nlp_processes._IDLE
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        first = nlp_processes.solve_in_processes(chain, body, problem, target, starts, 2, options, solver)
        # Another board: the same worker, its solver already compiled, solves the new problem.
        target2 = release.ReleaseTarget(board_mod.as_device(board_mod.board_at((2.5, 0.3, 1.5))), jnp.zeros(2))
        second = nlp_processes.solve_in_processes(chain, body, problem, target2, starts, 2, options, solver)
    assert nlp_processes._IDLE == [worker] and worker.jobs == 2  # no other process was started
    np.testing.assert_array_equal(np.asarray(second.z[4:]), np.asarray(solver(problem, target2, starts[4:]).z))
    assert not np.array_equal(np.asarray(first.z[4:]), np.asarray(second.z[4:]))
    pid = worker.proc.pid
    nlp_processes.shutdown()
    assert nlp_processes.idle_workers() == 0 and worker.proc.returncode is not None
    assert not os.path.exists(f"/proc/{pid}")  # ended and reaped


def test_a_failed_child_is_solved_here_with_a_warning(nlp, monkeypatch):
    chain, body, problem, target, starts, options, solver = nlp
    monkeypatch.setattr(nlp_processes.sys, "executable", "/nonexistent/python")  # the child cannot start
    with pytest.warns(RuntimeWarning, match="part 2 of 2: its process failed.*solving it here"):
        split = nlp_processes.solve_in_processes(chain, body, problem, target, starts, 2, options, solver)
    np.testing.assert_array_equal(np.asarray(split.z[4:]), np.asarray(solver(problem, target, starts[4:]).z))


def test_a_split_that_does_not_divide_the_starts_is_refused(nlp):
    chain, body, problem, target, starts, options, solver = nlp
    for bad in (3, 0, -2, 2.0):
        with pytest.raises(ValueError, match="parts: .*allowed an integer >= 1 dividing the 8 starts"):
            nlp_processes.solve_in_processes(chain, body, problem, target, starts, bad, options, solver)


def test_a_child_whose_parent_was_killed_ends_itself():
    """A SIGKILLed `mjxdart throw` cannot kill its NLP children: each watches its parent and exits."""
    child = (
        "import os, sys, time; from mjxdart.runtime import process; "
        "process.exit_when_orphaned(os.getppid(), 0.05); print('ready', flush=True); time.sleep(60)"
    )
    parent = (
        "import subprocess, sys, os; "
        f"p = subprocess.Popen([sys.executable, '-c', {child!r}], stdout=subprocess.PIPE, text=True); "
        "p.stdout.readline(); print(p.pid, flush=True); os.kill(os.getpid(), 9)"
    )
    out = subprocess.run([sys.executable, "-c", parent], capture_output=True, text=True, timeout=60)
    assert out.returncode == -9, out.stderr
    pid = int(out.stdout.split()[0])
    deadline = time.monotonic() + 10.0
    while os.path.exists(f"/proc/{pid}") and _state(pid) != "Z" and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not os.path.exists(f"/proc/{pid}") or _state(pid) == "Z", "the orphaned child is still running"


def _state(pid: int) -> str:
    try:
        return open(f"/proc/{pid}/stat").read().rsplit(")", 1)[1].split()[0]
    except OSError:
        return "gone"
