"""Run an emitted shader through wgpu (wgpu-py) on any adapter: lavapipe (Mesa's CPU Vulkan
device), or a real GPU where one is present. HLSL and GLSL go in as SPIR-V (naga translates
it), WGSL as text.

Inputs are uploaded as the pass expects them: depth as r32float (a depth32float texture takes
no upload, and the pass only reads it), normals as rgba32float, the mask as r8unorm, colour as
rgba32float; one point, clamp-to-edge sampler. The output is read back (rows padded to 256
bytes, as copies require) into a NumPy array.
"""

from __future__ import annotations

import functools
import os
import struct
import tempfile
import time
from collections.abc import Mapping
from typing import Any

import numpy as np

from .._errors import ParameterError, ShapeError
from .._params import check_near_far
from .._params_file import load_params
from ._emit import Variant
from ._resources import BINDINGS, ENTRY_POINTS, WORKGROUP
from ._toolchain import ShaderError, compile_spirv

#: The vertex stage used with a GLSL fragment shader (a GLSL file holds one stage): the same
#: full-screen triangle as the HLSL and WGSL files' own.
_FULLSCREEN_VS = """
@vertex
fn vs(@builtin(vertex_index) i: u32) -> @builtin(position) vec4<f32> {
    let uv = vec2<f32>(f32((i << 1u) & 2u), f32(i & 2u));
    return vec4<f32>(uv * vec2<f32>(2.0, -2.0) + vec2<f32>(-1.0, 1.0), 0.0, 1.0);
}
"""


class NoAdapterError(ShaderError):
    """No GPU adapter (Vulkan, Metal or D3D12; lavapipe counts) is available to wgpu."""


def _wgpu():
    # wgpu's Vulkan loader logs errors when XDG_RUNTIME_DIR is unset: give it a private one.
    if not os.environ.get("XDG_RUNTIME_DIR"):
        os.environ["XDG_RUNTIME_DIR"] = tempfile.mkdtemp(prefix="hdao-xdg-")
    try:
        import wgpu
    except ImportError as e:
        raise NoAdapterError("wgpu is not installed (pip install wgpu, or the dev extra)") from e
    return wgpu


@functools.cache
def _device():
    wgpu = _wgpu()
    try:
        adapter = wgpu.gpu.request_adapter_sync(power_preference="high-performance")
    except Exception as e:  # wgpu raises its own error types, varying with the version
        raise NoAdapterError(f"no GPU adapter: {e}") from e
    if adapter is None:
        raise NoAdapterError("no GPU adapter (install mesa-vulkan-drivers for lavapipe)")
    return adapter, adapter.request_device_sync()


def adapter_name() -> str:
    """The adapter the runner uses, e.g. 'llvmpipe (LLVM 15.0.6, 256 bits) (Vulkan, CPU)'."""
    info = _device()[0].info
    return f"{info['device']} ({info['backend_type']}, {info['adapter_type']})"


def _module(source: str, v: Variant, stage: str):
    wgpu = _wgpu()
    device = _device()[1]
    code: Any = source if v.lang == "wgsl" else compile_spirv(source, v, stage)
    try:
        module = device.create_shader_module(code=code)
        messages = module.get_compilation_info_sync()
    except wgpu.GPUError as e:
        raise ShaderError(f"{v.lang} {stage}: rejected by wgpu (naga): {e}") from e
    if messages:
        raise ShaderError(f"{v.lang} {stage}: naga reported: "
                          + "; ".join(str(m.message) for m in messages))
    return module


def validate(source: str) -> Variant:
    """Compile and validate every stage of an emitted shader: glslangValidator and spirv-val
    (HLSL, GLSL), then naga through wgpu (all three; it reads the SPIR-V of the others). Any
    error or warning raises ShaderError. Returns the shader's variant."""
    v = Variant.parse(source)
    for stage in v.stages:
        _module(source, v, stage)
    if v.lang == "hlsl":
        compile_spirv(source, v, "vertex")
    return v


def _as_image(name: str, x: Any, channels: tuple[int, ...], shape: tuple[int, int] | None):
    """x as an array of shape (H, W) (channels empty) or (C, H, W), C one of channels."""
    a = np.asarray(x)
    if channels:
        ok = a.ndim == 3 and a.shape[0] in channels
        want = f"({' or '.join(map(str, channels))}, H, W)"
    else:
        ok, want = a.ndim == 2, "(H, W)"
    if not ok:
        raise ShapeError(f"{name}: expected shape {want}, got {a.shape}")
    if shape is not None and a.shape[-2:] != shape:
        raise ShapeError(f"{name}: expected (H, W) = {shape} like depth, got {a.shape[-2:]}")
    return a


class Runner:
    """One emitted shader, compiled once, run on many inputs: `runner(depth, ...)`.

    shader: the emitted text, or a path to a file `emit` / `hdao-shader` / `hdao-fit` wrote
    (its header line says what it takes). stage: fragment or compute (GLSL: the file's own;
    HLSL and WGSL: default compute).
    """

    def __init__(self, shader: str | os.PathLike, stage: str | None = None) -> None:
        text = os.fspath(shader)
        if "\n" not in text and os.path.exists(text):
            with open(text, encoding="utf-8") as f:
                text = f.read()
        self.source = text
        self.variant = v = Variant.parse(text)
        if v.stage is not None and stage not in (None, v.stage):
            raise ParameterError(f"stage: this GLSL file is its {v.stage} stage, not {stage!r}")
        self.stage = stage or v.stage or "compute"
        if self.stage not in v.stages:
            raise ParameterError(f"stage: expected fragment or compute, got {self.stage!r}")
        wgpu = _wgpu()
        self._device = device = _device()[1]
        visibility = (wgpu.ShaderStage.COMPUTE if self.stage == "compute"
                      else wgpu.ShaderStage.FRAGMENT)
        self._out_format = "rgba32float" if v.composite else "r32float"
        entries = []
        if v.uniforms:
            entries.append({"binding": BINDINGS["constants"], "visibility": visibility,
                            "buffer": {"type": "uniform"}})
        for key, on in (("depth", True), ("normals", v.normals), ("mask", v.mask),
                        ("colour", v.composite)):
            if on:
                entries.append({"binding": BINDINGS[key], "visibility": visibility,
                                "texture": {"sample_type": "unfilterable-float",
                                            "view_dimension": "2d"}})
        entries.append({"binding": BINDINGS["sampler"], "visibility": visibility,
                        "sampler": {"type": "non-filtering"}})
        if self.stage == "compute":
            # HLSL's RWTexture2D is read-write in SPIR-V; GLSL's writeonly image and WGSL's
            # write storage are write-only.
            access = "read-write" if v.lang == "hlsl" else "write-only"
            entries.append({"binding": BINDINGS["output"], "visibility": visibility,
                            "storage_texture": {"access": access, "format": self._out_format,
                                                "view_dimension": "2d"}})
        self._layout = device.create_bind_group_layout(entries=entries)
        playout = device.create_pipeline_layout(bind_group_layouts=[self._layout])
        module = _module(text, v, self.stage)
        entry = ENTRY_POINTS[v.lang][self.stage]
        if self.stage == "compute":
            self._pipeline = device.create_compute_pipeline(
                layout=playout, compute={"module": module, "entry_point": entry})
        else:
            if v.lang == "glsl":
                vs, vs_entry = device.create_shader_module(code=_FULLSCREEN_VS), "vs"
            else:
                vs = _module(text, v, "vertex") if v.lang == "hlsl" else module
                vs_entry = ENTRY_POINTS[v.lang]["vertex"]
            self._pipeline = device.create_render_pipeline(
                layout=playout,
                vertex={"module": vs, "entry_point": vs_entry, "buffers": []},
                primitive={"topology": "triangle-list"},
                fragment={"module": module, "entry_point": entry,
                          "targets": [{"format": self._out_format}]},
            )
        self._sampler = device.create_sampler(
            address_mode_u="clamp-to-edge", address_mode_v="clamp-to-edge",
            mag_filter="nearest", min_filter="nearest", mipmap_filter="nearest")

    # -- inputs ---------------------------------------------------------------------------
    def _texture(self, data: np.ndarray, fmt: str):
        wgpu = _wgpu()
        h, w = data.shape[:2]
        tex = self._device.create_texture(
            size=(w, h, 1), format=fmt,
            usage=wgpu.TextureUsage.TEXTURE_BINDING | wgpu.TextureUsage.COPY_DST)
        data = np.ascontiguousarray(data)
        self._device.queue.write_texture(
            {"texture": tex}, data.tobytes(),
            {"bytes_per_row": data.strides[0], "rows_per_image": h}, (w, h, 1))
        return tex

    def _uniform_bytes(self, params, near, far) -> bytes:
        v = self.variant
        values: dict[str, float] = {}
        if v.depth_kind != "linear":
            if near is None or far is None:
                raise ParameterError(f"near, far: {v.depth_kind} depth needs the camera planes")
            values["g_fZNear"], values["g_fZFar"] = check_near_far(near, far)
        if v.form == "uniform":
            if params is None:
                raise ParameterError("params: a uniform-form shader needs the parameters")
            p = load_params(params)
            from ._constants import parameter_values

            for _, name, value, _ in parameter_values(p):
                values[name] = value
            values["g_iHDAOQuality"] = p["quality"]
            values["g_fHDAOKernelScaleX"], values["g_fHDAOKernelScaleY"] = p["kernel_scale"]
            values["g_fHDAOFittedWidth"], values["g_fHDAOFittedHeight"] = p["resolution"]
        elif params is not None:
            raise ParameterError("params: this shader has its constants baked in; emit it "
                                 "with form='uniform' to pass them at run time")
        out = b""
        for name, ty, _ in v.uniforms:
            x = values.get(name, 0.0)
            out += struct.pack("<i", int(x)) if ty == "int" else struct.pack("<f", float(x))
        return out

    def _bind_group(self, depth, normals, mask, colour, params, near, far):
        wgpu = _wgpu()
        v = self.variant
        d = _as_image("depth", depth, (), None).astype(np.float32)
        shape = d.shape
        if normals is not None and not v.normals:
            raise ParameterError("normals: this shader takes none (emit it with normals=True)")
        if v.normals and normals is None:
            raise ParameterError("normals: this shader reads a normals texture; pass (3, H, W)")
        if mask is not None and not v.mask:
            raise ParameterError("mask: this shader takes none (emit it with mask=True)")
        if v.mask and mask is None:
            raise ParameterError("mask: this shader reads a mask; pass (H, W) bools")
        if (colour is None) == v.composite:
            raise ParameterError("colour: pass (3 or 4, H, W) exactly when the shader "
                                 "composites colour * AO")
        entries = []
        keep = []
        if v.uniforms:
            buf = self._device.create_buffer_with_data(
                data=self._uniform_bytes(params, near, far), usage=wgpu.BufferUsage.UNIFORM)
            keep.append(buf)
            entries.append({"binding": BINDINGS["constants"],
                            "resource": {"buffer": buf, "offset": 0, "size": buf.size}})
        elif params is not None:
            self._uniform_bytes(params, near, far)  # raises the baked-constants error
        textures = [("depth", d, "r32float")]
        if v.normals:
            n = _as_image("normals", normals, (3,), shape).astype(np.float32)
            rgba = np.zeros((*shape, 4), np.float32)
            rgba[..., :3] = np.moveaxis(n, 0, -1)
            textures.append(("normals", rgba, "rgba32float"))
        if v.mask:
            m = _as_image("mask", mask, (), shape)
            textures.append(("mask", np.where(m, 255, 0).astype(np.uint8), "r8unorm"))
        if v.composite:
            c = _as_image("colour", colour, (3, 4), shape).astype(np.float32)
            rgba = np.ones((*shape, 4), np.float32)
            rgba[..., : c.shape[0]] = np.moveaxis(c, 0, -1)
            textures.append(("colour", rgba, "rgba32float"))
        for key, data, fmt in textures:
            tex = self._texture(data, fmt)
            keep.append(tex)
            entries.append({"binding": BINDINGS[key], "resource": tex.create_view()})
        entries.append({"binding": BINDINGS["sampler"], "resource": self._sampler})
        h, w = shape
        usage = wgpu.TextureUsage.COPY_SRC | (
            wgpu.TextureUsage.STORAGE_BINDING if self.stage == "compute"
            else wgpu.TextureUsage.RENDER_ATTACHMENT)
        out = self._device.create_texture(size=(w, h, 1), format=self._out_format, usage=usage)
        if self.stage == "compute":
            entries.append({"binding": BINDINGS["output"], "resource": out.create_view()})
        group = self._device.create_bind_group(layout=self._layout, entries=entries)
        return group, out, keep, (h, w)

    # -- running --------------------------------------------------------------------------
    def _encode(self, group, out, hw):
        enc = self._device.create_command_encoder()
        h, w = hw
        if self.stage == "compute":
            cp = enc.begin_compute_pass()
            cp.set_pipeline(self._pipeline)
            cp.set_bind_group(0, group)
            cp.dispatch_workgroups(-(-w // WORKGROUP[0]), -(-h // WORKGROUP[1]), 1)
            cp.end()
        else:
            rp = enc.begin_render_pass(color_attachments=[{
                "view": out.create_view(), "load_op": "clear", "store_op": "store",
                "clear_value": (0.0, 0.0, 0.0, 0.0)}])
            rp.set_pipeline(self._pipeline)
            rp.set_bind_group(0, group)
            rp.draw(3)
            rp.end()
        return enc.finish()

    def _read(self, out, hw) -> np.ndarray:
        h, w = hw
        ch = 4 if self.variant.composite else 1
        row = -(-w * 4 * ch // 256) * 256
        data = self._device.queue.read_texture(
            {"texture": out}, {"bytes_per_row": row, "rows_per_image": h}, (w, h, 1))
        a = np.frombuffer(data, np.float32).reshape(h, row // 4)[:, : w * ch]
        a = a.reshape(h, w, ch)
        return a[..., 0].copy() if ch == 1 else np.moveaxis(a, -1, 0).copy()

    def __call__(self, depth, *, normals=None, mask=None, colour=None,
                 params: str | os.PathLike | Mapping[str, Any] | None = None,
                 near: float | None = None, far: float | None = None) -> np.ndarray:
        """The shader's output for one frame: AO (H, W) float32, or colour * AO (4, H, W).

        depth: (H, W) in the shader's encoding (linear camera Z, +inf for sky; any other with
        `near` and `far`). normals (3, H, W), mask (H, W) bools and colour
        (3 or 4, H, W) where the shader takes them; params (a params.json path or mapping) for
        the uniform form."""
        group, out, _keep, hw = self._bind_group(depth, normals, mask, colour, params, near, far)
        self._device.queue.submit([self._encode(group, out, hw)])
        return self._read(out, hw)

    def time_ms(self, depth, *, repeats: int = 5, **inputs) -> list[float]:
        """Milliseconds of `repeats` passes on the same inputs (after one warm-up), each
        submitted alone and waited for."""
        group, out, _keep, hw = self._bind_group(depth, **{
            "normals": None, "mask": None, "colour": None, "params": None, "near": None,
            "far": None, **inputs})
        # Waiting on a 4-byte read-back (queued after the pass) ends with the pass: wgpu-py's
        # on_submitted_work_done_sync fails in 0.32.
        wgpu = _wgpu()
        fence = self._device.create_buffer(size=4, usage=wgpu.BufferUsage.COPY_SRC)
        times = []
        for i in range(repeats + 1):
            cmd = self._encode(group, out, hw)
            t0 = time.perf_counter()
            self._device.queue.submit([cmd])
            self._device.queue.read_buffer(fence)
            if i:
                times.append((time.perf_counter() - t0) * 1e3)
        return times


def run_shader(shader: str | os.PathLike, depth, *, stage: str | None = None,
               **inputs) -> np.ndarray:
    """Run an emitted shader once: `Runner(shader, stage)(depth, **inputs)`."""
    return Runner(shader, stage)(depth, **inputs)
