"""Held C MuJoCo replays run by several processes at once: the converged check of several lanes.

Why: a held replay is one C MuJoCo throw on one core (0.3-1.1 s at 1/8-1/32 ms on the 2-core dev
host), and the search's lane pick (SearchOptions.pad_pick) checks up to check_lanes lanes with four
replays each. The replays are independent. `prefetch` runs the ones this process has not run yet in
worker processes, one per available core (cpu_cores.available_cores: a sweep worker's share), and
hands each row to held_hits' memo (c_reference.remember_replay); the checks that follow read them
there instead of stepping.

The workers (``python -m mjxdart.reference.replay_pool PARENT_PID``, not multiprocessing: a spawned
child re-runs the caller's unguarded script) are kept for the life of the process, so a sweep's later
boards skip their start (~5 s of imports). Each reads one job (a pickled replay) named on its stdin,
writes held_replay's result and answers "ok", with jax kept on the CPU (held_replay runs no jax). A
replay is the same float64 C computation in any process, so where it ran does not change a row
(tests/test_replay_pool.py compares them). A worker that fails or answers nothing is dropped and its
replay left to held_hits, which runs it in this process; one warning says so. Workers end with the
process (atexit), or within a second of its being killed (runtime.process.exit_when_orphaned).
"""

from __future__ import annotations

import atexit
import os
import pathlib
import pickle
import queue
import shutil
import subprocess
import sys
import tempfile
import threading
import traceback
import warnings

from mjxdart.reference import c_reference
from mjxdart.runtime import cpu_cores, process

_PACKAGE_ROOT = pathlib.Path(__file__).resolve().parents[2]  # the directory that holds mjxdart/
_WORKERS: list[subprocess.Popen] = []  # live workers, idle between prefetch calls
_LOCK = threading.Lock()
_TMP: pathlib.Path | None = None


def _start() -> subprocess.Popen | None:
    env = dict(os.environ, JAX_PLATFORMS="cpu")
    env[cpu_cores.CORES_ENV] = "1"
    env["PYTHONPATH"] = os.pathsep.join([str(_PACKAGE_ROOT)] + [p for p in [env.get("PYTHONPATH", "")] if p])
    try:
        return subprocess.Popen([sys.executable, "-m", "mjxdart.reference.replay_pool", str(os.getpid())],
                                stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL,
                                env=env, text=True)  # fmt: skip
    except OSError:
        return None


def _run_on(worker: subprocess.Popen, jobs: queue.Queue, results: dict, tmp: pathlib.Path, failed: list) -> None:
    """A parent thread: hands `worker` the jobs one at a time until the queue is empty or it fails."""
    while True:
        try:
            i, args = jobs.get_nowait()
        except queue.Empty:
            return
        inp, out = tmp / f"in{i}", tmp / f"out{i}"
        try:
            inp.write_bytes(pickle.dumps(args))
            worker.stdin.write(f"{inp} {out}\n")
            worker.stdin.flush()
            ok = worker.stdout.readline().strip() == "ok" and out.exists()
            if ok:
                results[i] = pickle.loads(out.read_bytes())
        except (OSError, EOFError, pickle.UnpicklingError):
            ok = False
        finally:
            for f in (inp, out):
                f.unlink(missing_ok=True)
        if not ok:
            failed.append(worker)
            return


def prefetch(jobs: list[tuple[tuple, tuple]], workers: int | None = None) -> int:
    """Runs `jobs` ((memo key, held_replay's arguments after its directory), c_reference.missing_replays)
    in up to `workers` worker processes (default cpu_cores.available_cores()) and keeps each row in
    held_hits' memo. Returns how many came back (0 with fewer than two workers or jobs: nothing is
    started, held_hits steps them here)."""
    global _TMP
    workers = min(int(workers or cpu_cores.available_cores()), len(jobs))
    if workers < 2:
        return 0
    with _LOCK:
        live = [w for w in _WORKERS if w.poll() is None]
        taken, _WORKERS[:] = live[:workers], live[workers:]
    taken += [w for w in (_start() for _ in range(workers - len(taken))) if w is not None]
    if _TMP is None:
        _TMP = pathlib.Path(tempfile.mkdtemp(prefix="mjxdart-replay-"))
    todo: queue.Queue = queue.Queue()
    for i, (_, args) in enumerate(jobs):
        todo.put((i, args))
    results, failed = {}, []
    threads = [threading.Thread(target=_run_on, args=(w, todo, results, _TMP, failed), daemon=True) for w in taken]
    try:
        for t in threads:
            t.start()
        for t in threads:
            t.join()
    finally:
        for w in failed:
            _stop(w)
        with _LOCK:
            _WORKERS.extend(w for w in taken if w not in failed and w.poll() is None)
    for i, (key, args) in enumerate(jobs):
        if i in results:
            c_reference.remember_replay(key, c_reference.replay_row(args[5], args[2], results[i]))
    if len(results) < len(jobs):
        warnings.warn(f"replay_pool: {len(jobs) - len(results)} of {len(jobs)} replays did not come back from "
                      "the worker processes; they run in this process instead", RuntimeWarning, stacklevel=2)  # fmt: skip
    return len(results)


def _stop(w: subprocess.Popen) -> None:
    try:
        if w.stdin and not w.stdin.closed:
            w.stdin.close()
    except OSError:
        pass
    if w.poll() is None:
        w.kill()
    w.wait()


@atexit.register
def shutdown() -> None:
    """Stops the idle workers and removes the job directory; run at exit too."""
    global _TMP
    with _LOCK:
        for w in _WORKERS:
            _stop(w)
        _WORKERS.clear()
        if _TMP is not None:
            shutil.rmtree(_TMP, ignore_errors=True)
            _TMP = None


def _serve(parent: int) -> None:
    """A worker's loop: for each line "IN OUT" on stdin, runs the pickled held_replay arguments in IN,
    writes the result to OUT and answers "ok"; ends at the end of stdin. A job that raises ends the
    worker (the parent runs that replay itself)."""
    process.exit_when_orphaned(parent)
    with tempfile.TemporaryDirectory(prefix="mjxdart-replay-scenes-") as scenes:
        while line := sys.stdin.readline():
            inp, out = line.split()
            process.answer_job(out, c_reference.held_replay(scenes, *pickle.loads(pathlib.Path(inp).read_bytes())))


if __name__ == "__main__":
    try:
        _serve(int(sys.argv[1]))
    except Exception:
        traceback.print_exc()
        sys.exit(1)
