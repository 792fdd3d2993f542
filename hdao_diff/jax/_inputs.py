"""JAX for the shared checks: the input conversions and checks (eager errors, `eqx.error_if`
under jit) the operator and the module use (`_frontend.prepare`, `_module_config.Backend`)."""

from __future__ import annotations

import contextlib
import contextvars
from collections.abc import Iterator
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._checks import bad_values, check_float, compute_dtype_name, compute_value, representable
from .._errors import NonFiniteError, ParameterError, ShapeError
from .._frontend import check_pixel_values, pixel_rules
from .._params import RANGES, check_param_value, check_temperature, in_range

#: Whether traced values get run-time checks (`eqx.error_if`); `hdao(..., runtime_checks=False)`
#: turns them off while it traces. Concrete values are checked whatever it holds.
_RUNTIME_CHECKS = contextvars.ContextVar("hdao_runtime_checks", default=True)


@contextlib.contextmanager
def runtime_checks(on: bool) -> Iterator[None]:
    """Within: traced values are checked at run time (`on`) or taken as given."""
    token = _RUNTIME_CHECKS.set(bool(on))
    try:
        yield
    finally:
        _RUNTIME_CHECKS.reset(token)


def kind(a) -> str:
    return np.dtype(a.dtype).kind if a.dtype != jnp.bfloat16 else "f"


def is_traced(a) -> bool:
    return isinstance(a, jax.core.Tracer)


def float_input(name: str, a, dtype=None):
    if not hasattr(a, "dtype") or not hasattr(a, "shape"):
        raise ShapeError(f"{name}: expected a JAX or NumPy array, got {type(a).__name__}")
    check_float(name, kind(a), a.dtype)
    if dtype is None:
        dtype = compute_dtype_name(str(jnp.dtype(a.dtype)))
        if dtype == "float64" and not jax.config.jax_enable_x64:
            dtype = "float32"
    return jnp.asarray(a, dtype=dtype)


def no_nan(name: str, a, finite: bool = False):
    """a, checked for NaN and -inf (and +inf when finite). Eager: a typed error now. Traced
    (jit): an `eqx.error_if` that raises at run time. Whether to check now is decided on `bad`,
    not on `a`: under `jit` even a concrete (closed-over) array gives a traced `bad`.
    """
    bad, what = bad_values(jnp, a, finite)
    if is_traced(bad):
        if not _RUNTIME_CHECKS.get():
            return a
        return eqx.error_if(a, bad.any(), f"{name}: expected {what}")
    if bool(bad.any()):
        raise NonFiniteError(f"{name}: expected {what}, found {int(bad.sum())} bad value(s)")
    return a


class Traced(NamedTuple):
    """A traced parameter: as given, and cast to the compute dtype (what the kernel takes);
    `checked` tests the cast value, and that the cast neither overflowed nor underflowed."""

    given: jax.Array
    cast: jax.Array


def _traced(v, like) -> Traced:
    given = jnp.asarray(v)
    if not jnp.issubdtype(given.dtype, jnp.floating):
        given = given.astype(like.dtype)
    return Traced(given.reshape(()), given.astype(like.dtype).reshape(()))


def scalar(name: str, v, like):
    """A parameter as a 0-d array of the compute dtype. A concrete value (also one closed over
    under jit) is checked now, as the compute dtype holds it; a traced one in `checked`."""
    if hasattr(v, "shape") and np.size(v) != 1:
        raise ShapeError(f"{name}: expected a float or a 0-d array, got shape {np.shape(v)}")
    if is_traced(v):
        return _traced(v, like)
    try:
        f = float(np.asarray(v))
    except (TypeError, ValueError):
        raise ParameterError(f"{name}: expected a real number, got {v!r}") from None
    f = check_param_value(name, compute_value(name, f, str(like.dtype)))
    return jnp.asarray(f, dtype=like.dtype).reshape(())


def temperature(value, like):
    """None, a float > 0, or (unlike torch) a traced scalar, checked at run time under jit (in
    `checked`): a temperature schedule then reuses one compiled function. A concrete value is
    checked as the compute dtype holds it."""
    if is_traced(value):
        return _traced(value, like)
    t = check_temperature(value)
    return None if t is None else check_temperature(compute_value("temperature", t,
                                                                  str(like.dtype)))


def checked(named: dict) -> dict:
    """The parameters (name -> value from `scalar` / `temperature`), the traced ones behind one
    run-time check of them all (one `eqx.branched_error_if`: a check each costs a trace each),
    whose message names the first bad parameter: one whose cast to the compute dtype overflowed
    or underflowed, or whose cast value is out of its range. Concrete values were checked when
    converted."""
    traced = {n: v for n, v in named.items() if isinstance(v, Traced)}
    if not traced:
        return named
    if not _RUNTIME_CHECKS.get():
        return {**named, **{n: v.cast for n, v in traced.items()}}
    ok, msgs = [], []
    for n, v in traced.items():
        dt = v.cast.dtype
        ok.append(representable(jnp, v.given, v.cast))
        msgs.append(f"{n}: the value overflows or underflows {dt}, the dtype the kernel "
                    "computes in")
        ok.append(jnp.isfinite(v.cast) & (v.cast > 0) if n == "temperature"
                  else in_range(n, v.cast))
        msgs.append(f"{n}: expected " + ("a finite value > 0" if n == "temperature"
                                         else f"{RANGES[n][3]} (finite)"))
    bad = ~jnp.stack(ok)
    casts = {n: v.cast for n, v in traced.items()}
    return {**named, **eqx.branched_error_if(casts, bad.any(), jnp.argmax(bad), msgs)}


#: dtypes of `hdao`'s pixels= indices (int64 becomes int32 when x64 is off: H * W < 2**31).
PIXEL_DTYPES = ("int32", "int64")


def dtype_name(a) -> str:
    return str(np.dtype(a.dtype))


def pixel_index(p, n: int):
    """Flat pixel indices as a JAX array, their values checked (`_frontend.check_pixels`):
    now when concrete, at run time (one `eqx.branched_error_if`) when traced."""
    if is_traced(p):
        if not _RUNTIME_CHECKS.get():
            return p
        rules = pixel_rules(jnp, p, n)
        bad = jnp.stack([fails for fails, _ in rules])
        return eqx.branched_error_if(p, bad.any(), jnp.argmax(bad), [m for _, m in rules])
    check_pixel_values(np.asarray(p), n)
    return jnp.asarray(p)


def on_device(x, like):
    del like
    return jnp.asarray(x)


# --- what the shared checks and module code ask of a backend (`_checks`, `_module_config`) -----

ARRAY = "a JAX or NumPy array"


def is_array(x: object) -> bool:
    return hasattr(x, "shape") and hasattr(x, "dtype")


def to_host(a) -> tuple[float, str]:
    """A concrete 0-d array's value as a Python float, and its dtype's name."""
    return float(a), str(jnp.asarray(a).dtype)
