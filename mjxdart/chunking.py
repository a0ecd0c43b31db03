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
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np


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
