"""The study's configuration: the full and tiny presets, the options over them, the names it
writes and where its ground truth is cached."""

from __future__ import annotations

import math
import os
from collections.abc import Mapping, Sequence
from typing import Any

from hdao_diff import QUALITIES

SCHEMA = 1


#: The full study (``make study``): fits at 128x128 with 1024-spp ground truth, noise curve at
#: 64x64 from 64 to 4096 spp: sized for a cold run on a few CPU cores (README: the study).
FULL: dict[str, Any] = {
    "scenes": None,  # None: every built-in scene
    "resolution": "128",
    "qualities": list(QUALITIES),
    "spp": 1024,
    "views": 1,
    "scale_factors": None,  # None: fit.solve.SCALE_FACTORS
    "noise_scene": None,  # None: the first scene
    "noise_resolution": "64",
    "noise_spp": [64, 256, 1024, 4096],
    "time_resolution": "1920x1080",
    "repeats": 7,
    "temperature": 0.1,
}


#: ``--tiny``: the end-to-end test's configuration (seconds of rendering, two small fits).
TINY: dict[str, Any] = {
    "scenes": ["crevices"],
    "resolution": "32",
    "qualities": [1, 2],
    "spp": 32,
    "views": 1,
    "scale_factors": [1.0],
    "noise_scene": None,
    "noise_resolution": "16",
    "noise_spp": [16, 64],
    "time_resolution": "64x36",
    "repeats": 2,
    "temperature": 0.1,
}


OUT_NAMES = ("accuracy_vs_time.json", "accuracy_vs_time.md", "accuracy_vs_time.png")


def resolve_config(args: Mapping[str, Any]) -> dict[str, Any]:
    """Explicit options over the preset (``TINY`` with ``tiny``, else ``FULL``), validated."""
    from fit.groundtruth import parse_resolution
    from fit.scenes import BUILTIN, get_scene
    from fit.solve import SCALE_FACTORS

    preset = TINY if args.get("tiny") else FULL
    cfg = {k: (args[k] if args.get(k) is not None else v) for k, v in preset.items()}
    cfg["scenes"] = list(cfg["scenes"] or BUILTIN)
    for s in cfg["scenes"]:
        get_scene(s)  # raises SceneError naming the known scenes
    cfg["noise_scene"] = cfg["noise_scene"] or cfg["scenes"][0]
    get_scene(cfg["noise_scene"])
    for key in ("resolution", "noise_resolution", "time_resolution"):
        cfg[key] = list(parse_resolution(cfg[key]))
    cfg["qualities"] = sorted({int(q) for q in cfg["qualities"]})
    bad = [q for q in cfg["qualities"] if q not in QUALITIES]
    if bad or not cfg["qualities"]:
        raise ValueError(f"qualities: expected some of {list(QUALITIES)}, got {cfg['qualities']}")
    cfg["scale_factors"] = [float(f) for f in (cfg["scale_factors"] or SCALE_FACTORS)]
    cfg["noise_spp"] = sorted({int(s) for s in cfg["noise_spp"]})
    for key, values in (("spp", [cfg["spp"]]), ("noise_spp", cfg["noise_spp"]),
                        ("repeats", [cfg["repeats"]]), ("views", [cfg["views"]])):
        if not values or any(int(v) < 1 for v in values):
            raise ValueError(f"{key}: expected integers >= 1, got {values}")
    if any(s < 2 for s in cfg["noise_spp"]):
        raise ValueError("noise_spp: expected spp >= 2 (the variance needs two samples)")
    if not (cfg["temperature"] > 0 and math.isfinite(cfg["temperature"])):
        raise ValueError(f"temperature: expected a finite value > 0, got {cfg['temperature']}")
    cfg["noise_reference_spp"] = 4 * cfg["noise_spp"][-1]
    cfg["seed"] = int(args.get("seed") or 0)
    cfg["solver"] = "lm"
    cfg["tiny"] = bool(args.get("tiny"))
    return cfg


def cache_dir(root: str, resolution: Sequence[int], spp: int, seed: int, kind: str = "") -> str:
    """One cache folder per render configuration (a folder holds one render per scene view)."""
    w, h = resolution
    return os.path.join(root, f"study{kind}-{w}x{h}-{spp}spp-seed{seed}")
