"""Shared test setup: the XLA:CPU flag before jax loads, x64 off by default, one scene per session."""

from mjxdart.runtime.process import configure_process

# The XLA:CPU flag before jax starts a backend, and the precision the entry points set in scope for
# the whole session: the tests call the library's internals too (mjxdart.runtime.process).
configure_process()

import atexit  # noqa: E402
import os  # noqa: E402
import pathlib  # noqa: E402
import shutil  # noqa: E402
import tempfile  # noqa: E402

from mjxdart.runtime import compile_cache, cpu_cores  # noqa: E402

# One compilation cache for this session alone (mjxdart.runtime.compile_cache), empty at the start and
# deleted at the end, never the user's: the CLI run in-process and in subprocesses uses it too.
# _drop_compiled_programs (below) drops jax's in-memory programs after every module, so without it a
# program that several modules run (the search's shared throw program, the release NLP's solver) is
# compiled again in each; with it the later modules load it from disk. Subprocesses that need a cold
# run pass MJXDART_CACHE_DIR=off themselves. Under pytest-xdist (pyproject's addopts) the controller
# makes the directory before it starts the workers, which inherit it through the environment and share
# it (a module's programs may then come from the other worker); the controller deletes it at its exit.
_inherited = os.environ.get(compile_cache.ENV, "") if os.environ.get("PYTEST_XDIST_WORKER") else ""
if _inherited and pathlib.Path(_inherited).name.startswith("mjxdart-test-xla-") and pathlib.Path(_inherited).is_dir():
    _SESSION_CACHE = pathlib.Path(_inherited)
else:
    _SESSION_CACHE = pathlib.Path(tempfile.mkdtemp(prefix="mjxdart-test-xla-"))
    atexit.register(shutil.rmtree, _SESSION_CACHE, True)
os.environ[compile_cache.ENV] = str(_SESSION_CACHE)
compile_cache.enable(_SESSION_CACHE)

# Each pytest-xdist worker's share of the cores, as `mjxdart sweep --workers` gives its workers
# (mjxdart.runtime.cpu_cores): a search's release NLP splits over that many processes (release.cpu_parts), so
# two workers on 2 cores do not each start a child. tests/test_nlp_processes.py splits explicitly.
if os.environ.get("PYTEST_XDIST_WORKER_COUNT", "").isdigit():
    os.environ.setdefault(cpu_cores.CORES_ENV, str(cpu_cores.worker_share(int(os.environ["PYTEST_XDIST_WORKER_COUNT"]))))

import pytest  # noqa: E402


@pytest.fixture(scope="session")
def scene():
    from mjxdart.physics.scene import load_scene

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
