"""Hand-off to the engine: the fitted values as the HDAO10.1 sample's cbuffer constants."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

from hdao_diff import DEFAULTS


def float_literal(value: float) -> str:
    """A C-family float literal that always has a decimal point: 2.0f, 1.5e-07f, never 2f
    (which a shader compiler reads as an integer with a bad suffix)."""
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


def hlsl_constants(params: Mapping[str, Any], scenes: Sequence[str]) -> str:
    """The HLSL block: five constants plus the kernel scale as a function of render-target size.

    The kernel scale was fitted at `resolution` and keeps the footprint's size relative to the
    screen, as the sample's (W / 1024, H / 768) does: at another size it scales linearly.
    """
    w, h = params["resolution"]
    sx, sy = params["kernel_scale"]
    lines = [
        "// HDAO constants fitted by hdao-diff (hdao-fit) against ray-traced AO.",
        f"// scenes: {', '.join(scenes)}; fitted at {w}x{h}, quality {params['quality']}",
    ]
    if "mse_fitted" in params:
        err = f"// hard-mode MSE {params['mse_fitted']:.6g}"
        if "mse_default" in params:
            err += f" (sample defaults: {params['mse_default']:.6g})"
        lines.append(err)
    for key, name in HLSL_NAMES.items():
        if key in params:
            value, note = shipped_value(key, params)
        else:
            value, note = DEFAULTS[key], "  // not fitted (no normals): the sample's default"
        lines.append(f"static const float {name} = {float_literal(value)};{note}")
    lines += [
        f"static const int g_iHDAOQuality = {int(params['quality'])};",
        f"// kernel scale ({sx:.9g}, {sy:.9g}) at {w}x{h}, proportional to the target size",
        "float2 HDAOKernelScale(float2 f2RTSize)",
        "{",
        f"    return f2RTSize * float2({float_literal(sx / w)}, {float_literal(sy / h)});",
        "}",
    ]
    return "\n".join(lines) + "\n"
