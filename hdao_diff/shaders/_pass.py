"""The HDAO pass, hard mode, written once in the neutral notation of `_syntax` (see there).

Each block names the spec's step it implements (HDAO_SPEC.md's section titles, quoted). The
pass mirrors `hdao_diff._kernel` (the readable definition) and the HDAO10.1 sample's structure:
per gather, two `Gather`s (the quad at r and its mirror through the pixel), the four lanes as
one 4-wide vector. Texture access, sizes and the bool-to-float compare are the only per-language
helpers (`_resources`); everything else is shared text.
"""

from __future__ import annotations

from .._pattern import RINGS, WEIGHTS
from ._constants import float_literal

# --- Depth encodings (spec: "Inputs") ---------------------------------------------------------

DEPTH_LINEAR = """
// Spec "Inputs", linear: the buffer holds camera Z; sky is +inf (from 1e38 on counts as sky).
fn float4 HDAOGeometry(float4 f4Depth) {
    return HDAOLess(f4Depth, $float4(1e38, 1e38, 1e38, 1e38));
}

// Camera Z, finite everywhere: sky lanes are dropped by HDAOGeometry, never tested.
fn float4 HDAOCameraZ(float4 f4Depth) {
    return min(f4Depth, $float4(1e38, 1e38, 1e38, 1e38));
}
"""

DEPTH_PLANES = """
// Spec "Inputs", $kind: e = $e_expr, which is 0 on the far-plane clear value (sky).
fn float4 HDAOFarDistance(float4 f4Depth) {
    return $e_code;
}

fn float4 HDAOGeometry(float4 f4Depth) {
    return HDAOLess($float4(0.0, 0.0, 0.0, 0.0), HDAOFarDistance(f4Depth));
}

// z = Q near / (Q - d), Q = far / (far - near), evaluated as near / (a + e (1 - a)) with
// a = near / far: the same function without the cancellation of Q - d near the far plane.
// Sky lanes (e = 0) get a finite z that HDAOGeometry drops.
fn float4 HDAOCameraZ(float4 f4Depth) {
    let float fA = $g_fZNear / $g_fZFar;
    let float4 f4E = max(HDAOFarDistance(f4Depth), $float4(1e-30, 1e-30, 1e-30, 1e-30));
    return $g_fZNear / (fA + f4E * (1.0 - fA));
}
"""

E_CODE = {"hardware": ("1 - d", "1.0 - f4Depth"), "reversed": ("d", "f4Depth")}

# --- Pattern, valley test, normals ------------------------------------------------------------

COMMON = """
// Spec "Sample pattern", kernel scale: the fitted scale at the fitted size, proportional to
// the render target's size (multiplied before dividing, so a scale exact at the fitted size
// stays exact at it).
fn float2 HDAOKernelScale(float2 f2RTSize) {
    let float2 f2Fitted = $float2($g_fHDAOKernelScaleX, $g_fHDAOKernelScaleY);
    return f2RTSize * f2Fitted / $float2($g_fHDAOFittedWidth, $g_fHDAOFittedHeight);
}

// Spec "Valley test": a sample passes when accept < zc - zs < reject (4 lanes at once).
fn float4 HDAOValley(float4 f4Diff) {
    let float fA = $g_fHDAOAcceptRadius;
    let float fR = $g_fHDAORejectRadius;
    return HDAOLess($float4(fA, fA, fA, fA), f4Diff) * HDAOLess(f4Diff, $float4(fR, fR, fR, fR));
}
"""

NORMALS = """
// Spec "Normals": unit normals, a zero vector (no normal) staying zero.
fn float3 HDAOUnit(float3 f3N) {
    let float fSq = (f3N.x * f3N.x + f3N.y * f3N.y) + f3N.z * f3N.z;
    return f3N / sqrt(max(fSq, 1e-30));
}

// The z component of the unit normals of a gathered quad, lanes x, y, z, w.
fn float4 HDAOGatherUnitNZ(float2 f2UV) {
    let float4 f4X = HDAOGatherNormalX(f2UV);
    let float4 f4Y = HDAOGatherNormalY(f2UV);
    let float4 f4Z = HDAOGatherNormalZ(f2UV);
    let float4 f4Sq = (f4X * f4X + f4Y * f4Y) + f4Z * f4Z;
    return f4Z / sqrt(max(f4Sq, $float4(1e-30, 1e-30, 1e-30, 1e-30)));
}

// Spec "Normals", the normal rejection test: four pairs at fixed offsets (not kernel-scaled)
// and their mirrors -(offset + (1, 1)), clamped to the screen. 0 means a flat region.
fn float HDAONormalGate(int2 i2Pixel, int2 i2Size) {
    let int2 i2Max = i2Size - $int2(1, 1);
    var float fSum = 0.0;
    for iPair < 4 {
        let int2 i2A = clamp(i2Pixel + g_i2NormalPairs[iPair], $int2(0, 0), i2Max);
        let int2 i2B = clamp(i2Pixel - g_i2NormalPairs[iPair] - $int2(1, 1), $int2(0, 0), i2Max);
        let float3 f3A = HDAOUnit(HDAOLoadNormal(i2A));
        let float3 f3B = HDAOUnit(HDAOLoadNormal(i2B));
        let float fDot = (f3A.x * f3B.x + f3A.y * f3B.y) + f3A.z * f3B.z;
        if (!(fDot > $g_fAcceptAngle)) {
            fSum += 1.0 - abs(fDot) / 4.0;
        }
    }
    if (fSum > 0.0) {
        return 0.5 + fSum / 4.0;
    }
    return 0.0;
}
"""

# --- The pass ---------------------------------------------------------------------------------

PASS_HEAD = """
// The AO of one pixel.
fn float HDAO(int2 i2Pixel) {
    let float fDepth = HDAOLoadDepth(i2Pixel);
    let float4 f4Depth = $float4(fDepth, fDepth, fDepth, fDepth);
    // Spec "Inputs", sky: a pixel no geometry covers gets AO = 1.
    if (HDAOGeometry(f4Depth).x == 0.0) {
        return 1.0;
    }
"""

PASS_MASK = """
    // Spec "Low-density meshes": where the mask is 0 the pixel keeps AO = 1.
    if (HDAOLoadMask(i2Pixel) < 0.5) {
        return 1.0;
    }
"""

PASS_CENTRE = """
    let float fCenterZ = HDAOCameraZ(f4Depth).x;
"""

PASS_NORMALS_CENTRE = """
    // Spec "Normals": f <= 0.5 (a flat region) gives no occlusion at all.
    let float fGate = HDAONormalGate(i2Pixel, HDAOSize());
    if (fGate == 0.0) {
        return 1.0;
    }
    let float fCenterZN = fCenterZ + HDAOUnit(HDAOLoadNormal(i2Pixel)).z * $g_fNormalScale;
"""

GATHER = """
// One gather of the pattern (spec "Sample pattern"): the weighted valleys of its four lanes,
// lanes x, y, z, w at once. f2Pattern is its offset at 1024x768, f4Weight its lane weights.
fn float4 HDAOGather(int2 i2Pixel, float fCenterZ,$centre_zn float2 f2Pattern, float4 f4Weight) {
    let float2 f2Size = $float2(HDAOSize());
    // r = floor(scale * offset + 0.5), halves rounding up.
    let float2 f2Offset = HDAOKernelScale(f2Size) * f2Pattern;
    let float2 f2R = floor(f2Offset + 0.5 + g_fHDAORoundingSlack);
    // The quad whose top-left is the pixel + r, gathered at its centre (the corner shared by
    // its four texels): lanes x, y, z, w are r + (0, 1), (1, 1), (1, 0), (0, 0).
    let float2 f2UV = ($float2(i2Pixel) + f2R + 1.0) / f2Size;
    // Its twin, the quad mirrored through the pixel (top-left -(r + (1, 1))): lanes z, w, x, y
    // there are the exact reflections of lanes x, y, z, w here.
    let float2 f2MirrorUV = ($float2(i2Pixel) - f2R) / f2Size;
    let float4 f4D = HDAOGatherDepth(f2UV);
    let float4 f4MirrorD = HDAOGatherDepth(f2MirrorUV).zwxy;
    // Spec "Inputs", sky: a sky sample never passes.
    let float4 f4Geometry = HDAOGeometry(f4D) * HDAOGeometry(f4MirrorD);
    let float4 f4Z = HDAOCameraZ(f4D);
    let float4 f4MirrorZ = HDAOCameraZ(f4MirrorD);
    // Spec "Valley test": a twin pair is a valley when both of its samples pass.
    var float4 f4Valley = HDAOValley(fCenterZ - f4Z) * HDAOValley(fCenterZ - f4MirrorZ);
$normals    // Each valley adds its lane weight.
    return f4Weight * (f4Valley * f4Geometry);
}

// S + the terms of one gather, lane by lane in x, y, z, w order.
fn float HDAOAdd(float fSum, float4 f4Terms) {
    return (((fSum + f4Terms.x) + f4Terms.y) + f4Terms.z) + f4Terms.w;
}
"""

GATHER_NORMALS = """
    // Spec "Normals": the same test on the normal-offset depths z + nz * normal scale.
    let float4 f4ZN = f4Z + HDAOGatherUnitNZ(f2UV) * $g_fNormalScale;
    let float4 f4MirrorZN = f4MirrorZ + HDAOGatherUnitNZ(f2MirrorUV).zwxy * $g_fNormalScale;
    f4Valley += HDAOValley(fCenterZN - f4ZN) * HDAOValley(fCenterZN - f4MirrorZN);
"""


def _gathers(normals: bool) -> str:
    """The pattern as one call per gather, ring by ring (quality q runs rings 1..q), the
    sample's offsets and lane weights as the arguments: no table indexed at run time (naga
    copies a constant array at each dynamic index)."""
    centre = "fCenterZ, fCenterZN" if normals else "fCenterZ"
    out = ["    var float fOcclusion = 0.0;"]
    for ring, (offsets, weights) in enumerate(zip(RINGS, WEIGHTS, strict=True), start=1):
        indent = "    "
        out.append(f"    // Spec \"Sample pattern\", ring {ring}: {len(offsets)} gathers")
        if ring > 1:
            out.append(f"    if ($g_iHDAOQuality >= {ring}) {{")
            indent = "        "
        for o, w in zip(offsets, weights, strict=True):
            pattern = f"$float2({', '.join(map(float_literal, o))})"
            weight = f"$float4({', '.join(map(float_literal, w))})"
            out.append(f"{indent}fOcclusion = HDAOAdd(fOcclusion, HDAOGather(i2Pixel, "
                       f"{centre}, {pattern}, {weight}));")
        if ring > 1:
            out.append("    }")
    return "\n".join(out) + "\n"


PASS_GATE = """
    fOcclusion = fOcclusion * fGate;
"""

PASS_RESULT = """
    // Spec "Result": AO = 1 - clamp(intensity * S / (k * total), 0, 1).
    let float fNormalisation = g_fHDAONormalisation[$g_iHDAOQuality - 1];
    let float fScaled = fOcclusion * ($g_fHDAOIntensity / fNormalisation);
    return 1.0 - clamp(fScaled, 0.0, 1.0);
}
"""

COMPOSITE = """
// Spec "Result": the sample composites colour * AO (alpha kept).
fn float4 HDAOComposite(int2 i2Pixel) {
    let float4 f4Colour = HDAOLoadColour(i2Pixel);
    return $float4(f4Colour.rgb * HDAO(i2Pixel), f4Colour.a);
}
"""


def pass_text(depth_kind: str, normals: bool, mask: bool, composite: bool) -> str:
    """The neutral text of the helpers and the pass for one variant."""
    if depth_kind == "linear":
        depth = DEPTH_LINEAR
    else:
        e_doc, e_code = E_CODE[depth_kind]
        depth = (DEPTH_PLANES.replace("$kind", depth_kind).replace("$e_expr", e_doc)
                 .replace("$e_code", e_code))
    parts = [depth, COMMON]
    if normals:
        parts.append(NORMALS)
    gather = GATHER.replace("$centre_zn", " float fCenterZN," if normals else "")
    parts.append(gather.replace("$normals", GATHER_NORMALS.lstrip("\n") if normals else ""))
    body = [PASS_HEAD]
    if mask:
        body.append(PASS_MASK)
    body.append(PASS_CENTRE)
    if normals:
        body.append(PASS_NORMALS_CENTRE)
    body.append(_gathers(normals))
    if normals:
        body.append(PASS_GATE)
    body.append(PASS_RESULT)
    parts.append("".join(b.strip("\n") + "\n" for b in body))
    if composite:
        parts.append(COMPOSITE)
    return "\n\n".join(p.strip("\n") for p in parts) + "\n"
