"""`HDAO`: the drop-in nn.Module post-process (configuration + parameters around `hdao`)."""

from __future__ import annotations

import torch
from torch import nn

from .. import _module_config
from .._errors import ParameterError
from .._params import PARAM_NAMES
from .._reparam import from_unconstrained
from . import _inputs, _ops
from ._blur import blur_ao, check_blur
from ._depth import linearize_depth, resolve_msaa
from ._hdao import hdao


class HDAO(_module_config.ModuleBase, nn.Module):
    """HDAO ambient occlusion as a post-process after a G-buffer pass.

    Parameters named in `learnable` are `nn.Parameter`s stored unconstrained (`u_<name>`, see
    `hdao_diff.to_unconstrained` for the maps), so no optimiser step can make them invalid; the
    others are buffers `fixed_<name>`. Read current values as attributes (`module.intensity`) or
    `values()`.

    Options: quality, one of `hdao_diff.QUALITIES`; kernel_scale None (the shader's W/1024,
    H/768) or (sx, sy) used at every size, or, after `from_params`, the fitted scale rescaled from
    `kernel_scale_resolution` to the input size; depth_kind, one of `hdao_diff.DEPTH_KINDS`
    ("linear" ignores near, far; the others need them);
    msaa_resolve "min" | "max" | "sample0"; temperature None (exact shader) or a float > 0 (soft,
    differentiable in the radii); blur None, True, an odd kernel size, a dict of `Blur` fields or
    a `hdao_diff.torch.Blur` (kornia's joint bilateral filter guided by camera Z).

    forward(depth, normals=None, mask=None, color=None, pixels=None): depth (B, 1, H, W) or MSAA
    samples (B, S, H, W), S in 2, 4, 8 (linearised, then resolved); normals (B, 3, H, W); mask
    (B, 1, H, W) bool; color (B, C, H, W). Returns AO (B, 1, H, W), or color * AO in color's
    dtype. `pixels` ((N,) int64 flat indices row * W + col, sorted, unique; see `hdao`): AO
    (B, N) at those pixels only, or color * AO there (B, C, N); not with a blur, which filters
    the whole image.

    `torch.compile(module, fullgraph=True)` traces forward (blur and MSAA included) without graph
    breaks: the value checks (NaN, ranges) are skipped while compiling; each input size compiles
    once, since the gather offsets are Python ints derived from it.
    """

    _backend = _module_config.Backend(_inputs, linearize_depth, resolve_msaa, hdao, ("B",), True)

    def _store(self, st: _module_config.Setup, blur) -> None:
        nn.Module.__init__(self)
        for k, v in st.options.items():
            setattr(self, k, v)
        self.blur = check_blur(blur)
        if self.blur is not None:
            import kornia.filters  # noqa: F401  (fail at construction, not at the first forward)
        dtype = torch.get_default_dtype()
        for n in PARAM_NAMES:
            if n in st.u:
                self.register_parameter(f"u_{n}", nn.Parameter(torch.tensor(st.u[n], dtype=dtype)))
            else:
                self.register_buffer(f"fixed_{n}", torch.tensor(st.fixed[n], dtype=dtype))

    __init__ = _module_config.constructor(_store)

    def values(self) -> dict[str, torch.Tensor]:
        """The five current parameter values, differentiable w.r.t. the learnable ones."""
        raw = {n: getattr(self, f"u_{n}") for n in self.learnable}
        fixed = {n: getattr(self, f"fixed_{n}") for n in PARAM_NAMES if n not in self.learnable}
        return from_unconstrained(raw, torch, fixed)

    def forward(
        self,
        depth: torch.Tensor,
        normals: torch.Tensor | None = None,
        mask: torch.Tensor | None = None,
        color: torch.Tensor | None = None,
        pixels: torch.Tensor | None = None,
    ) -> torch.Tensor:
        if pixels is not None and self.blur is not None:
            raise ParameterError("pixels: the blur filters the whole AO image, so it has no "
                                 "value at a subset of pixels; use blur=None with pixels")
        z, v, ao = self._ao(depth, normals, mask, color, pixels)
        if self.blur is not None:
            ao = blur_ao(self.blur, ao, z, v["reject_radius"], mask)
        if color is None:
            return ao
        if pixels is not None:
            return _ops.at_pixels(color, pixels) * ao[:, None].to(color.dtype)
        return color * ao.to(color.dtype)

    def extra_repr(self) -> str:
        vals = ", ".join(f"{n}={float(t.detach()):.6g}" for n, t in self.values().items())
        opts = [f"quality={self.quality}", f"kernel_scale={self.kernel_scale}"]
        if self.kernel_scale_resolution is not None:
            opts.append(f"kernel_scale_resolution={self.kernel_scale_resolution}")
        opts.append(f"depth_kind={self.depth_kind!r}")
        if self.depth_kind != "linear":
            opts.append(f"near={self.near}, far={self.far}")
        opts += [
            f"msaa_resolve={self.msaa_resolve!r}",
            f"temperature={self.temperature}",
            f"learnable={self.learnable}",
            f"blur={self.blur}",
        ]
        return f"{vals}, {', '.join(opts)}"
