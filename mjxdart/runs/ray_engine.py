"""Board sweeps on a Ray cluster: one long-lived actor per worker, boards handed out as actors free up.

`mjxdart sweep --engine ray [--address ADDR] [--workers N]` (and `run_sweep` from Python) runs the
same boards with the same solver (sweep.SearchSolver) as the process backend, on Ray actors instead
of `--shard` processes:

* One actor per worker (per GPU where the cluster has GPUs, else per CPU worker). Each imports jax and
  MJX once and keeps its compiled programs for every board it solves (the persistent compile cache
  lets later actors on the same kind of device load what the first compiled).
* Load balancing: boards go, in the sweep's nearest-neighbour order (sweep.chain_order), to whichever
  actor is free, each warm-started from the nearest board already solved ANYWHERE in the sweep
  (sweep.warm_source over every finished board, the journal's included).
* The driver alone writes: an actor solves into a private temporary folder and returns the board's
  journal record and its plan.json text; the driver writes `OUT/boards/NNNN/plan.json` and appends the
  record to `OUT/sweep-ray-of-1.jsonl` (mjxdart.io.journal, fsynced). No filesystem is shared with the
  workers, so the cluster's hosts need none.
* A worker that dies (its process killed, its node lost) loses only the board it held: the driver
  starts a new actor and hands that board out again, up to MAX_TRIES times. A driver that is stopped
  and rerun on the same OUT resumes: boards in any journal of OUT are not solved again.

Reproducibility: a board's PRNG key is fold_in(PRNGKey(seed), index) whatever solves it, but its warm
start depends on which boards had finished when it was handed out, i.e. on the order the actors
finish, so two balanced runs can differ board by board (within the search's goal, not in its
settings). `deterministic=True` (`--deterministic`) gives up balancing for a fixed assignment: actor k
solves shard k of N (sweep.shard_indices) in order, warm-starting only from its own shard and from the
journal found at the start, exactly as `mjxdart sweep --workers N` does, so the boards get the same
warm starts and keys, and the same results, as the process backend with the same N.
"""

from __future__ import annotations

import dataclasses
import json
import os
import pathlib
import tempfile
import time
from collections.abc import Callable

import numpy as np

from mjxdart.io import journal, plan_io
from mjxdart.runs import sweep as sweep_mod
from mjxdart.runtime import cpu_cores
from mjxdart.runtime.progress import bar

JOURNAL = "sweep-ray-of-1.jsonl"  # matches sweep.records' glob, beside any --shard journals
WORKERS_FILE = "ray_workers.json"  # the last run's per-worker boards, busy time and idle share
MAX_TRIES = 3  # times one board is handed out before the sweep gives up on it (each try a dead worker)


class RayUnavailable(sweep_mod.SweepError):
    """Ray is not installed, or no cluster is reachable at the given address."""


def _ray():
    try:
        import ray
    except ImportError:
        raise RayUnavailable("--engine ray: Ray is not installed; pip install -e '.[ray]'") from None
    return ray


class BoardWorker:
    """The actor: one process that solves boards with one solver (sweep.SearchSolver or any picklable
    callable of its signature) and keeps its compiled programs between them."""

    def __init__(self, solver, cores: int | None = None):
        if cores is not None:
            os.environ[cpu_cores.CORES_ENV] = str(cores)  # this worker's share of a CPU host (release.cpu_parts)
        from mjxdart import _import_mjx_quietly
        from mjxdart.runtime import compile_cache
        from mjxdart.runtime.process import configure_process

        configure_process()
        _import_mjx_quietly()
        compile_cache.enable(compile_cache.cache_dir())
        self.solver = solver

    def pid(self) -> int:
        return os.getpid()

    def solve(self, index: int, centre, warm_states) -> tuple[dict, str]:
        """(journal outcome of board `index`, its plan.json text): solved in a private folder that is
        removed afterwards, so nothing is left on the worker's host."""
        with tempfile.TemporaryDirectory(prefix="mjxdart-board-") as tmp:
            board_dir = pathlib.Path(tmp) / f"{index:04d}"
            t0 = time.perf_counter()
            rec = self.solver(index, np.asarray(centre, float), None if warm_states is None else np.asarray(warm_states, float), board_dir)
            rec.setdefault("wall_s", round(time.perf_counter() - t0, 1))
            rec["release_states"] = np.asarray(rec.get("release_states", np.zeros((0, 14))), float).tolist()  # picklable
            rec["worker_pid"] = os.getpid()
            return rec, (board_dir / "plan.json").read_text()


@dataclasses.dataclass
class _Actor:
    handle: object
    number: int  # 0-based, stable across restarts (the shard it owns when deterministic)
    busy_s: float = 0.0
    started: float = dataclasses.field(default_factory=time.perf_counter)


def run_sweep(centres: np.ndarray, out: str | os.PathLike, solver, workers: int = 2, address: str | None = None,
              deterministic: bool = False, progress: Callable[[str], None] = print,
              actor_options: dict | None = None, on_submit: Callable[[int, int, object], None] | None = None) -> dict:  # fmt: skip
    """Solves every board of `centres` (n, 3) m that no journal of OUT holds, on `workers` Ray actors.

    solver: solve_board(index, centre (3,), warm_states (m, 14) or None, board_dir) -> outcome dict,
      writing board_dir/plan.json (sweep.SearchSolver); pickled to each actor.
    address: a running cluster's address (ray.init's); None starts a local one for this call.
    deterministic: fixed shards instead of load balancing (module docstring).
    actor_options: Ray options of each actor (default: num_gpus=1 where the cluster has GPUs).
    on_submit(board index, actor number, actor handle): called as each board is handed out (tests use
      it to kill a worker mid-board).
    Returns {"new": records appended, "workers": per actor {"number", "busy_s", "alive_s", "idle_share",
      "boards"}, "restarts": dead workers replaced, "wall_s"}. Raises sweep.SweepError when a board has
      failed MAX_TRIES times (the boards finished so far are kept in the journal)."""
    ray = _ray()
    out = pathlib.Path(out)
    t_start = time.perf_counter()
    started_here = not ray.is_initialized()
    if started_here:
        try:
            if address is None:
                ray.init(num_cpus=max(workers, 1), include_dashboard=False, log_to_driver=False,
                         configure_logging=False, namespace="mjxdart")  # fmt: skip
            else:
                ray.init(address=address, log_to_driver=False, configure_logging=False, namespace="mjxdart")
        except (ConnectionError, RuntimeError, ValueError) as e:
            raise RayUnavailable(f"--address: no Ray cluster at {address!r} ({e})") from None
    try:
        return _run(ray, np.asarray(centres, float), out, solver, workers, deterministic, progress, actor_options,
                    on_submit, t_start)  # fmt: skip
    finally:
        if started_here:
            ray.shutdown()


def _run(ray, centres, out, solver, workers, deterministic, progress, actor_options, on_submit, t_start) -> dict:
    from ray.exceptions import RayActorError, WorkerCrashedError

    if actor_options is None:
        gpus = ray.cluster_resources().get("GPU", 0)
        actor_options = {"num_gpus": 1, "num_cpus": 1} if gpus >= 1 else {"num_cpus": 1}
    cores = None if actor_options.get("num_gpus") else cpu_cores.worker_share(workers)
    remote = ray.remote(max_restarts=0, max_task_retries=0)(BoardWorker).options(**actor_options)
    solved = sweep_mod.records(out)  # the journal at the start: every board found there is done
    at_start = dict(solved)
    if deterministic:  # one queue and one warm-start pool per worker, as the process backend's shards
        queues = [[i for i in sweep_mod.shard_indices(centres, k, workers) if i not in solved] for k in range(workers)]
        pools = [dict(at_start) for _ in range(workers)]
    else:  # one queue in chain order and one pool, every finished board, for all
        queues, pools = [[i for i in sweep_mod.chain_order(centres) if i not in solved]], [solved]
    queue_of = lambda a: queues[a.number if deterministic else 0]  # noqa: E731
    pool_of = lambda a: pools[a.number if deterministic else 0]  # noqa: E731
    todo_n = sum(len(q) for q in queues)
    progress(f"ray: {len(centres)} boards, {len(centres) - todo_n} already in the journals, {todo_n} to solve on "
             f"{workers} {'GPU' if actor_options.get('num_gpus') else 'CPU'} workers"
             f"{' (fixed shards: --deterministic)' if deterministic else ' (load-balanced)'}")  # fmt: skip
    actors = [_Actor(remote.remote(solver, cores), k) for k in range(workers)]
    tries: dict[int, int] = {}
    pending: dict = {}  # ObjectRef -> (actor, board index, warm source, submit time)
    new, restarts, done_by = [], 0, {}

    def submit(a: _Actor) -> bool:
        q, pool = queue_of(a), pool_of(a)
        if not q:
            return False
        i = q.pop(0)
        src = sweep_mod.warm_source(i, centres, pool)
        warm = None if src is None else np.asarray(pool[src]["release_states"], float)
        tries[i] = tries.get(i, 0) + 1
        ref = a.handle.solve.remote(i, centres[i].tolist(), None if warm is None else warm.tolist())
        pending[ref] = (a, i, src, time.perf_counter())
        if on_submit is not None:
            on_submit(i, a.number, a.handle)
        return True

    for a in actors:
        submit(a)
    while pending:
        ready, _ = ray.wait(list(pending), num_returns=1)
        ref = ready[0]
        a, i, src, t_sub = pending.pop(ref)
        try:
            outcome, plan_text = ray.get(ref)
        except (RayActorError, WorkerCrashedError) as e:
            restarts += 1
            if tries[i] >= MAX_TRIES:
                raise sweep_mod.SweepError(f"board #{i}: its worker died {tries[i]} times ({type(e).__name__}); the "
                                           "boards finished so far are in the journal, rerun to resume") from None  # fmt: skip
            progress(f"ray: worker {a.number + 1} died on board #{i} ({type(e).__name__}); a new worker takes it again")
            queue_of(a).insert(0, i)
            a.handle = remote.remote(solver, cores)  # the same worker slot: its busy and alive time go on
            submit(a)
            continue
        a.busy_s += time.perf_counter() - t_sub
        board_dir = out / "boards" / f"{i:04d}"
        plan_io.atomic_write_text(board_dir / "plan.json", plan_text)
        rec = sweep_mod.board_record(i, centres, outcome, f"ray worker {a.number + 1}/{len(actors)}", src)
        journal.append(out / JOURNAL, rec)
        solved[i] = rec
        pool_of(a)[i] = rec  # (the same dict as `solved` when balanced)
        done_by[a.number] = done_by.get(a.number, 0) + 1
        new.append(rec)
        left = sweep_mod.remaining_seconds([r["wall_s"] for r in new], todo_n - len(new))
        progress(f"ray: {bar(len(new), todo_n, 12)} worker {a.number + 1}: {sweep_mod.board_line(rec, centres)}"
                 f"{'' if left is None else f'; ~{left / max(len(actors), 1):.0f} s left'}")  # fmt: skip
        submit(a)
    end = time.perf_counter()
    stats = [{"number": a.number + 1, "busy_s": round(a.busy_s, 1), "alive_s": round(end - a.started, 1),
              "idle_share": round(1.0 - a.busy_s / max(end - a.started, 1e-9), 3), "boards": done_by.get(a.number, 0)}
             for a in actors]  # fmt: skip
    for a in actors:
        ray.kill(a.handle)
    info = {"workers": stats, "restarts": restarts, "wall_s": round(end - t_start, 1), "deterministic": deterministic}
    plan_io.atomic_write_text(out / WORKERS_FILE, json.dumps(info, indent=1))
    return {"new": new, **info}
