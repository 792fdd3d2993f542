"""Depth-buffer encodings -> camera-space Z, shared by both backends (spec: "Inputs")."""

from __future__ import annotations

import math

from ._errors import NonFiniteError, ParameterError
from ._params import DEPTH_KINDS, check_choice, check_near_far


def check_depth_values(kind: str, has_nan, dmin, dmax, near, far) -> None:
    """Eager range checks (values are host scalars or 0-d arrays)."""
    check_choice("kind", kind, DEPTH_KINDS)
    if kind != "linear":
        check_near_far(near, far)
    if bool(has_nan):
        raise NonFiniteError("depth: expected no NaN values")
    lo, hi = float(dmin), float(dmax)
    if kind == "linear":
        if lo <= 0:
            raise ParameterError(f"depth: linear camera Z must be > 0 (+inf for sky), min is {lo}")
    elif lo < 0 or hi > 1:
        raise ParameterError(
            f"depth: {kind} depth must lie in [0, 1], got values in [{lo}, {hi}]"
        )


def linearize(ops, d, near, far, kind: str):
    """z = Q * near / (Q - d), Q = far / (far - near); the clear value (1, or 0 reversed) -> +inf.

    Precision: in float32 a hardware depth one ulp below 1 (1 - 6e-8) already maps to a finite Z,
    but dz/dd = z^2 (far - near) / (far * near) grows quadratically, so distant Z carries a
    relative error of about 6e-8 * z * (far - near) / (far * near); see the README.
    """
    check_choice("kind", kind, DEPTH_KINDS)
    if kind == "linear":
        return d
    near, far = check_near_far(near, far)
    if kind == "reversed":
        d = 1.0 - d
    sky = d >= 1.0
    d_safe = ops.where(sky, 0.0, d)  # keeps Q - d away from 0 so gradients stay finite
    q = far / (far - near)
    z = (q * near) / (q - d_safe)
    return ops.where(sky, math.inf, z)
