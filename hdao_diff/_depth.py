"""Depth-buffer encodings -> camera-space Z, shared by both backends (spec: "Inputs")."""

from __future__ import annotations

import math

from ._errors import NonFiniteError, ParameterError, ShapeError
from ._params import DEPTH_KINDS, check_choice, check_near_far


def check_not_empty(shape: tuple[int, ...]) -> None:
    """A depth buffer of any shape, but with at least one value (its range is checked)."""
    if 0 in shape:
        raise ShapeError(f"depth: expected at least one value, got shape {shape}")


def out_of_range(kind: str, d):
    """Where `d` (a float or an array: then element-wise) is no value a `kind` buffer holds:
    linear camera Z is > 0 (+inf for sky), the other encodings lie in [0, 1]."""
    return (d <= 0) if kind == "linear" else (d < 0) | (d > 1)


def check_depth_values(kind: str, has_nan, dmin, dmax, near, far) -> None:
    """Eager range checks (values are host scalars or 0-d arrays)."""
    check_choice("kind", kind, DEPTH_KINDS)
    if kind != "linear":
        check_near_far(near, far)
    if bool(has_nan):
        raise NonFiniteError("depth: expected no NaN values")
    lo, hi = float(dmin), float(dmax)
    if not (out_of_range(kind, lo) or out_of_range(kind, hi)):
        return
    if kind == "linear":
        raise ParameterError(f"depth: linear camera Z must be > 0 (+inf for sky), min is {lo}")
    raise ParameterError(f"depth: {kind} depth must lie in [0, 1], got values in [{lo}, {hi}]")


def linearize(ops, d, near, far, kind: str):
    """z = Q * near / (Q - d), Q = far / (far - near); the clear value (1, or 0 reversed) -> +inf.

    Evaluated as z = near / (a + e * (1 - a)) with a = near / far and e = 1 - d (hardware) or
    e = d (reversed): the same function, but without the cancellation of Q - d near the far
    plane (1 - d is exact in floating point for d >= 0.5, and a reversed buffer's e is the stored
    value itself), so float32 linearisation keeps a relative error of a few ulps at every depth.
    What no formula can recover is the buffer's own quantisation: float32 hardware depth near 1
    is spaced 6e-8 apart, i.e. relative Z steps of 6e-8 * z * (far - near) / (far * near); see the
    README ("Numerical guarantees").
    """
    check_choice("kind", kind, DEPTH_KINDS)
    if kind == "linear":
        return d
    near, far = check_near_far(near, far)
    e = d if kind == "reversed" else 1.0 - d
    sky = e <= 0.0
    e_safe = ops.where(sky, 1.0, e)  # keeps the denominator away from 0: finite gradients
    a = near / far
    z = near / (a + e_safe * (1.0 - a))
    return ops.where(sky, math.inf, z)
