"""mjxdart: GPU-batched dart throwing with a KUKA iiwa 14 + Schunk WSG 50 in MuJoCo MJX.

The public face (``__all__``): plan a throw (``solve_throw`` with ``SearchOptions``), re-simulate it
(``simulate_plan``), check it in the converged physics (``check_plan``), harden it against gripper
timing (``harden_plan``), read and write plan.json, and the board and joint-limit helpers. The
modules behind it are listed in README.md's layout.

Importing mjxdart changes no process-wide state: not ``jax.config``, not ``XLA_FLAGS``, and it
imports neither jax nor mujoco until a public name is first used. The entry
points above run with float32 matmuls at full precision in scope (``precise``; GPUs default them to
TF32, too coarse for the release NLP and MJX contact). On a CPU with jax 0.7.1-0.10.x, MJX needs an
XLA:CPU flag set before jax starts a backend: call ``configure_xla_flags()`` first (the ``mjxdart``
command does), or MJX runs 100-1000x slower there (``mjxdart._xla_env``).
"""

import contextlib as _contextlib
import importlib.util as _importlib_util
import io as _io
import sys as _sys

__version__ = "0.1.0"


def _import_mjx_quietly() -> None:
    """Imports mujoco.mjx, dropping the two lines it prints when Warp is not installed ("Failed to
    import warp: ...", "Failed to import mujoco_warp: ..."); anything else it prints goes through."""
    if "mujoco.mjx" in _sys.modules or _importlib_util.find_spec("warp") is not None:
        return
    buf = _io.StringIO()
    with _contextlib.redirect_stdout(buf):
        import mujoco.mjx  # noqa: F401
    for line in buf.getvalue().splitlines():
        if not line.startswith(("Failed to import warp:", "Failed to import mujoco_warp:")):
            print(line)


from mjxdart._xla_env import configure_xla_flags  # noqa: E402  (light: no jax, no mujoco)

# The public names and the module that defines each. They load on first use (PEP 562), so that
# `import mjxdart` imports neither jax nor mujoco: mujoco picks its GL backend (MUJOCO_GL) at its
# first import, which `mjxdart render` must get to first.
_API = {
    "BoardPose": "mjxdart.physics.board", "board_at": "mjxdart.physics.board", "default_board": "mjxdart.physics.board",
    "check_plan": "mjxdart.reference.convergence",
    "PRESETS": "mjxdart.planning.limits", "JointLimits": "mjxdart.planning.limits", "get_limits": "mjxdart.planning.limits",
    "read_plan": "mjxdart.io.plan_io", "write_plan": "mjxdart.io.plan_io",
    "precise": "mjxdart.runtime.precision",
    "RobustOptions": "mjxdart.optim.robust", "harden_plan": "mjxdart.optim.robust",
    "ThrowNoise": "mjxdart.physics.rollout", "ThrowResult": "mjxdart.physics.rollout", "simulate_plan": "mjxdart.physics.rollout",
    "SearchOptions": "mjxdart.optim.search", "ThrowPlan": "mjxdart.optim.search", "solve_throw": "mjxdart.optim.search",
}  # fmt: skip


def __getattr__(name: str):
    if name not in _API:
        raise AttributeError(f"module 'mjxdart' has no attribute {name!r}")
    import importlib

    _import_mjx_quietly()
    value = getattr(importlib.import_module(_API[name]), name)
    globals()[name] = value
    return value


def __dir__():
    return sorted(set(globals()) | set(_API))


__all__ = [
    "BoardPose",
    "JointLimits",
    "PRESETS",
    "RobustOptions",
    "SearchOptions",
    "ThrowNoise",
    "ThrowPlan",
    "ThrowResult",
    "__version__",
    "board_at",
    "check_plan",
    "configure_xla_flags",
    "default_board",
    "get_limits",
    "harden_plan",
    "precise",
    "read_plan",
    "simulate_plan",
    "solve_throw",
    "write_plan",
]
