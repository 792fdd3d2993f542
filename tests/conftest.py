"""Fixtures shared by the test modules: the backends, JAX in float64 for one module at a time;
and hypothesis's settings profiles.

The helpers (`tests.helpers.reference`, `tests.helpers.scenes`, ...) import as `tests.helpers`:
the repository root is on sys.path (`pythonpath` in pyproject.toml).

Property tests run derandomised by default (profile "fixed": the same examples on every run and
machine, CI included, each test's example count set by its own @settings). HYPOTHESIS_PROFILE=
explore draws fresh random examples on each run, to look for new failures locally. A test's own
@settings starts from the loaded profile (this file is imported before the test modules).
"""

from __future__ import annotations

import os

import pytest
from hypothesis import HealthCheck, settings

# Examples are small images through compiled kernels: their time varies with the machine, and a
# first example pays for compiles.
_COMMON = dict(deadline=None, suppress_health_check=[HealthCheck.too_slow])
settings.register_profile("fixed", derandomize=True, database=None, print_blob=True, **_COMMON)
settings.register_profile("explore", derandomize=False, print_blob=True, **_COMMON)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "fixed"))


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
