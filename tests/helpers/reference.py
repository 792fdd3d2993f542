"""A slow, obviously-correct NumPy/Python reference of HDAO (the HDAO spec; its pattern tables
are quoted in tests/helpers/spec_tables.md).

Written independently of the operator: only the constant tables come from `hdao_diff._pattern`
(checked against the spec's text in tests/test_reference.py); rounding, lane/twin addressing,
clamping, the valley tests, the normals path, the soft mode and the normalisation are re-derived
here, one pixel at a time in plain Python floats (float64).

Conventions (spec, plus the project's decisions):
- offsets are (dx, dy): dx columns right, dy rows down; the texel of pixel (row, col) at offset
  (dx, dy) is z[clamp(row + dy), clamp(col + dx)] (clamp-to-edge for every read);
- r = floor(s * offset + 0.5) per axis with s = kernel_scale (default (W/1024, H/768));
  lane offsets o = r + lane, lanes x, y, z, w = (0,1), (1,1), (1,0), (0,0); the twin is at -o;
- sky (non-finite z) samples never pass; a sky centre, or a pixel with mask False, gets AO = 1;
- soft mode (temperature T > 0, relative to each radius): see `_soft_pass` and `_soft_gate`.
"""

from __future__ import annotations

import math

import numpy as np

from hdao_diff._pattern import LANES, NORMAL_PAIRS, RINGS, TOTAL_WEIGHTS, WEIGHTS

__all__ = [
    "lane_samples",
    "normal_pairs",
    "reference_hdao",
    "reference_linearize",
    "reference_resolve_msaa",
    "round_half_up",
    "sigmoid",
]


def round_half_up(scale: float, offset: int) -> int:
    """floor(scale * offset + 0.5), the shader's rounding of a scaled offset."""
    return math.floor(scale * offset + 0.5)


def lane_samples(quality: int, kernel_scale: tuple[float, float]) -> list[tuple[int, int, float]]:
    """Every (dx, dy, weight) lane texel of the pattern; its twin texel is (-dx, -dy)."""
    if quality not in range(1, len(RINGS) + 1):  # one ring per quality level
        raise ValueError(f"quality must be 1..{len(RINGS)}, got {quality}")
    sx, sy = float(kernel_scale[0]), float(kernel_scale[1])
    out: list[tuple[int, int, float]] = []
    for ring in range(quality):
        for (ox, oy), lane_weights in zip(RINGS[ring], WEIGHTS[ring], strict=True):
            rx, ry = round_half_up(sx, ox), round_half_up(sy, oy)
            for (lx, ly), w in zip(LANES, lane_weights, strict=True):
                out.append((rx + lx, ry + ly, float(w)))
    return out


def normal_pairs() -> list[tuple[tuple[int, int], tuple[int, int]]]:
    """The normal-rejection texel pairs: (offset, mirror) with mirror = -(offset + (1, 1))."""
    return [((ox, oy), (-(ox + 1), -(oy + 1))) for ox, oy in NORMAL_PAIRS]


def sigmoid(x: float) -> float:
    """Logistic function in Python floats, without overflow for large |x|."""
    if x >= 0.0:
        return 1.0 / (1.0 + math.exp(-x))
    e = math.exp(x)
    return e / (1.0 + e)


def _clamp(v: int, n: int) -> int:
    return 0 if v < 0 else (n - 1 if v > n - 1 else v)


def _normalise(normals: np.ndarray) -> list[list[tuple[float, float, float]]]:
    """Per-pixel n / |n| as Python floats; a zero vector stays zero."""
    _, h, w = normals.shape
    out = []
    for i in range(h):
        row = []
        for j in range(w):
            x, y, z = (float(normals[c, i, j]) for c in range(3))
            length = math.sqrt(x * x + y * y + z * z)
            row.append((x / length, y / length, z / length) if length > 0.0 else (0.0, 0.0, 0.0))
        out.append(row)
    return out


def _hard_pass(diff: float, accept: float, reject: float) -> float:
    return 1.0 if accept < diff < reject else 0.0


def _soft_pass(diff: float, accept: float, reject: float, temperature: float) -> float:
    """sigmoid((d - accept) / t_acc) * sigmoid((reject - d) / t_rej).

    t_acc = T * max(accept, 1e-3 * reject), t_rej = T * reject (T relative to each radius).
    """
    t_acc = temperature * max(accept, 1e-3 * reject)
    t_rej = temperature * reject
    return sigmoid((diff - accept) / t_acc) * sigmoid((reject - diff) / t_rej)


def _soft_gate(s: float, temperature: float) -> float:
    """The soft normal-rejection multiplier: sigmoid((s - 0.375) / (0.375 T)) * (0.5 + s / 4)."""
    return sigmoid((s - 0.375) / (0.375 * temperature)) * (0.5 + s / 4.0)


def reference_hdao(
    z: np.ndarray,
    reject_radius: float,
    accept_radius: float,
    intensity: float,
    quality: int = 4,
    kernel_scale: tuple[float, float] | None = None,
    normals: np.ndarray | None = None,
    normal_scale: float = 0.3,
    accept_angle: float = 0.98,
    mask: np.ndarray | None = None,
    temperature: float | None = None,
) -> np.ndarray:
    """HDAO of one (H, W) camera-Z buffer (+inf = sky), float64, one pixel at a time."""
    z = np.asarray(z, dtype=np.float64)
    if z.ndim != 2:
        raise ValueError(f"z must be (H, W), got {z.shape}")
    h, w = z.shape
    if kernel_scale is None:
        kernel_scale = (w / 1024.0, h / 768.0)
    samples = lane_samples(quality, kernel_scale)
    total = float(TOTAL_WEIGHTS[quality - 1])
    reject, accept = float(reject_radius), float(accept_radius)
    intensity = float(intensity)
    ns, aa = float(normal_scale), float(accept_angle)
    soft = temperature is not None
    temp = float(temperature) if soft else 0.0
    if soft and not temp > 0.0:
        raise ValueError(f"temperature must be > 0, got {temperature}")

    if soft:

        def valley(d1: float, d2: float) -> float:
            return _soft_pass(d1, accept, reject, temp) * _soft_pass(d2, accept, reject, temp)
    else:

        def valley(d1: float, d2: float) -> float:
            return _hard_pass(d1, accept, reject) * _hard_pass(d2, accept, reject)

    zz = z.tolist()
    fin = np.isfinite(z).tolist()
    nn = None
    if normals is not None:
        normals = np.asarray(normals, dtype=np.float64)
        if normals.shape != (3, h, w):
            raise ValueError(f"normals must be (3, H, W) = (3, {h}, {w}), got {normals.shape}")
        nn = _normalise(normals)
    mm = None
    if mask is not None:
        mask = np.asarray(mask)
        if mask.shape != (h, w) or mask.dtype != np.bool_:
            raise ValueError(f"mask must be a bool (H, W) array, got {mask.dtype} {mask.shape}")
        mm = mask.tolist()
    k = 3.0 if nn is not None else 2.0
    npairs = normal_pairs()
    t_n = temp * max(1.0 - aa, 1e-3)

    out = np.ones((h, w), dtype=np.float64)
    for i in range(h):
        for j in range(w):
            if mm is not None and not mm[i][j]:
                continue
            if not fin[i][j]:
                continue
            zc = zz[i][j]
            big_s = 0.0
            for dx, dy, wt in samples:
                ia, ja = _clamp(i + dy, h), _clamp(j + dx, w)
                ib, jb = _clamp(i - dy, h), _clamp(j - dx, w)
                if not (fin[ia][ja] and fin[ib][jb]):
                    continue  # a sky sample never passes, so the pair is never a valley
                za, zb = zz[ia][ja], zz[ib][jb]
                big_s += wt * valley(zc - za, zc - zb)
                if nn is not None:
                    zc_n = zc + nn[i][j][2] * ns
                    za_n = za + nn[ia][ja][2] * ns
                    zb_n = zb + nn[ib][jb][2] * ns
                    big_s += wt * valley(zc_n - za_n, zc_n - zb_n)
            if nn is not None:
                s = 0.0
                for (ax, ay), (bx, by) in npairs:
                    na = nn[_clamp(i + ay, h)][_clamp(j + ax, w)]
                    nb = nn[_clamp(i + by, h)][_clamp(j + bx, w)]
                    dot = na[0] * nb[0] + na[1] * nb[1] + na[2] * nb[2]
                    if soft:
                        s += (1.0 - sigmoid((dot - aa) / t_n)) * (1.0 - abs(dot) / 4.0)
                    elif not dot > aa:
                        s += 1.0 - abs(dot) / 4.0
                if soft:
                    big_s *= _soft_gate(s, temp)
                else:
                    f = 0.5 + s / 4.0
                    big_s = 0.0 if f <= 0.5 else big_s * f
            occlusion = big_s / (k * total) * intensity
            out[i, j] = 1.0 - min(max(occlusion, 0.0), 1.0)
    return out


def reference_linearize(depth: np.ndarray, near: float, far: float, kind: str) -> np.ndarray:
    """Depth buffer -> camera Z. hardware: Q near / (Q - d), Q = far / (far - near), d == 1 -> +inf;
    reversed: d' = 1 - d, then as hardware (d == 0 -> +inf); linear: identity."""
    d = np.asarray(depth, dtype=np.float64)
    near, far = float(near), float(far)
    if kind == "linear":
        return d.copy()
    if kind == "reversed":
        d = 1.0 - d
    elif kind != "hardware":
        raise ValueError(f"unknown depth kind {kind!r}")
    q = far / (far - near)
    z = q * near / (q - d)
    return np.where(d == 1.0, np.inf, z)


def reference_resolve_msaa(samples: np.ndarray, mode: str) -> np.ndarray:
    """(S, H, W) camera-Z samples -> (H, W): min (nearest), max (farthest) or sample0."""
    s = np.asarray(samples, dtype=np.float64)
    if mode == "min":
        return s.min(axis=0)
    if mode == "max":
        return s.max(axis=0)
    if mode == "sample0":
        return s[0].copy()
    raise ValueError(f"unknown resolve mode {mode!r}")
