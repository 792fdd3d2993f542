"""Hand-off to the engine: the fitted values as the HDAO10.1 sample's cbuffer constants."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

# One definition of the literals and the shipped values, shared with the emitted shaders.
from hdao_diff.shaders import HLSL_NAMES, float_literal, parameter_values, shipped_value

__all__ = ["HLSL_NAMES", "float_literal", "hlsl_constants", "shipped_value"]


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
    for _, name, value, note in parameter_values(params):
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
