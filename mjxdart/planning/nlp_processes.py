"""The release NLP's multi-starts solved by several processes at once on a CPU-only machine.

Why: one call of the vmapped solver (release.make_solver) keeps only ~1.2 of 2 cores busy (its
L-BFGS loops run outside the vmap over starts, on small arrays), so on the 2-core CPU the main job's
512-start solve took ~216 s of its 331 s (docs/history-benchmarks-1ms.md). Concurrent calls from threads of one
process halved the solve, but two of them deadlocked in the slow suite (both parts' threads idle
in block_until_ready for 50 minutes): executions of one XLA:CPU client share its thread
pools. Processes share nothing: the parent solves the first chunk of the starts itself while
`parts - 1` worker processes solve the others.

The workers (``python -m mjxdart.planning.nlp_processes PARENT_PID``) are kept for the life of the parent
process: one reads a job (a pickled chunk) named on its stdin, solves it, writes the result and
answers "ok" on its stdout, then waits for the next. So a worker imports jax once, and compiles the
solver once per (chain, dart, solver options, x64): a sweep's later targets skip that (~28 s a target
on the 2-core CPU). `warm_up(n)` starts workers ahead of the first solve (`mjxdart throw` does so
at its start: a worker's imports, ~6 s, then overlap the parent's own start instead of delaying the
NLP).

Every process compiles the same program, the solver at the chunk's width (jax's persistent compile
cache, when the parent has it on, is shared), so a chunk's result does not depend on which process
solved it (tests/test_nlp_processes.py checks bit equality). It can differ from one call over all
the starts by float32 rounding: another width is another compilation.

A worker that fails (cannot start, dies, writes no result) costs time, not the result: its chunk is
solved in the parent afterwards, with a warning that quotes the worker's stderr, and the worker is
dropped. Workers busy when the parent is interrupted are killed, idle ones when it exits (atexit),
and each ends itself within a second if the parent is killed (runtime.process.exit_when_orphaned;
a killed parent leaves its temporary directory, mjxdart-nlp-*, a few kB of pickled inputs, in the
system's temporary folder).
"""

from __future__ import annotations

import atexit
import dataclasses
import os
import pathlib
import pickle
import shutil
import subprocess
import sys
import tempfile
import threading
import traceback
import warnings

import jax
import jax.numpy as jnp

from mjxdart.physics import flight, kinematics
from mjxdart.planning import release
from mjxdart.runtime import compile_cache, cpu_cores, process

_PACKAGE_ROOT = pathlib.Path(__file__).resolve().parents[2]  # the directory that holds mjxdart/


@dataclasses.dataclass
class _Worker:
    """One worker process: `cores` is the core share it was started with (its XLA thread pools)."""

    proc: subprocess.Popen | None
    cores: int
    err: pathlib.Path
    jobs: int = 0

    def alive(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def stop(self) -> None:
        """Ends the process (killed: an idle worker holds nothing but compiled solvers)."""
        if self.proc is None:
            return
        try:
            if self.proc.stdin and not self.proc.stdin.closed:
                self.proc.stdin.close()
        except OSError:
            pass
        if self.proc.poll() is None:
            self.proc.kill()
        self.proc.wait()

    def stderr_tail(self, lines: int = 5) -> str:
        try:
            return " | ".join(self.err.read_text(errors="replace").strip().splitlines()[-lines:])
        except OSError:
            return ""


_IDLE: list[_Worker] = []  # workers waiting for a job, in this process
_LOCK = threading.Lock()
_TMP: pathlib.Path | None = None  # this process's job directory, made at the first worker's start


def _new_file(prefix: str, suffix: str = "") -> pathlib.Path:
    """A new empty file in this process's job directory (made at the first call)."""
    global _TMP
    if _TMP is None:
        _TMP = pathlib.Path(tempfile.mkdtemp(prefix="mjxdart-nlp-"))
    fd, path = tempfile.mkstemp(prefix=prefix, suffix=suffix, dir=_TMP)
    os.close(fd)
    return pathlib.Path(path)


def _spawn(cores: int) -> _Worker:
    env = dict(os.environ, JAX_PLATFORMS="cpu")
    env[cpu_cores.CORES_ENV] = str(cores)  # the worker's XLA thread pools: its share of the cores
    env["PYTHONPATH"] = os.pathsep.join([str(_PACKAGE_ROOT)] + [p for p in [env.get("PYTHONPATH", "")] if p])
    err = _new_file("worker-", ".err")
    with open(err, "wb") as err_file:
        try:
            proc = subprocess.Popen(
                [sys.executable, "-m", "mjxdart.planning.nlp_processes", str(os.getpid())],
                stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=err_file, env=env, text=True,
            )  # fmt: skip
        except OSError as e:
            proc = None
            err.write_text(f"could not start: {e}")
    return _Worker(proc, cores, err)


def warm_up(workers: int, cores: int | None = None) -> None:
    """Starts worker processes until `workers` are idle (none are stopped), each with `cores` cores
    (default: the share of a split into workers + 1 processes, cpu_cores.worker_share), without
    waiting for their imports. Call it early where a split solve will follow (release.cpu_parts)."""
    cores = cores or cpu_cores.worker_share(workers + 1)
    with _LOCK:
        n_ready = sum(1 for w in _IDLE if w.alive() and w.cores == cores)
        _IDLE.extend(_spawn(cores) for _ in range(max(0, workers - n_ready)))


def _take(workers: int, cores: int) -> list[_Worker]:
    """`workers` workers with `cores` cores: idle ones first (others of the wrong share or dead are
    stopped), new ones for the rest."""
    with _LOCK:
        keep = [w for w in _IDLE if w.alive() and w.cores == cores]
        for w in _IDLE:
            if w not in keep:
                w.stop()
        _IDLE[:] = keep[workers:]
        taken = keep[:workers]
    return taken + [_spawn(cores) for _ in range(workers - len(taken))]


@atexit.register
def shutdown() -> None:
    """Stops the idle workers and removes the job directory; run at exit too."""
    global _TMP
    with _LOCK:
        for w in _IDLE:
            w.stop()
        _IDLE.clear()
        if _TMP is not None:
            shutil.rmtree(_TMP, ignore_errors=True)
            _TMP = None


def idle_workers() -> int:
    """How many live workers wait for a job."""
    with _LOCK:
        return sum(1 for w in _IDLE if w.alive())


def solve_in_processes(
    chain: kinematics.ArmChain,
    body: flight.DartBody,
    problem: release.ReleaseProblem,
    target: release.ReleaseTarget,
    starts: jax.Array,
    parts: int,
    options: release.SolverOptions | None = None,
    solver=None,
) -> release.StartResults:
    """release.make_solver(chain, body, options or SolverOptions())(problem, target, starts) with the starts (n, 14)
    split into `parts` equal chunks, solved concurrently by this process (the first chunk, with
    `solver` if given: it must be that same solver) and parts - 1 worker processes; results in
    the order of the starts. parts == 1 is the one call. CPU backend only (on an accelerator one call
    fills the device; release.cpu_parts returns 1 there)."""
    n = int(starts.shape[0])
    if not (isinstance(parts, int) and parts >= 1 and n % parts == 0):
        raise ValueError(f"parts: {parts!r}, allowed an integer >= 1 dividing the {n} starts")
    options = options or release.SolverOptions()
    solver = solver or release.make_solver(chain, body, options)
    if parts == 1:
        return solver(problem, target, starts)
    if jax.default_backend() != "cpu":
        raise ValueError(f"parts: {parts}, allowed only 1 on the {jax.default_backend()} backend (split on a CPU only)")
    chunks = jnp.split(starts, parts)
    x64 = bool(jax.config.jax_enable_x64)
    shared = dict(
        spec=pickle.dumps((chain, body, options, x64)),  # the worker's solver cache key and its makings
        problem=problem,
        target=target,
        cache_dir=jax.config.jax_compilation_cache_dir,
        cache_min_s=float(jax.config.jax_persistent_cache_min_compile_time_secs),
    )
    workers = _take(parts - 1, cpu_cores.worker_share(parts))
    jobs, done = [], []
    try:
        for i, w in enumerate(workers, start=1):
            inp = _new_file(f"in{i}-")
            out = inp.with_name("out" + inp.name[2:])
            inp.write_bytes(pickle.dumps(dict(shared, starts=chunks[i])))
            sent = False
            if w.alive():
                try:
                    w.proc.stdin.write(f"{inp} {out}\n")
                    w.proc.stdin.flush()
                    sent = True
                except OSError:
                    pass
            jobs.append((i, w, inp, out, sent))
        results = [None] * parts
        results[0] = jax.block_until_ready(solver(problem, target, chunks[0]))
        for i, w, inp, out, sent in jobs:
            reply = w.proc.stdout.readline().strip() if sent else ""
            if reply == "ok" and out.exists():
                results[i] = pickle.loads(out.read_bytes())
                w.jobs += 1
                done.append(w)
            else:
                w.stop()
                code = None if w.proc is None else w.proc.returncode
                warnings.warn(
                    f"release NLP part {i + 1} of {parts}: its process failed (exit {code}); solving it here "
                    f"instead. {w.stderr_tail()}",
                    RuntimeWarning,
                    stacklevel=2,
                )
                results[i] = jax.block_until_ready(solver(problem, target, chunks[i]))
            for f in (inp, out):
                f.unlink(missing_ok=True)
    finally:
        for w in workers:
            if w not in done:
                w.stop()  # interrupted mid-solve, or failed: never reused
        with _LOCK:
            _IDLE.extend(done)
    return jax.tree.map(lambda *xs: jnp.concatenate([jnp.asarray(x) for x in xs]), *results)


def _serve(parent: int) -> None:
    """A worker's loop: for each line "IN OUT" on stdin, solves the pickled chunk in IN (the inputs of
    solve_in_processes), writes its StartResults to OUT and answers "ok"; ends at the end of stdin.
    A job that raises ends the worker (traceback on stderr): the parent solves that chunk itself."""
    process.exit_when_orphaned(parent)
    solvers, cache_dir = {}, None
    jax.devices()  # the CPU client's start, while the parent is still on its way to the NLP
    while line := sys.stdin.readline():
        inp, out = line.split()
        job = pickle.loads(pathlib.Path(inp).read_bytes())
        if job["cache_dir"] and job["cache_dir"] != cache_dir:
            compile_cache.enable(pathlib.Path(job["cache_dir"]), job["cache_min_s"])
            cache_dir = job["cache_dir"]
        if job["spec"] not in solvers:
            chain, body, options, x64 = pickle.loads(job["spec"])
            jax.config.update("jax_enable_x64", x64)
            solvers[job["spec"]] = (x64, release.make_solver(chain, body, options))
        x64, solver = solvers[job["spec"]]
        jax.config.update("jax_enable_x64", x64)
        process.answer_job(out, jax.block_until_ready(solver(job["problem"], job["target"], job["starts"])))


if __name__ == "__main__":
    try:
        _serve(int(sys.argv[1]))
    except Exception:
        traceback.print_exc()
        sys.exit(1)
