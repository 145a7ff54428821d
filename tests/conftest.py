"""Shared fixtures."""
import jax
import pytest


@pytest.fixture
def x64():
    """JAX's x64 mode on for one test, restored afterwards (jit caches are keyed by it)."""
    before = jax.config.jax_enable_x64
    jax.config.update("jax_enable_x64", True)
    try:
        yield
    finally:
        jax.config.update("jax_enable_x64", before)
