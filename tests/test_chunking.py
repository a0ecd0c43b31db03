"""Chunked batches equal one whole batch, reuse one compiled shape, and reject bad chunks."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjxdart.runtime import chunking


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


def test_map_lanes_splits_a_wide_batch_inside_the_program_and_keeps_the_lane_order():
    """chunking.map_lanes: as one call at or below the cap, else a traced lax.map over chunks of the
    cap (last chunk padded) with the padding dropped, lane i's output still lane i's."""
    calls = []

    def fn(x, tree):
        calls.append(x.shape[0])  # traced width
        return {"y": x * 2.0 + tree["b"], "n": jnp.full(x.shape[:1], x.shape[0])}

    x = jnp.arange(7.0)
    tree = {"b": jnp.arange(7.0) * 10}
    out = jax.jit(lambda x, t: chunking.map_lanes(fn, 3, x, t))(x, tree)
    np.testing.assert_array_equal(np.asarray(out["y"]), np.arange(7.0) * 12)
    assert calls == [3] and np.all(np.asarray(out["n"]) == 3)  # one traced chunk of width 3
    calls.clear()
    whole = chunking.map_lanes(fn, 7, x, tree)
    np.testing.assert_array_equal(np.asarray(whole["y"]), np.arange(7.0) * 12)
    assert calls == [7]
    calls.clear()
    chunking.map_lanes(fn, None, x, tree)
    assert calls == [7]


def test_the_lane_cap_is_set_only_for_cpu_jaxlib_with_the_blocking_lapack_split():
    assert chunking.lapack_split_hangs("cpu", "0.10.2")
    assert chunking.lapack_split_hangs("cpu", "0.11.0")
    assert not chunking.lapack_split_hangs("cpu", "0.9.2")
    assert not chunking.lapack_split_hangs("cpu", "0.11.1")
    assert not chunking.lapack_split_hangs("gpu", "0.10.2")

    class Gpu:
        platform = "gpu"

    assert chunking.lane_cap(Gpu()) is None
    cpu = jax.devices("cpu")[0]
    expected = chunking.CPU_LANES if chunking.lapack_split_hangs("cpu", __import__("importlib.metadata").metadata.version("jaxlib")) else None
    assert chunking.lane_cap(cpu) == expected
