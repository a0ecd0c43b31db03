"""The public face: what `import mjxdart` exports, that it changes no process-wide state, and
`python -m mjxdart`."""

import os
import subprocess
import sys

import mjxdart

_ENV = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}


def _run(code: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300, env=_ENV, check=False)


def test_import_leaves_jax_config_and_xla_flags_as_they_were():
    """A fresh process: XLA_FLAGS unset and jax's matmul precision at its default before the import,
    the same after it, no backend started (the XLA:CPU flag could still be set), nothing printed."""
    r = _run(
        "import os, jax\n"
        "before = (os.environ.get('XLA_FLAGS'), jax.config.jax_default_matmul_precision)\n"
        "import mjxdart\n"
        "from jax._src import xla_bridge\n"
        "after = (os.environ.get('XLA_FLAGS'), jax.config.jax_default_matmul_precision)\n"
        "assert before == after == (None, None), (before, after)\n"
        "assert not xla_bridge._backends, 'import started a jax backend'\n"
        "import sys\n"
        "assert 'mujoco' not in sys.modules, 'import loaded mujoco (it fixes MUJOCO_GL at its import)'\n"
        "assert mjxdart.SearchOptions().kind == 'unloaded' and 'mujoco.mjx' in sys.modules\n"
        "print('ok')\n"
    )
    assert r.returncode == 0, r.stderr[-2000:]
    assert r.stdout.strip() == "ok", r.stdout  # no "Failed to import warp" lines either


def test_the_entry_points_run_at_full_precision_in_scope():
    """mjxdart.precise sets the matmul precision inside the call only."""
    import jax

    seen = []
    f = mjxdart.precise(lambda: seen.append(jax.config.jax_default_matmul_precision))
    outside = jax.config.jax_default_matmul_precision
    with jax.default_matmul_precision("bfloat16"):
        f()
        assert jax.config.jax_default_matmul_precision == "bfloat16"
    assert seen == ["highest"] and jax.config.jax_default_matmul_precision == outside
    for name in ("solve_throw", "harden_plan", "simulate_plan"):
        assert getattr(mjxdart, name).__wrapped__ is not None, name  # functools.wraps of precise


def test_the_public_names_resolve():
    assert sorted(mjxdart.__all__) == sorted(set(mjxdart.__all__))
    for name in mjxdart.__all__:
        assert getattr(mjxdart, name) is not None, name


def test_python_dash_m_runs_the_command_line():
    r = subprocess.run([sys.executable, "-m", "mjxdart", "--help"], capture_output=True, text=True, timeout=300, check=False)
    assert r.returncode == 0, r.stderr[-2000:]
    assert "throw" in r.stdout and "sweep" in r.stdout and "Failed to import" not in r.stdout + r.stderr
