"""The fitted values as shader constants: literals, the value shipped for each parameter, and the
HDAO10.1 sample's names for them (shared by the emitted shaders and `fit.hlsl`'s constants block).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from .._params import DEFAULTS


def float_literal(value: float) -> str:
    """A C-family float literal that always has a decimal point: 2.0f, 1.5e-07f, never 2f
    (which a shader compiler reads as an integer with a bad suffix). HLSL, GLSL 4.50 and WGSL
    all read this form."""
    text = f"{float(value):.9g}"
    mantissa, e, exponent = text.partition("e")
    if "." not in mantissa and mantissa.lstrip("-").isdigit():
        mantissa += ".0"
    return f"{mantissa}{e}{exponent}f"


def shipped_value(key: str, params: Mapping[str, Any]) -> tuple[float, str]:
    """The value written for `key` and its comment: the fitted value, or where the data does
    not pin it (params' `undetermined`), the scored bound of its range, which fits as well."""
    value = float(params[key])
    und = (params.get("undetermined") or {}).get(key)
    if not und:
        return value, ""
    bound, side = float(und["bound"]), und["side"]
    note = (f"  // undetermined: any value {'>=' if side == 'above' else '<='} {bound:.3g} "
            f"fits as well (fitted {value:.3g}); the bound is written")
    return bound, note


#: The sample's constant names, in the order PARAM_NAMES uses.
HLSL_NAMES = {
    "reject_radius": "g_fHDAORejectRadius",
    "accept_radius": "g_fHDAOAcceptRadius",
    "intensity": "g_fHDAOIntensity",
    "normal_scale": "g_fNormalScale",
    "accept_angle": "g_fAcceptAngle",
}


def parameter_values(params: Mapping[str, Any]) -> list[tuple[str, str, float, str]]:
    """(key, constant name, value, comment) for the five parameters as shipped: fitted values,
    bounds for undetermined ones, the sample's defaults for those not fitted (no normals)."""
    out = []
    for key, name in HLSL_NAMES.items():
        if key in params:
            value, note = shipped_value(key, params)
        else:
            value, note = DEFAULTS[key], "  // not fitted (no normals): the sample's default"
        out.append((key, name, value, note))
    return out
