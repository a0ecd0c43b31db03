"""Chunked batches equal one whole batch, reuse one compiled shape, and reject bad chunks."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjxdart import chunking


def test_chunked_equals_whole_and_compiles_once():
    traces = []

    @jax.jit
    def fn(x, tree):
        traces.append(x.shape)
        return {"y": jnp.sin(x) * tree["a"][:, None], "s": jnp.sum(x, axis=1)}

    x = jnp.asarray(np.random.default_rng(0).normal(size=(23, 3)))
    tree = {"a": jnp.arange(23.0)}
    whole = fn(x, tree)
    seen = []
    parts = chunking.map_in_chunks(fn, 5, x, tree, progress=lambda done, n: seen.append(done))
    for k in whole:
        np.testing.assert_array_equal(np.asarray(parts[k]), np.asarray(whole[k]))
    assert seen == [5, 10, 15, 20, 23]
    assert traces.count((5, 3)) == 1  # the padded last chunk reused the compiled shape


def test_bad_chunk_and_mismatched_batches_are_rejected():
    with pytest.raises(ValueError, match="chunk"):
        chunking.map_in_chunks(lambda x: x, 0, jnp.zeros(3))
    with pytest.raises(ValueError, match="same leading batch size"):
        chunking.map_in_chunks(lambda x, y: x, 2, jnp.zeros(3), jnp.zeros(4))


def test_chunk_size_without_memory_stats_is_the_whole_batch():
    class NoStats:
        def memory_stats(self):
            return None

    class Gpu:
        def memory_stats(self):
            return {"bytes_limit": 80e9, "bytes_in_use": 0}

    assert chunking.chunk_size(1000, 1.5e6, NoStats()) == 1000
    assert chunking.chunk_size(100000, 1.5e6, Gpu()) == int(0.5 * 80e9 // 1.5e6)
    assert chunking.chunk_size(10, 1.5e6, Gpu()) == 10
