"""The benchmark and experiment scripts (benchmarks/*.py, experiments/*.py) are not run by the suite
(they take minutes to hours), so a rename in the package can break them unseen, as moving
throughput.py's baseline into mjxdart.runs.bench once broke warp_backend.py's import. Every name a
script imports at its top level must exist."""

from __future__ import annotations

import ast
import importlib
import pathlib
import sys

import pytest

ROOT = pathlib.Path(__file__).resolve().parent.parent
SCRIPTS = sorted((ROOT / "benchmarks").glob("*.py")) + sorted((ROOT / "experiments").glob("*.py"))


def _top_level_imports(path: pathlib.Path):
    """(module, names) of each top-level import statement of a script (names empty for `import m`)."""
    for node in ast.parse(path.read_text()).body:
        if isinstance(node, ast.ImportFrom) and node.level == 0 and node.module != "__future__":
            yield node.module, [a.name for a in node.names]
        elif isinstance(node, ast.Import):
            for a in node.names:
                yield a.name, []


@pytest.mark.parametrize("script", SCRIPTS, ids=lambda p: f"{p.parent.name}/{p.name}")
def test_script_imports_resolve(script, monkeypatch):
    monkeypatch.syspath_prepend(str(script.parent))  # a script's siblings import as top-level modules
    missing = []
    for module, names in _top_level_imports(script):
        if module.split(".")[0] in ("warp", "mujoco_warp"):  # MJX-Warp, installed by hand (warp_backend.py)
            continue
        mod = importlib.import_module(module)
        missing += [f"{module}.{n}" for n in names if not hasattr(mod, n) and not _is_submodule(module, n)]
    assert not missing, f"{script.name} imports names that do not exist: {missing}"


def _is_submodule(module: str, name: str) -> bool:
    try:
        importlib.import_module(f"{module}.{name}")
        return True
    except ImportError:
        return False


def test_every_script_is_checked():
    assert len(SCRIPTS) >= 10 and all(p.suffix == ".py" for p in SCRIPTS)
    assert str(ROOT / "benchmarks") not in sys.path  # the monkeypatched path does not leak


def test_gpu_trace_reads_a_trace_and_an_hlo_module(monkeypatch, tmp_path):
    """benchmarks/gpu_trace.py: busy time is the union of overlapping kernels; a compiled module's
    instructions map to their op names; a CPU trace (no device plane) reads as no device fields,
    with its lines listed, never as zero busy time."""
    import jax
    import jax.numpy as jnp

    monkeypatch.syspath_prepend(str(ROOT / "benchmarks"))
    gpu_trace = importlib.import_module("gpu_trace")
    assert gpu_trace._union_ns([(0, 10), (5, 15), (20, 25), (21, 22)]) == 20
    f = jax.jit(lambda x: jnp.sin(x) @ x)
    x = jnp.ones((8, 8))
    sources = gpu_trace.hlo_sources(f.lower(x).compile().as_text())
    assert any("sin" in s for s in sources.values()), sources
    with jax.profiler.trace(str(tmp_path)):
        jax.block_until_ready(f(x))
    s = gpu_trace.summarize(tmp_path, per=1)
    assert s["busy_ms"] is None and s["kernels"] == 0 and any(ln["plane"].startswith("/host") for ln in s["lines"])
