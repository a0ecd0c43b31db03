"""mjxdart: GPU-batched dart throwing with a KUKA iiwa 14 + Schunk WSG 50 in MuJoCo MJX."""

from mjxdart._xla_env import configure_xla_flags as _configure_xla_flags

_configure_xla_flags()  # before jax initialises any backend

__version__ = "0.1.0"
