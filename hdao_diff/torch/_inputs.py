"""torch for the shared checks: the input conversions and checks the operator and the module
use (`_frontend.prepare`, `_module_config.Backend`), and the torch.func / torch.compile state
they and the kernels branch on."""

from __future__ import annotations

import torch
from torch._C import _functorch

from .._checks import bad_values, check_float, compute_dtype_name, compute_value
from .._errors import NonFiniteError, ShapeError, UnsupportedTransformError
from .._frontend import check_pixel_values
from .._params import check_param_value, check_temperature


def kind(t: torch.Tensor) -> str:
    if t.dtype == torch.bool:
        return "b"
    if t.is_complex():
        return "c"
    if t.is_floating_point():
        return "f"
    return "i"


def compute_dtype(t: torch.Tensor) -> torch.dtype:
    return getattr(torch, compute_dtype_name(str(t.dtype).removeprefix("torch.")))


def transformed(*ts) -> bool:
    """Inside a torch.func transform: its tensors are wrappers, with no storage of their own
    (what the native kernel's pointers and inductor's compiled functions need)."""
    return _functorch.peek_interpreter_stack() is not None or any(
        isinstance(t, torch.Tensor) and _functorch.is_functorch_wrapped_tensor(t) for t in ts)


def vmapped() -> bool:
    """Inside torch.func.vmap (also as jacrev, jacfwd, hessian): a value is a batch of values."""
    stack = _functorch.get_interpreter_stack() or ()
    return any(i.key() == _functorch.TransformType.Vmap for i in stack)


def forward_over_forward(kernel: str) -> None:
    """Raise UnsupportedTransformError in a jvp rule that a second forward-mode transform
    would differentiate: torch.func differentiates no autograd.Function's jvp rule again, so
    the second-order tangent would be zero."""
    stack = _functorch.get_interpreter_stack() or ()
    if sum(i.key() == _functorch.TransformType.Jvp for i in stack) >= 2:
        raise UnsupportedTransformError(
            f"forward mode over forward mode (torch.func.jvp of jvp, jacfwd of jacfwd) through "
            f"kernel={kernel!r}: its hand-written tangent cannot be differentiated again in "
            "forward mode; kernel='plain' serves it, and torch.func.hessian (forward over "
            "reverse) is served by every kernel")


def eager() -> bool:
    """Value checks (NaN, parameter ranges) need host syncs: they would break a compiled graph,
    and under vmap a value is a batch that no Python branch can test item by item."""
    return not torch.compiler.is_compiling() and not vmapped()


def dtype_name(t: torch.Tensor) -> str:
    return str(t.dtype).removeprefix("torch.")


def float_input(name: str, t: object, dtype: torch.dtype | None = None) -> torch.Tensor:
    if not isinstance(t, torch.Tensor):
        raise ShapeError(f"{name}: expected a torch.Tensor, got {type(t).__name__}")
    check_float(name, kind(t), t.dtype)
    return t.to(dtype or compute_dtype(t))


def no_nan(name: str, t: torch.Tensor, finite: bool = False) -> torch.Tensor:
    """t, checked for NaN and -inf (and +inf when finite) unless compiling."""
    if eager():
        bad, what = bad_values(torch, t, finite)
        if bool(bad.any()):
            raise NonFiniteError(f"{name}: expected {what}, found {int(bad.sum())} bad value(s)")
    return t


def temperature(value, like: torch.Tensor) -> float | None:
    """None or a float > 0 (a Python value: the soft test's scales are host constants), checked
    as the compute dtype holds it."""
    if torch.compiler.is_compiling():
        # dynamic=True traces a float option as a symbol, which no Python test can branch on;
        # HDAO checked its temperature at construction
        return value
    t = check_temperature(value)
    if t is None:
        return None
    return check_temperature(compute_value("temperature", t, dtype_name(like)))


def on_device(x: torch.Tensor, like: torch.Tensor) -> torch.Tensor:
    return x.to(like.device)


def scalar(name: str, v, like: torch.Tensor) -> torch.Tensor:
    """A parameter as a 0-d tensor of the compute dtype; gradients flow through tensors."""
    if isinstance(v, torch.Tensor):
        if v.numel() != 1 or v.dim() > 1:
            raise ShapeError(f"{name}: expected a Python float or a 0-d tensor, got shape "
                             f"{tuple(v.shape)}")
        if eager():
            value = check_param_value(name, v.detach().reshape(()).item())
            check_param_value(name, compute_value(name, value, dtype_name(like)))
        return v.reshape(()).to(dtype=like.dtype, device=like.device)
    value = check_param_value(name, v)
    if not torch.compiler.is_compiling():  # NumPy's cast, which dynamo does not trace
        value = check_param_value(name, compute_value(name, value, dtype_name(like)))
    return torch.as_tensor(value, dtype=like.dtype, device=like.device)


#: dtypes of `hdao`'s pixels= indices.
PIXEL_DTYPES = ("int64",)


def pixel_index(p: torch.Tensor, n: int) -> torch.Tensor:
    """Flat pixel indices, their values checked (`_frontend.check_pixels`) unless compiling or
    batched by vmap (a host sync, and no single value to test)."""
    if not torch.compiler.is_compiling() and not _functorch.is_functorch_wrapped_tensor(p):
        with torch._C._DisableFuncTorch():  # an unbatched index read under a transform
            check_pixel_values(p.detach().cpu().numpy(), n)
    return p


def checked(named: dict) -> dict:
    """The parameters (name -> value) as they are: `scalar` and `temperature` checked them."""
    return named


# --- what the shared checks and module code ask of a backend (`_checks`, `_module_config`) -----

ARRAY = "a torch.Tensor"


def is_array(x: object) -> bool:
    return isinstance(x, torch.Tensor)


def to_host(t: torch.Tensor) -> tuple[float, str]:
    """A 0-d tensor's value as a Python float, and its dtype's name."""
    return float(t.detach()), str(t.dtype).removeprefix("torch.")
