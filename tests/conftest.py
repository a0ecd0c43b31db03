"""Shared test setup: the XLA:CPU flag before jax loads, x64 off by default, one scene per session."""

from mjxdart._xla_env import configure_xla_flags

configure_xla_flags()

import os  # noqa: E402

# Tests run the CLI in-process and in subprocesses: keep them off the user's compilation cache
# (mjxdart.compile_cache; test_compile_cache turns it on in a temporary directory).
os.environ["MJXDART_CACHE_DIR"] = "off"

import pytest  # noqa: E402


@pytest.fixture(scope="session")
def scene():
    from mjxdart.scene import load_scene

    return load_scene()


@pytest.fixture(autouse=True, scope="module")
def _drop_compiled_programs():
    """Drops jax's compiled programs after each test module. XLA:CPU keeps ~6 memory maps per compiled
    program; the whole suite in one process reached 62.5k of Linux's default vm.max_map_count (65,530),
    and one map past it is a segfault inside an XLA compile (seen twice in test_trajectory). Modules
    that share a compiled program recompile it (a shared program within a module is kept)."""
    yield
    import jax

    jax.clear_caches()
