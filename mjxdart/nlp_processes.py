"""The release NLP's multi-starts solved by several processes at once on a CPU-only machine.

Why: one call of the vmapped solver (release.make_solver) keeps only ~1.2 of 2 cores busy (its
L-BFGS loops run outside the vmap over starts, on small arrays), so on the 2-core CPU the main job's
512-start solve took ~216 s of its 331 s (benchmarks/README.md). Concurrent calls from threads of one
process halved the solve, but two of them deadlocked in the slow suite (2026-12-18: both parts'
threads idle in block_until_ready for 50 minutes): executions of one XLA:CPU client share its thread
pools. Processes share nothing: the parent solves the first chunk of the starts itself while
`parts - 1` child processes (``python -m mjxdart.nlp_processes IN OUT PARENT_PID``) solve the others.

Every process compiles the same program, the solver at the chunk's width (concurrently; jax's
persistent compile cache, when the parent has it on, is shared), so a chunk's result does not depend
on which process solved it (tests/test_nlp_processes.py checks bit equality). It can differ from one
call over all the starts by float32 rounding: another width is another compilation.

A child that fails (cannot start, dies, writes no result) costs time, not the result: its chunk is
solved in the parent afterwards, with a warning that quotes the child's stderr. The children are
killed if the parent is interrupted, and end themselves within a second if it is killed (a killed
parent leaves its temporary directory, mjxdart-nlp-*, a few kB of pickled inputs, in the system's
temporary folder).
"""

from __future__ import annotations

import os
import pathlib
import pickle
import subprocess
import sys
import tempfile
import threading
import time
import warnings

import jax
import jax.numpy as jnp

from mjxdart import compile_cache, cpu_cores, flight, kinematics, release

_PACKAGE_ROOT = pathlib.Path(__file__).resolve().parents[1]  # the directory that holds mjxdart/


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
    `solver` if given: it must be that same solver) and parts - 1 child processes; results in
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
    shared = dict(
        chain=chain,
        body=body,
        options=options,
        problem=problem,
        target=target,
        x64=bool(jax.config.jax_enable_x64),
        cache_dir=jax.config.jax_compilation_cache_dir,
        cache_min_s=float(jax.config.jax_persistent_cache_min_compile_time_secs),
    )
    env = dict(os.environ, JAX_PLATFORMS="cpu")
    env[cpu_cores.CORES_ENV] = str(cpu_cores.worker_share(parts))  # each process its share of the cores
    env["PYTHONPATH"] = os.pathsep.join([str(_PACKAGE_ROOT)] + [p for p in [env.get("PYTHONPATH", "")] if p])
    with tempfile.TemporaryDirectory(prefix="mjxdart-nlp-") as tmp:
        tmp = pathlib.Path(tmp)
        children = []
        try:
            for i in range(1, parts):
                inp, out, err = (tmp / f"{name}{i}" for name in ("in", "out", "err"))
                inp.write_bytes(pickle.dumps(dict(shared, starts=chunks[i])))
                with open(err, "wb") as err_file:
                    try:
                        proc = subprocess.Popen(
                            [sys.executable, "-m", "mjxdart.nlp_processes", str(inp), str(out), str(os.getpid())],
                            stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=err_file, env=env,
                        )
                    except OSError as e:
                        proc = None
                        err.write_text(f"could not start: {e}")
                children.append((i, proc, out, err))
            results = [None] * parts
            results[0] = jax.block_until_ready(solver(problem, target, chunks[0]))
            for i, proc, out, err in children:
                if proc is not None:
                    proc.wait()
                if proc is not None and proc.returncode == 0 and out.exists():
                    results[i] = pickle.loads(out.read_bytes())
                else:
                    tail = err.read_text(errors="replace").strip().splitlines()[-5:]
                    warnings.warn(
                        f"release NLP part {i + 1} of {parts}: its process failed "
                        f"(exit {None if proc is None else proc.returncode}); solving it here instead. "
                        + " | ".join(tail),
                        RuntimeWarning,
                        stacklevel=2,
                    )
                    results[i] = jax.block_until_ready(solver(problem, target, chunks[i]))
        finally:
            for _, proc, _, _ in children:
                if proc is not None and proc.poll() is None:
                    proc.kill()
                    proc.wait()
    return jax.tree.map(lambda *xs: jnp.concatenate([jnp.asarray(x) for x in xs]), *results)


def _exit_when_orphaned(parent: int, period_s: float = 1.0) -> None:
    """A daemon thread that ends this process once its parent has gone (a SIGKILLed `mjxdart throw`
    cannot kill its children): no orphan goes on solving for nobody."""

    def watch():
        while os.getppid() == parent:
            time.sleep(period_s)
        os._exit(3)

    threading.Thread(target=watch, daemon=True).start()


def _child(inp: str, out: str, parent: int) -> None:
    """Solves one chunk: reads the pickled inputs of solve_in_processes, writes its StartResults."""
    _exit_when_orphaned(parent)
    job = pickle.loads(pathlib.Path(inp).read_bytes())
    if job["x64"]:
        jax.config.update("jax_enable_x64", True)
    if job["cache_dir"]:
        compile_cache.enable(pathlib.Path(job["cache_dir"]), job["cache_min_s"])
    solver = release.make_solver(job["chain"], job["body"], job["options"])
    res = jax.block_until_ready(solver(job["problem"], job["target"], job["starts"]))
    tmp = pathlib.Path(out).with_suffix(".partial")
    tmp.write_bytes(pickle.dumps(res))
    tmp.replace(out)  # the parent reads a whole result or none


if __name__ == "__main__":
    _child(sys.argv[1], sys.argv[2], int(sys.argv[3]))
