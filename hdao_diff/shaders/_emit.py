"""Assemble one shader: header, constants (baked or a uniform block), the pattern tables, the
per-language resources, the pass (`_pass`) and the entry points."""

from __future__ import annotations

import os
import re
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from .._errors import ParameterError
from .._params import DEPTH_KINDS, check_choice
from .._params_file import _read, load_params, load_report
from .._pattern import NORMAL_PAIRS, QUALITIES, TOTAL_WEIGHTS
from . import _pass, _resources
from ._constants import float_literal, parameter_values
from ._syntax import SYNTAX, Syntax

LANGUAGES: tuple[str, ...] = ("hlsl", "glsl", "wgsl")
FORMS: tuple[str, ...] = ("baked", "uniform")
STAGES: tuple[str, ...] = ("fragment", "compute")

#: Halves of scale * offset + 0.5 must round up (the spec's rounding edge, e.g. scale 1.5 at
#: offset 1) although the scale reaches the shader rounded to float32: 2^-12 of slack.
ROUNDING_SLACK = 2.0**-12

#: The uniform block, in order: (name, type, what). All 4-byte scalars, so HLSL's cbuffer
#: packing, GLSL's std140 and WGSL's uniform layout agree: member i at byte 4 i.
UNIFORM_FIELDS: tuple[tuple[str, str, str], ...] = (
    ("g_fHDAORejectRadius", "float", "reject radius (camera-Z units)"),
    ("g_fHDAOAcceptRadius", "float", "accept radius"),
    ("g_fHDAOIntensity", "float", "intensity"),
    ("g_fNormalScale", "float", "normal scale (with normals)"),
    ("g_fAcceptAngle", "float", "accept angle, a cosine (with normals)"),
    ("g_iHDAOQuality", "int", f"quality, {QUALITIES[0]}..{QUALITIES[-1]} rings"),
    ("g_fHDAOKernelScaleX", "float", "kernel scale x at the fitted size"),
    ("g_fHDAOKernelScaleY", "float", "kernel scale y at the fitted size"),
    ("g_fHDAOFittedWidth", "float", "width the kernel scale was fitted at"),
    ("g_fHDAOFittedHeight", "float", "height the kernel scale was fitted at"),
    ("g_fZNear", "float", "camera near plane (depth other than linear)"),
    ("g_fZFar", "float", "camera far plane (depth other than linear)"),
)
#: A baked pass's uniform block: the camera planes only (depth other than linear).
CAMERA_FIELDS: tuple[tuple[str, str, str], ...] = (
    UNIFORM_FIELDS[10], UNIFORM_FIELDS[11],
    ("g_fHDAOPad0", "float", "unused (16-byte block)"),
    ("g_fHDAOPad1", "float", "unused (16-byte block)"),
)

_HEADER = re.compile(r"^// hdao-diff shader: (.*)$", re.M)


@dataclass(frozen=True)
class Variant:
    """What one emitted shader is: its language, form and declared effects.

    lang: hlsl, glsl or wgsl. form: baked (the fitted constants as literals) or uniform (every
    parameter in the uniform block). depth_kind: one of DEPTH_KINDS (all but linear with the
    camera planes as uniforms). normals / mask: the pass reads a normals / mask texture. composite:
    it writes colour * AO instead of AO. stage: GLSL's one stage per file (fragment or compute);
    HLSL and WGSL hold the full-screen vertex shader, the pixel shader and the compute form.
    """

    lang: str
    form: str = "baked"
    depth_kind: str = "linear"
    normals: bool = False
    mask: bool = False
    composite: bool = False
    stage: str | None = None

    def __post_init__(self) -> None:
        check_choice("lang", self.lang, LANGUAGES)
        check_choice("form", self.form, FORMS)
        check_choice("depth_kind", self.depth_kind, DEPTH_KINDS)
        if self.lang == "glsl":
            if self.stage is None:
                object.__setattr__(self, "stage", "compute")
            check_choice("stage", self.stage, STAGES)
        elif self.stage is not None:
            raise ParameterError(
                f"stage: {self.lang} holds every stage in one file; expected None, got "
                f"{self.stage!r}")

    @property
    def stages(self) -> tuple[str, ...]:
        return (self.stage,) if self.stage else STAGES

    @property
    def uniforms(self) -> tuple[tuple[str, str, str], ...]:
        if self.form == "uniform":
            return UNIFORM_FIELDS
        return () if self.depth_kind == "linear" else CAMERA_FIELDS

    def header(self) -> str:
        return (f"// hdao-diff shader: lang={self.lang} form={self.form} "
                f"depth={self.depth_kind} normals={int(self.normals)} mask={int(self.mask)} "
                f"composite={int(self.composite)} stage={self.stage or 'all'}")

    @classmethod
    def parse(cls, source: str) -> Variant:
        """The variant an emitted shader's header line declares."""
        m = _HEADER.search(source)
        if not m:
            raise ParameterError("shader: no '// hdao-diff shader:' header line (not emitted by "
                                 "hdao_diff.shaders)")
        try:
            f = dict(kv.split("=", 1) for kv in m.group(1).split())
            return cls(lang=f["lang"], form=f["form"], depth_kind=f["depth"],
                       normals=f["normals"] == "1", mask=f["mask"] == "1",
                       composite=f["composite"] == "1",
                       stage=None if f["stage"] == "all" else f["stage"])
        except (KeyError, ValueError) as e:
            raise ParameterError(f"shader: malformed header line {m.group(0)!r}") from e


def _names(v: Variant) -> dict[str, str]:
    """The `$g_f...` placeholders: plain names, or members of WGSL's uniform variable."""
    prefix = "hdao." if v.lang == "wgsl" else ""
    return {name: (prefix + name if any(name == u[0] for u in v.uniforms) else name)
            for name, _, _ in UNIFORM_FIELDS}


def _vec(s: Syntax, ty: str, values) -> str:
    return f"{s.types[ty]}({', '.join(values)})"


def _tables(s: Syntax, v: Variant) -> list[str]:
    k = 3 if v.normals else 2
    out: list[str] = []
    out.append(f"// k * total weight per quality (spec \"Result\"), k = {k}"
               f"{' with normals' if v.normals else ' without normals'}.")
    out += s.array("float", "g_fHDAONormalisation",
                   [float_literal(k * t) for t in TOTAL_WEIGHTS])
    if v.normals:
        out.append("// Spec \"Normals\": the normal rejection test's pair offsets.")
        out += s.array("int2", "g_i2NormalPairs",
                       [_vec(s, "int2", map(str, p)) for p in NORMAL_PAIRS])
    out.append(s.const("float", "g_fHDAORoundingSlack", float_literal(ROUNDING_SLACK)))
    return out


def _uniform_block(s: Syntax, v: Variant) -> list[str]:
    fields = v.uniforms
    if not fields:
        return []
    out = ["// Uniform block (binding 0): every member a 4-byte scalar, member i at byte 4 i."]
    members = [(s.types[t], n, what) for n, t, what in fields]
    if s.name == "hlsl":
        out += ["cbuffer HDAOConstants : register(b0)", "{"]
        out += [f"    {t} {n};  // {what}" for t, n, what in members]
        out.append("};")
    elif s.name == "glsl":
        out += ["layout(std140, set = 0, binding = 0) uniform HDAOConstants", "{"]
        out += [f"    {t} {n};  // {what}" for t, n, what in members]
        out.append("};")
    else:
        out += ["struct HDAOConstants {"]
        out += [f"    {n}: {t},  // {what}" for t, n, what in members]
        out += ["};", "@group(0) @binding(0) var<uniform> hdao: HDAOConstants;"]
    return out


def _baked(s: Syntax, v: Variant, params: Mapping[str, Any]) -> list[str]:
    out = []
    for _, name, value, note in parameter_values(params):
        out.append(s.const("float", name, float_literal(value)) + note)
    w, h = params["resolution"]
    sx, sy = params["kernel_scale"]
    out.append(s.const("int", "g_iHDAOQuality", str(int(params["quality"]))))
    out.append(f"// kernel scale ({sx:.9g}, {sy:.9g}) at {w}x{h}, proportional to the target size")
    out.append(s.const("float", "g_fHDAOKernelScaleX", float_literal(sx)))
    out.append(s.const("float", "g_fHDAOKernelScaleY", float_literal(sy)))
    out.append(s.const("float", "g_fHDAOFittedWidth", float_literal(w)))
    out.append(s.const("float", "g_fHDAOFittedHeight", float_literal(h)))
    return out


def _fit_notes(params: Mapping[str, Any]) -> list[str]:
    w, h = params["resolution"]
    lines = [f"// Fitted at {w}x{h}, quality {params['quality']}"
             + (f"; scenes: {', '.join(params['scenes'])}" if params.get("scenes") else "")]
    if "mse_fitted" in params:
        err = f"// hard-mode MSE {params['mse_fitted']:.6g}"
        if "mse_default" in params:
            err += f" (sample defaults: {params['mse_default']:.6g})"
        lines.append(err)
    return lines


def _binding_notes(v: Variant) -> list[str]:
    b = _resources.BINDINGS
    rows = []
    if v.uniforms:
        rows.append((b["constants"], "b0", "HDAOConstants, the uniform block below"))
    rows.append((b["depth"], "t0", f"g_txDepth: {v.depth_kind} depth, r32float, unfilterable"))
    if v.normals:
        rows.append((b["normals"], "t1", "g_txNormals: camera-space normals in xyz"))
    if v.mask:
        rows.append((b["mask"], "t2", "g_txMask: 1 where HDAO applies, 0 where it must not"))
    if v.composite:
        rows.append((b["colour"], "t3", "g_txColour: the colour to darken"))
    rows.append((b["sampler"], "s0", "g_SamplePointClamp: point (nearest), clamp-to-edge"))
    if "compute" in v.stages:
        fmt = "rgba32float" if v.composite else "r32float"
        rows.append((b["output"], "u0", f"g_rwOutput: the compute form's {fmt} output"))
    return [f"//   {n}  {reg:3s} {what}" for n, reg, what in rows]


def emit_variant(v: Variant, params: Mapping[str, Any] | None = None) -> str:
    """The shader text of variant `v`; `params` (load_params' form) is needed when baked."""
    s = SYNTAX[v.lang]
    what = "colour * AO" if v.composite else "AO"
    out = [v.header(),
           "// HDAO (AMD's HDAO10.1 ambient occlusion), hard mode: the sample's shader exactly,",
           "// generated by hdao-diff from the spec's steps (quoted in the comments). It writes "
           f"{what}."]
    if params is not None and v.form == "baked":
        out += _fit_notes(params)
    out += ["// Bindings (descriptor set / bind group 0; HLSL registers):", *_binding_notes(v)]
    if v.lang == "glsl":
        out += ["", "#version 450"]
    out.append("")
    if v.form == "baked":
        if params is None:
            raise ParameterError("params: a baked shader needs the fitted parameters")
        out += _baked(s, v, params) + [""]
    block = _uniform_block(s, v)
    if block:
        out += block + [""]
    out += _tables(s, v) + [""]
    res = _resources.RESOURCES[v.lang]
    for key, on in (("depth", True), ("normals", v.normals), ("mask", v.mask),
                    ("colour", v.composite)):
        if on:
            out.append(res[key].strip("\n"))
            out.append("")
    neutral = _pass.pass_text(v.depth_kind, v.normals, v.mask, v.composite)
    out += s.lines(neutral, _names(v))
    out.append("")
    stage = v.stage or "all"
    out.append(_resources.entries(v.lang, stage, v.composite))
    return "\n".join(out)


def emit(
    params: str | os.PathLike | Mapping[str, Any] | None,
    lang: str,
    *,
    form: str = "baked",
    depth_kind: str | None = None,
    normals: bool | None = None,
    mask: bool = False,
    composite: bool = False,
    stage: str | None = None,
) -> str:
    """The HDAO pass (hard mode) as HLSL, GLSL 4.50 or WGSL source text.

    params: a params.json path or mapping (the fitted constants; needed for the baked form),
        e.g. an HDAO module's `to_params()`.
    form: "baked" (the constants as literals: undetermined parameters ship their bound) or
        "uniform" (every parameter in the uniform block, see UNIFORM_FIELDS).
    depth_kind: the depth buffer's encoding, one of DEPTH_KINDS (all but linear take the camera's
        near and far planes as uniforms); None: the one params' ground truth records, else "linear".
    normals: read a normals texture; None: as the params were fitted (normal_scale present).
    mask: read a mask texture. composite: write colour * AO. stage: GLSL's stage (fragment or
        compute, default compute); HLSL and WGSL hold every stage.
    """
    p = report = None
    if params is not None:
        raw = _read(params)
        report = load_report(raw)
        p = {**load_params(raw), **{k: report[k] for k in ("undetermined", "scenes",
                                                            "mse_fitted", "mse_default")
                                    if report.get(k)}}
    if depth_kind is None:
        depth_kind = recorded_depth_kind(report)
    if normals is None:
        normals = p is not None and "normal_scale" in p
    v = Variant(lang, form, depth_kind, bool(normals), bool(mask), bool(composite), stage)
    return emit_variant(v, p)


def recorded_depth_kind(report: Mapping[str, Any] | None) -> str:
    """The depth encoding params.json's report's ground-truth records name (an engine's own
    buffers), else linear (rendered scenes hand the op camera Z)."""
    kinds = {g.get("depth_kind") for g in (report or {}).get("groundtruth") or []
             if isinstance(g, Mapping)} - {None}
    if len(kinds) > 1:
        raise ParameterError(f"params: ground truth of several depth kinds ({sorted(kinds)}); "
                             "pass depth_kind")
    return kinds.pop() if kinds else "linear"
