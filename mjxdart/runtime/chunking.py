"""Run a batched (vmapped, jitted) function over a batch too large for device memory, in chunks.

`map_in_chunks(fn, chunk, *args)` splits every argument pytree along axis 0 into chunks of exactly
`chunk` items (the last one padded by repeating its final item, so the compiled function is reused
and never sees a new shape), calls fn on each, and concatenates the outputs with the padding
dropped. Results equal one call of fn on the whole batch up to float rounding: lanes are independent,
but a program of another batch width may round differently (for a contact-rich throw in float32 that
was 0.16 mm on the board, tests/test_rollout.py).

`chunk_size(n, bytes_per_item)` picks the chunk from the device's free memory where the backend
reports it (GPU: memory_stats), leaving half of it as headroom; on a backend that reports nothing
(CPU) the whole batch is one chunk.

`lane_cap()` and `map_lanes(fn, cap, *args)`: the widest batch one MJX call may have on this
backend, and a traced (inside-jit) split of a wider batch into a `lax.map` over chunks of that width.
Why: jaxlib 0.10's CPU LAPACK kernels (Cholesky, which MJX runs on every step for the mass matrix and
the Newton solver) split a wide batch into tasks on XLA:CPU's intra-op thread pool and block their
pool thread until the tasks finish; when every pool thread is such a waiting kernel, nothing runs the
tasks and the program hangs for good (a 2-core host, jax 0.10.2: the default
plan's throw program at 256 lanes hung 2 of 2 times at 0 % CPU, gdb showing both pool threads in
`CholeskyFactorization -> ParallelBatchMap`; `--xla_cpu_multi_thread_eigen=false` did not help; 128,
160 and 192 lanes finished, at 17, 12 and 10 throws/s). XLA's own Cholesky instead of LAPACK's
(no custom call) runs the throw 3x slower (6 vs 18 throws/s at 32 lanes), so the batch is split
instead: chunks of CPU_LANES run one after the other, each below the kernels' split.
"""

from __future__ import annotations

import importlib.metadata

import jax
import jax.numpy as jnp
import numpy as np

from mjxdart._xla_env import _parse_version

CPU_LANES = 64  # widest MJX batch per call on an affected CPU (measured safe up to 192; 64 is the
#   CLI's CPU chunk since its start, and throws/s is flat from 32 to 128 lanes there)
_LAPACK_SPLIT_JAXLIB = ((0, 10, 0), (0, 11, 1))  # [first with the blocking split, first without], jaxlib


def lapack_split_hangs(platform: str, jaxlib_version: str) -> bool:
    """Whether batched LAPACK kernels of this jaxlib can hang XLA:CPU on `platform` (module docstring)."""
    lo, hi = _LAPACK_SPLIT_JAXLIB
    return platform == "cpu" and lo <= _parse_version(jaxlib_version) < hi


def lane_cap(device=None) -> int | None:
    """The widest batch of one MJX program call on `device` (default: jax's first), or None for no cap."""
    device = device or jax.devices()[0]
    try:
        version = importlib.metadata.version("jaxlib")
    except importlib.metadata.PackageNotFoundError:
        return None
    return CPU_LANES if lapack_split_hangs(device.platform, version) else None


def map_lanes(fn, cap: int | None, *args):
    """fn(*args) for args batched on axis 0 (B lanes), traced: as is where B <= cap (or cap is None),
    else as a lax.map over ceil(B / cap) chunks of cap lanes (the last padded by repeating its final
    lane), outputs concatenated and the padding dropped. Same results as one call up to float rounding
    of the program width; one compiled program per B either way."""
    leaves = jax.tree.leaves(args)
    n = int(leaves[0].shape[0])
    if cap is None or n <= cap:
        return fn(*args)
    chunks = -(-n // cap)
    idx = np.minimum(np.arange(chunks * cap), n - 1).reshape(chunks, cap)
    parts = jax.tree.map(lambda x: jnp.asarray(x)[idx], args)
    out = jax.lax.map(lambda part: fn(*part), parts)
    return jax.tree.map(lambda y: y.reshape((chunks * cap,) + y.shape[2:])[:n], out)


def chunk_size(n: int, bytes_per_item: float, device=None, headroom: float = 0.5) -> int:
    """Largest chunk (<= n, >= 1) whose estimated footprint fits `headroom` of the free device memory."""
    device = device or jax.devices()[0]
    stats = None
    try:
        stats = device.memory_stats()
    except Exception:  # noqa: BLE001 - backends without the call
        stats = None
    if not stats or "bytes_limit" not in stats:
        return max(1, n)
    free = stats["bytes_limit"] - stats.get("bytes_in_use", 0)
    return int(max(1, min(n, headroom * free // max(bytes_per_item, 1.0))))


def map_in_chunks(fn, chunk: int, *args, progress=None):
    """fn(*args) computed chunk by chunk along axis 0 of every leaf (see the module docstring)."""
    if chunk < 1:
        raise ValueError(f"chunk: {chunk}, allowed >= 1")
    leaves = jax.tree.leaves(args)
    if not leaves:
        raise ValueError("map_in_chunks needs at least one batched argument")
    n = int(leaves[0].shape[0])
    if any(int(x.shape[0]) != n for x in leaves):
        raise ValueError("map_in_chunks: every argument needs the same leading batch size")
    outs = []
    for start in range(0, n, chunk):
        stop = min(start + chunk, n)
        idx = np.minimum(np.arange(start, start + chunk), stop - 1)  # pad by repeating the last item
        part = jax.tree.map(lambda x, i=idx: jnp.asarray(x)[i], args)
        out = fn(*part)
        outs.append(jax.tree.map(lambda y, k=stop - start: y[:k], out))
        if progress is not None:
            progress(stop, n)
    return jax.tree.map(lambda *ys: jnp.concatenate(ys, axis=0), *outs)
