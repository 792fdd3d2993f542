"""`HDAO`: the drop-in nn.Module post-process (configuration + parameters around `hdao`)."""

from __future__ import annotations

import os
from collections.abc import Iterable, Mapping
from typing import Any

import torch
from torch import nn

from .. import _module, _params_file
from .._checks import check_float, image_size, same_size
from .._errors import ShapeError
from .._params import DEFAULTS, PARAM_NAMES
from .._pattern import MSAA_POSITIONS
from . import _ops
from ._depth import linearize_depth, resolve_msaa
from ._hdao import hdao


def _value(name: str) -> property:
    return property(lambda self: self.values()[name], doc=f"Current {name} (0-d tensor).")


class HDAO(nn.Module):
    """HDAO ambient occlusion as a post-process after a G-buffer pass.

    Parameters named in `learnable` are `nn.Parameter`s stored unconstrained (`u_<name>`, see
    `hdao_diff._module` for the maps), so no optimiser step can make them invalid; the others are
    buffers `fixed_<name>`. Read current values as attributes (`module.intensity`) or `values()`.

    Options: quality 1..4; kernel_scale None (the shader's W/1024, H/768) or (sx, sy) used at every
    size, or, after `from_params`, the fitted scale rescaled from `kernel_scale_resolution` to the
    input size; depth_kind "linear" | "hardware" | "reversed" (the last two need near, far;
    linear ignores them);
    msaa_resolve "min" | "max" | "sample0"; temperature None (exact shader) or a float > 0 (soft,
    differentiable in the radii); blur None, True, an odd kernel size, or a dict of
    `hdao_diff._module.Blur` fields (kornia's joint bilateral filter guided by camera Z).

    forward(depth, normals=None, mask=None, color=None): depth (B, 1, H, W) or MSAA samples
    (B, S, H, W), S in 2, 4, 8 (linearised, then resolved); normals (B, 3, H, W); mask (B, 1, H, W)
    bool; color (B, C, H, W). Returns AO (B, 1, H, W), or color * AO in color's dtype.

    `torch.compile(module, fullgraph=True)` traces forward (blur and MSAA included) without graph
    breaks: the value checks (NaN, ranges) are skipped while compiling; each input size compiles
    once, since the gather offsets are Python ints derived from it.
    """

    reject_radius = _value("reject_radius")
    accept_radius = _value("accept_radius")
    intensity = _value("intensity")
    normal_scale = _value("normal_scale")
    accept_angle = _value("accept_angle")

    def __init__(
        self,
        reject_radius: float = DEFAULTS["reject_radius"],
        accept_radius: float = DEFAULTS["accept_radius"],
        intensity: float = DEFAULTS["intensity"],
        normal_scale: float = DEFAULTS["normal_scale"],
        accept_angle: float = DEFAULTS["accept_angle"],
        *,
        quality: int = 4,
        kernel_scale: tuple[float, float] | None = None,
        depth_kind: str = "linear",
        near: float | None = None,
        far: float | None = None,
        msaa_resolve: str = "min",
        temperature: float | None = None,
        learnable: str | Iterable[str] | None = _module.DEFAULT_LEARNABLE,
        blur: bool | int | Mapping[str, Any] | None = None,
    ) -> None:
        super().__init__()
        self.learnable = _module.check_learnable(learnable)
        given = dict(zip(PARAM_NAMES, (reject_radius, accept_radius, intensity, normal_scale,
                                       accept_angle), strict=True))
        values = _module.check_values(given, self.learnable)
        cfg = _module.check_config(quality, kernel_scale, depth_kind, near, far, msaa_resolve,
                                   temperature)
        self.quality = cfg.quality
        self.kernel_scale = cfg.kernel_scale
        #: None: kernel_scale applies at every size; (W, H): it was chosen at that size.
        self.kernel_scale_resolution: tuple[int, int] | None = None
        self.depth_kind, self.near, self.far = cfg.depth_kind, cfg.near, cfg.far
        self.msaa_resolve = cfg.msaa_resolve
        self.temperature = cfg.temperature
        self.blur = _module.check_blur(blur)
        if self.blur is not None:
            import kornia.filters  # noqa: F401  (fail at construction, not at the first forward)
        dtype = torch.get_default_dtype()
        u = _module.encode(values, self.learnable)
        for n in PARAM_NAMES:
            if n in self.learnable:
                self.register_parameter(f"u_{n}", nn.Parameter(torch.tensor(u[n], dtype=dtype)))
            else:
                self.register_buffer(f"fixed_{n}", torch.tensor(values[n], dtype=dtype))

    def values(self) -> dict[str, torch.Tensor]:
        """The five current parameter values, differentiable w.r.t. the learnable ones."""
        raw = {n: getattr(self, f"u_{n}") for n in self.learnable}
        fixed = {n: getattr(self, f"fixed_{n}") for n in PARAM_NAMES if n not in self.learnable}
        return _module.decode(raw, fixed, torch)

    def forward(
        self,
        depth: torch.Tensor,
        normals: torch.Tensor | None = None,
        mask: torch.Tensor | None = None,
        color: torch.Tensor | None = None,
    ) -> torch.Tensor:
        if not isinstance(depth, torch.Tensor):
            raise ShapeError(f"depth: expected a torch.Tensor, got {type(depth).__name__}")
        image_size("depth", tuple(depth.shape), ("B", "S"), 0)
        if depth.shape[1] not in MSAA_POSITIONS:
            raise ShapeError(
                f"depth: expected 1 sample or MSAA samples S in 2, 4, 8 at dim 1 (B, S, H, W), "
                f"got {tuple(depth.shape)}"
            )
        if color is not None:
            if not isinstance(color, torch.Tensor):
                raise ShapeError(f"color: expected a torch.Tensor, got {type(color).__name__}")
            image_size("color", tuple(color.shape), ("B", "C"), 0)
            same_size("color", (color.shape[0], *color.shape[2:]), "depth",
                      (depth.shape[0], *depth.shape[2:]))
            check_float("color", _ops.kind(color), color.dtype)
        # Linearise before resolving, so "min" is the nearest sample in every encoding.
        z = linearize_depth(depth, self.near, self.far, self.depth_kind)
        if z.shape[1] > 1:
            z = resolve_msaa(z, self.msaa_resolve)
        h, w = z.shape[-2:]
        v = self.values()
        ao = hdao(
            z,
            v["reject_radius"],
            v["accept_radius"],
            v["intensity"],
            quality=self.quality,
            kernel_scale=_module.kernel_scale_at(self.kernel_scale, self.kernel_scale_resolution,
                                                 w, h),
            normals=normals,
            normal_scale=v["normal_scale"],
            accept_angle=v["accept_angle"],
            mask=mask,
            temperature=self.temperature,
        )
        if self.blur is not None:
            ao = self._blur(ao, z, v["reject_radius"], mask)
        if color is None:
            return ao
        return color * ao.to(color.dtype)

    def _blur(self, ao, z, reject, mask):
        from kornia.filters import joint_bilateral_blur  # kornia is needed only with a blur

        cfg = self.blur
        fin = torch.isfinite(z)
        if cfg.sigma_color is None:
            sigma = reject.detach().reshape(1).to(ao.dtype)
        else:
            sigma = torch.full((1,), cfg.sigma_color, dtype=ao.dtype, device=ao.device)
        # kornia differences the guide, and inf - inf is NaN: sky becomes a finite Z so far
        # beyond every surface that its range weight underflows to exactly 0.
        far = torch.where(fin, z, 0.0).amax(dim=(-2, -1), keepdim=True).detach() + 64 * sigma
        guide = torch.where(fin, z, far)
        out = joint_bilateral_blur(ao, guide, cfg.kernel_size, sigma, (cfg.space, cfg.space),
                                   border_type=cfg.border_type)
        keep = fin if mask is None else fin & mask.to(fin.device)
        return torch.where(keep, out, 1.0)  # sky and masked-out pixels still get no AO

    @classmethod
    def from_params(cls, source: str | os.PathLike | Mapping[str, Any], **config: Any) -> HDAO:
        """A module from `hdao-fit`'s params.json (a path or a dict); `config` takes the keyword
        options except quality and kernel_scale (they come from the file). The fitted kernel
        scale is rescaled per axis whenever the input size differs from the file's resolution."""
        kwargs, resolution = _module.from_params(source, config)
        module = cls(**kwargs)
        module.kernel_scale_resolution = resolution
        return module

    def to_params(self, resolution: tuple[int, int] | None = None) -> dict[str, Any]:
        """The params.json dict of the current values (all five parameters, quality, kernel
        scale and the resolution it applies at; `resolution` restates the scale at that size)."""
        values = {n: _module.as_written(float(t.detach()), str(t.dtype).removeprefix("torch."))
                  for n, t in self.values().items()}
        return _module.to_params(values, self.quality, self.kernel_scale,
                                 self.kernel_scale_resolution, resolution)

    def save_params(self, path: str | os.PathLike, resolution: tuple[int, int] | None = None
                    ) -> None:
        """Write `to_params(resolution)` to `path` atomically."""
        _params_file.save_params(path, self.to_params(resolution))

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
