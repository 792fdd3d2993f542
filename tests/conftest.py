"""Fixtures shared by the test modules: the backends, JAX in float64 for one module at a time.

The helpers (`tests.helpers.reference`, `tests.helpers.scenes`) import as `tests.helpers`: the
repository root is on sys.path (`pythonpath` in pyproject.toml).
"""

from __future__ import annotations

import pytest


@pytest.fixture(scope="module")
def jax_x64():
    """`jax` with float64 enabled for the module's tests; the previous setting comes back after."""
    jax = pytest.importorskip("jax")
    previous = jax.config.jax_enable_x64
    jax.config.update("jax_enable_x64", True)
    yield jax
    jax.config.update("jax_enable_x64", previous)


@pytest.fixture(scope="module")
def hdj(jax_x64):
    """`hdao_diff.jax`, float64 enabled."""
    import hdao_diff.jax as hdj

    return hdj


@pytest.fixture(scope="module")
def hdt():
    """`hdao_diff.torch` (skipped without torch)."""
    pytest.importorskip("torch")
    import hdao_diff.torch as hdt

    return hdt
