"""Shared test setup: the XLA:CPU flag before jax loads, x64 off by default, one scene per session."""

from mjxdart._xla_env import configure_xla_flags

configure_xla_flags()

import pytest  # noqa: E402


@pytest.fixture(scope="session")
def scene():
    from mjxdart.scene import load_scene

    return load_scene()
