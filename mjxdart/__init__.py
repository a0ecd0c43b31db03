"""mjxdart: GPU-batched dart throwing with a KUKA iiwa 14 + Schunk WSG 50 in MuJoCo MJX."""

from mjxdart._xla_env import configure_xla_flags as _configure_xla_flags

_configure_xla_flags()  # before jax initialises any backend

import jax as _jax  # noqa: E402

# GPUs default float32 matmuls to TF32 (~1e-3 relative error): kinematics, the release NLP's 1e-5
# feasibility and MJX contact all need true float32. Measured on an H100: with the default
# precision 0 of 4096 release starts converged where CPU float32 converged 2-7 %.
_jax.config.update("jax_default_matmul_precision", "highest")

__version__ = "0.1.0"
