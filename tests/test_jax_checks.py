"""JAX's value checks run on what the kernel computes with: a parameter that overflows or
underflows the compute dtype (float32 for a float32 depth) is a ParameterError in an eager call
and an `eqx.error_if` error under jit, on every kernel; never the native handler's NaN fill.
An empty vmap batch gives an empty result on every kernel."""

from __future__ import annotations

import numpy as np
import pytest

from hdao_diff import ParameterError
from hdao_diff._dispatch import native_status

jax = pytest.importorskip("jax")
eqx = pytest.importorskip("equinox")

import jax.numpy as jnp  # noqa: E402

pytestmark = pytest.mark.xdist_group("jax_checks")  # one x64 module at a time

H, W = 12, 14
KS = (2.0, 2.0)
NATIVE = native_status().get("xla_ffi", False)
KERNELS = [pytest.param("native", marks=pytest.mark.skipif(not NATIVE, reason="no JAX native "
                                                                   "kernel in this build")),
           "compiled", "plain"]

# (id, keyword, value): each lands outside float32 although finite and in range as a float64
BAD = [
    ("intensity-overflow", "intensity", 1e39),
    ("reject-overflow", "reject_radius", 1e39),
    ("reject-underflow", "reject_radius", 1e-50),
    ("accept-underflow", "accept_radius", 1e-50),
    ("temperature-underflow", "temperature", 1e-50),
    ("temperature-overflow", "temperature", 1e39),
]
GOOD = dict(reject_radius=0.07, accept_radius=0.003, intensity=2.0, temperature=0.3)


def _z(dtype=np.float32):
    rng = np.random.default_rng(3)
    return jnp.asarray(1.0 + rng.random((H, W)), dtype)


def _call(hdj, z, kernel, runtime_checks=True, **params):
    p = {**GOOD, **params}
    return hdj.hdao(z, p["reject_radius"], p["accept_radius"], p["intensity"],
                    kernel_scale=KS, temperature=p["temperature"], kernel=kernel,
                    runtime_checks=runtime_checks)


@pytest.mark.parametrize("kernel", KERNELS)
@pytest.mark.parametrize("name,value", [b[1:] for b in BAD], ids=[b[0] for b in BAD])
def test_eager_value_outside_the_compute_dtype_is_a_parameter_error(hdj, kernel, name, value):
    with pytest.raises(ParameterError, match=f"^{name}: .*float32"):
        _call(hdj, _z(), kernel, **{name: value})


@pytest.mark.parametrize("kernel", KERNELS)
def test_default_kernel_choice_raises_instead_of_returning_nan(hdj, kernel):
    with pytest.raises(ParameterError, match="reject_radius: 1e\\+39 overflows float32"):
        hdj.hdao(_z(), 1e39, 0.003, 2.0, kernel_scale=KS)
    with pytest.raises(ParameterError, match="intensity: 1e\\+39 overflows float32"):
        hdj.hdao(_z(), 0.07, 0.003, 1e39, kernel_scale=KS, kernel=kernel)


@pytest.mark.parametrize("kernel", KERNELS)
def test_float64_depth_keeps_values_float32_cannot_hold(hdj, kernel):
    out = _call(hdj, _z(np.float64), kernel, intensity=1e-50, accept_radius=1e-50)
    assert out.dtype == jnp.float64 and bool(jnp.all(jnp.isfinite(out)))


@pytest.mark.parametrize("kernel", KERNELS)
@pytest.mark.parametrize("name,value", [b[1:] for b in BAD], ids=[b[0] for b in BAD])
def test_traced_value_outside_the_compute_dtype_is_a_jit_error(hdj, kernel, name, value):
    z = _z()

    @jax.jit
    def run(v):
        return _call(hdj, z, kernel, **{name: v})

    good = jax.block_until_ready(run(jnp.float64(GOOD[name])))
    assert bool(jnp.all(jnp.isfinite(good)))
    # jax.jit surfaces the check as an XLA runtime error whose class varies with the version
    with pytest.raises(Exception, match=f"{name}: the value overflows or underflows float32"):
        jax.block_until_ready(run(jnp.float64(value)))


@pytest.mark.parametrize("kernel", KERNELS)
def test_traced_out_of_range_value_still_names_its_range(hdj, kernel):
    run = eqx.filter_jit(lambda v: _call(hdj, _z(), kernel, reject_radius=v))
    with pytest.raises(eqx.EquinoxRuntimeError, match="reject_radius: expected > 0"):
        jax.block_until_ready(run(jnp.float32(-1.0)))


@pytest.mark.parametrize("kernel", KERNELS)
def test_empty_vmap_batch_gives_an_empty_result(hdj, kernel):
    zs = jnp.zeros((0, H, W), jnp.float32)
    out = jax.vmap(lambda z: _call(hdj, z, kernel))(zs)
    assert out.shape == (0, H, W) and out.dtype == jnp.float32
    grads = jax.vmap(jax.grad(lambda z: _call(hdj, z, kernel).sum()))(zs)
    assert grads.shape == (0, H, W)


@pytest.mark.skipif(not NATIVE, reason="no JAX native kernel in this build")
def test_image_beyond_the_native_bounds_is_a_shape_error(hdj):
    from hdao_diff import ShapeError
    from hdao_diff._native import MAX_SIDE

    z = jnp.ones((1, MAX_SIDE + 1), jnp.float32)
    with pytest.raises(ShapeError, match="texels per side"):
        _call(hdj, z, "native")


def _lowered(hdj, kernel, runtime_checks):
    """StableHLO of a jitted call whose depth, parameter and sample are all traced."""
    run = jax.jit(lambda z, r, px: hdj.hdao(z, r, 0.003, 2.0, kernel_scale=KS, temperature=0.3,
                                            kernel=kernel, pixels=px,
                                            runtime_checks=runtime_checks))
    return run.lower(_z(), jnp.float32(0.07), jnp.arange(5, dtype=jnp.int32)).as_text()


@pytest.mark.parametrize("kernel", KERNELS)
def test_runtime_checks_are_the_only_host_callbacks(hdj, kernel):
    """A run-time check is a host callback (which JAX's persistent compilation cache refuses
    to store); without them the compiled call holds none."""
    assert "callback" in _lowered(hdj, kernel, True)
    assert "callback" not in _lowered(hdj, kernel, False)


@pytest.mark.parametrize("kernel", KERNELS)
def test_without_runtime_checks_concrete_values_are_still_checked(hdj, kernel):
    with pytest.raises(ParameterError, match="reject_radius: expected > 0"):
        _call(hdj, _z(), kernel, runtime_checks=False, reject_radius=-1.0)
    z = _z().at[2, 3].set(jnp.nan)
    with pytest.raises(Exception, match="z: expected no NaN"):
        _call(hdj, z, kernel, runtime_checks=False)


@pytest.mark.parametrize("kernel", KERNELS)
def test_without_runtime_checks_a_traced_value_is_taken_as_given(hdj, kernel):
    run = jax.jit(lambda v: _call(hdj, _z(), kernel, runtime_checks=False, reject_radius=v))
    good = run(jnp.float32(GOOD["reject_radius"]))
    assert jnp.array_equal(good, _call(hdj, _z(), kernel))
    bad = run(jnp.float32(-1.0))  # no error: unspecified values, NaN on the native kernel
    if kernel == "native":
        assert bool(jnp.all(jnp.isnan(bad)))


def test_runtime_checks_must_be_a_bool(hdj):
    with pytest.raises(ParameterError, match="runtime_checks: expected True or False"):
        _call(hdj, _z(), "plain", runtime_checks="no")
