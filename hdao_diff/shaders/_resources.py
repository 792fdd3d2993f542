"""Per-language text: resource declarations, the texture helpers the pass calls, and the entry
points. Bindings are the same in every language (descriptor set / bind group 0):

    0  b0  HDAOConstants   uniform block (the uniform form; the camera planes of a baked pass)
    1  t0  g_txDepth       depth, one float channel (r32float), unfilterable
    2  t1  g_txNormals     camera-space normals in xyz (rgba32float), when the pass takes them
    3  t2  g_txMask        mask in x (r8unorm or a float format): 1 where HDAO applies
    4  t3  g_txColour      colour, for the colour * AO output
    5  s0  g_SamplePointClamp   point sampling, clamp-to-edge (a non-filtering sampler)
    6  u0  g_rwOutput      the compute form's output: r32float (AO) or rgba32float (colour * AO)
"""

from __future__ import annotations

BINDINGS = {"constants": 0, "depth": 1, "normals": 2, "mask": 3, "colour": 4, "sampler": 5,
            "output": 6}

#: Entry point names per language and stage.
ENTRY_POINTS = {
    "hlsl": {"vertex": "HDAOFullscreenVS", "fragment": "HDAOPS", "compute": "HDAOCS"},
    "glsl": {"fragment": "main", "compute": "main"},
    "wgsl": {"vertex": "hdao_fullscreen_vs", "fragment": "hdao_fs", "compute": "hdao_cs"},
}

WORKGROUP = (8, 8)

# --- HLSL -------------------------------------------------------------------------------------

HLSL_RESOURCES = {
    "depth": """
Texture2D<float> g_txDepth : register(t0);
SamplerState g_SamplePointClamp : register(s0);

int2 HDAOSize()
{
    uint uWidth, uHeight;
    g_txDepth.GetDimensions(uWidth, uHeight);
    return int2(uWidth, uHeight);
}

float HDAOLoadDepth(int2 i2Pixel)
{
    return g_txDepth.Load(int3(i2Pixel, 0));
}

float4 HDAOGatherDepth(float2 f2UV)
{
    return g_txDepth.Gather(g_SamplePointClamp, f2UV);
}

float4 HDAOLess(float4 f4A, float4 f4B)
{
    return (float4)(f4A < f4B);
}
""",
    "normals": """
Texture2D<float4> g_txNormals : register(t1);

float3 HDAOLoadNormal(int2 i2Pixel)
{
    return g_txNormals.Load(int3(i2Pixel, 0)).xyz;
}

float4 HDAOGatherNormalX(float2 f2UV)
{
    return g_txNormals.GatherRed(g_SamplePointClamp, f2UV);
}

float4 HDAOGatherNormalY(float2 f2UV)
{
    return g_txNormals.GatherGreen(g_SamplePointClamp, f2UV);
}

float4 HDAOGatherNormalZ(float2 f2UV)
{
    return g_txNormals.GatherBlue(g_SamplePointClamp, f2UV);
}
""",
    "mask": """
Texture2D<float> g_txMask : register(t2);

float HDAOLoadMask(int2 i2Pixel)
{
    return g_txMask.Load(int3(i2Pixel, 0));
}
""",
    "colour": """
Texture2D<float4> g_txColour : register(t3);

float4 HDAOLoadColour(int2 i2Pixel)
{
    return g_txColour.Load(int3(i2Pixel, 0));
}
""",
}

HLSL_ENTRIES = """
// A full-screen triangle: Draw(3, 0) with no vertex buffer.
float4 HDAOFullscreenVS(uint uVertex : SV_VertexID) : SV_Position
{
    float2 f2UV = float2((uVertex << 1) & 2, uVertex & 2);
    return float4(f2UV * float2(2.0, -2.0) + float2(-1.0, 1.0), 0.0, 1.0);
}

// The pixel shader, as the sample runs it: one full-screen pass.
$type HDAOPS(float4 f4Position : SV_Position) : SV_Target
{
    return $call(int2(f4Position.xy));
}

// The compute form: one thread per pixel, $wx x $wy groups.
RWTexture2D<$type> g_rwOutput : register(u0);

[numthreads($wx, $wy, 1)]
void HDAOCS(uint3 u3Id : SV_DispatchThreadID)
{
    int2 i2Pixel = int2(u3Id.xy);
    if (any(i2Pixel >= HDAOSize()))
        return;
    g_rwOutput[u3Id.xy] = $call(i2Pixel);
}
"""

# --- GLSL 4.50 (Vulkan): separate textures and a sampler, combined at each access ------------

GLSL_RESOURCES = {
    "depth": """
layout(set = 0, binding = 1) uniform texture2D g_txDepth;
layout(set = 0, binding = 5) uniform sampler g_SamplePointClamp;

ivec2 HDAOSize()
{
    return textureSize(sampler2D(g_txDepth, g_SamplePointClamp), 0);
}

float HDAOLoadDepth(ivec2 i2Pixel)
{
    return texelFetch(sampler2D(g_txDepth, g_SamplePointClamp), i2Pixel, 0).x;
}

vec4 HDAOGatherDepth(vec2 f2UV)
{
    return textureGather(sampler2D(g_txDepth, g_SamplePointClamp), f2UV, 0);
}

vec4 HDAOLess(vec4 f4A, vec4 f4B)
{
    return vec4(lessThan(f4A, f4B));
}
""",
    "normals": """
layout(set = 0, binding = 2) uniform texture2D g_txNormals;

vec3 HDAOLoadNormal(ivec2 i2Pixel)
{
    return texelFetch(sampler2D(g_txNormals, g_SamplePointClamp), i2Pixel, 0).xyz;
}

vec4 HDAOGatherNormalX(vec2 f2UV)
{
    return textureGather(sampler2D(g_txNormals, g_SamplePointClamp), f2UV, 0);
}

vec4 HDAOGatherNormalY(vec2 f2UV)
{
    return textureGather(sampler2D(g_txNormals, g_SamplePointClamp), f2UV, 1);
}

vec4 HDAOGatherNormalZ(vec2 f2UV)
{
    return textureGather(sampler2D(g_txNormals, g_SamplePointClamp), f2UV, 2);
}
""",
    "mask": """
layout(set = 0, binding = 3) uniform texture2D g_txMask;

float HDAOLoadMask(ivec2 i2Pixel)
{
    return texelFetch(sampler2D(g_txMask, g_SamplePointClamp), i2Pixel, 0).x;
}
""",
    "colour": """
layout(set = 0, binding = 4) uniform texture2D g_txColour;

vec4 HDAOLoadColour(ivec2 i2Pixel)
{
    return texelFetch(sampler2D(g_txColour, g_SamplePointClamp), i2Pixel, 0);
}
""",
}

GLSL_ENTRIES = {
    "fragment": """
// The fragment shader of one full-screen pass (draw a full-screen triangle).
layout(location = 0) out $type o_Output;

void main()
{
    o_Output = $call(ivec2(gl_FragCoord.xy));
}
""",
    "compute": """
// The compute form: one invocation per pixel, $wx x $wy groups.
layout(local_size_x = $wx, local_size_y = $wy, local_size_z = 1) in;
layout(set = 0, binding = 6, $format) uniform writeonly image2D g_rwOutput;

void main()
{
    ivec2 i2Pixel = ivec2(gl_GlobalInvocationID.xy);
    if (any(greaterThanEqual(i2Pixel, HDAOSize())))
        return;
    imageStore(g_rwOutput, i2Pixel, $store);
}
""",
}

# --- WGSL -------------------------------------------------------------------------------------

WGSL_RESOURCES = {
    "depth": """
@group(0) @binding(1) var g_txDepth: texture_2d<f32>;
@group(0) @binding(5) var g_SamplePointClamp: sampler;

fn HDAOSize() -> vec2<i32> {
    return vec2<i32>(textureDimensions(g_txDepth));
}

fn HDAOLoadDepth(i2Pixel: vec2<i32>) -> f32 {
    return textureLoad(g_txDepth, i2Pixel, 0).x;
}

fn HDAOGatherDepth(f2UV: vec2<f32>) -> vec4<f32> {
    return textureGather(0, g_txDepth, g_SamplePointClamp, f2UV);
}

fn HDAOLess(f4A: vec4<f32>, f4B: vec4<f32>) -> vec4<f32> {
    return select(vec4<f32>(0.0), vec4<f32>(1.0), f4A < f4B);
}
""",
    "normals": """
@group(0) @binding(2) var g_txNormals: texture_2d<f32>;

fn HDAOLoadNormal(i2Pixel: vec2<i32>) -> vec3<f32> {
    return textureLoad(g_txNormals, i2Pixel, 0).xyz;
}

fn HDAOGatherNormalX(f2UV: vec2<f32>) -> vec4<f32> {
    return textureGather(0, g_txNormals, g_SamplePointClamp, f2UV);
}

fn HDAOGatherNormalY(f2UV: vec2<f32>) -> vec4<f32> {
    return textureGather(1, g_txNormals, g_SamplePointClamp, f2UV);
}

fn HDAOGatherNormalZ(f2UV: vec2<f32>) -> vec4<f32> {
    return textureGather(2, g_txNormals, g_SamplePointClamp, f2UV);
}
""",
    "mask": """
@group(0) @binding(3) var g_txMask: texture_2d<f32>;

fn HDAOLoadMask(i2Pixel: vec2<i32>) -> f32 {
    return textureLoad(g_txMask, i2Pixel, 0).x;
}
""",
    "colour": """
@group(0) @binding(4) var g_txColour: texture_2d<f32>;

fn HDAOLoadColour(i2Pixel: vec2<i32>) -> vec4<f32> {
    return textureLoad(g_txColour, i2Pixel, 0);
}
""",
}

WGSL_ENTRIES = """
// A full-screen triangle: draw 3 vertices, no vertex buffer.
@vertex
fn hdao_fullscreen_vs(@builtin(vertex_index) uVertex: u32) -> @builtin(position) vec4<f32> {
    let f2UV = vec2<f32>(f32((uVertex << 1u) & 2u), f32(uVertex & 2u));
    return vec4<f32>(f2UV * vec2<f32>(2.0, -2.0) + vec2<f32>(-1.0, 1.0), 0.0, 1.0);
}

// The fragment shader of one full-screen pass.
@fragment
fn hdao_fs(@builtin(position) f4Position: vec4<f32>) -> @location(0) $type {
    return $call(vec2<i32>(f4Position.xy));
}

// The compute form: one invocation per pixel, $wx x $wy groups.
@group(0) @binding(6) var g_rwOutput: texture_storage_2d<$format, write>;

@compute @workgroup_size($wx, $wy, 1)
fn hdao_cs(@builtin(global_invocation_id) u3Id: vec3<u32>) {
    let i2Pixel = vec2<i32>(u3Id.xy);
    if (any(i2Pixel >= HDAOSize())) {
        return;
    }
    textureStore(g_rwOutput, i2Pixel, $store);
}
"""

RESOURCES = {"hlsl": HLSL_RESOURCES, "glsl": GLSL_RESOURCES, "wgsl": WGSL_RESOURCES}


def entries(lang: str, stage: str, composite: bool) -> str:
    """The entry points' text (HLSL and WGSL: every stage in one file; GLSL: `stage`)."""
    kind = "float4" if composite else "float"
    call = "HDAOComposite" if composite else "HDAO"
    store = f"{call}(i2Pixel)" if composite else None
    if lang == "hlsl":
        text, t = HLSL_ENTRIES, kind
    elif lang == "glsl":
        text, t = GLSL_ENTRIES[stage], "vec4" if composite else "float"
        store = store or "vec4(HDAO(i2Pixel), 0.0, 0.0, 0.0)"
    else:
        text, t = WGSL_ENTRIES, "vec4<f32>" if composite else "f32"
        store = store or "vec4<f32>(HDAO(i2Pixel), 0.0, 0.0, 0.0)"
    fmt = {"glsl": ("rgba32f", "r32f"), "wgsl": ("rgba32float", "r32float")}.get(lang, ("", ""))
    subs = {"$type": t, "$call": call, "$store": store or "", "$wx": str(WORKGROUP[0]),
            "$wy": str(WORKGROUP[1]), "$format": fmt[0] if composite else fmt[1]}
    for k, v in subs.items():
        text = text.replace(k, v)
    return text.strip("\n") + "\n"
