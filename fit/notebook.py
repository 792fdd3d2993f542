"""The notebooks' shared set-up: the repository root, an output folder whose figures are saved and
displayed, and optionally one rendered scene view with its fit target and kernel scale.

Every notebook in ``notebooks/`` starts with one call::

    nb = notebook_setup("out/notebooks/01_quickstart", scene="crevices", view=0,
                        resolution=(96, 96), spp=64, quality=4, cache="out/cache/notebooks")
    z = nb.scene_view.gbuffer.z          # (H, W) camera Z, +inf on sky
    nb.show(fig, "ao.png")               # saved under the output folder, then displayed
    print(f"notebook ran in {nb.elapsed():.1f} s")

Relative paths (the output folder, the render cache) are taken from the repository root (the
nearest folder above the working directory with a ``pyproject.toml``), so a notebook runs the
same from ``notebooks/`` as from the root. Without ``scene`` nothing is rendered.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

__all__ = ["Notebook", "SceneView", "find_root", "notebook_setup", "render_view"]


def find_root(start: Path | None = None) -> Path:
    """The nearest folder at or above ``start`` (default: the working directory) holding a
    ``pyproject.toml``; ``start`` itself when there is none."""
    start = Path.cwd() if start is None else Path(start)
    return next((p for p in (start, *start.parents) if (p / "pyproject.toml").is_file()), start)


@dataclass(frozen=True)
class SceneView:
    """One rendered view: its G-buffer (camera Z, ray-traced AO, ...), the fit target made from
    it, the AO radius in pixels at the view's median depth, and the kernel scale whose outermost
    ring spans that radius (what ``hdao-fit`` starts from)."""

    scene: Any
    view: int
    gbuffer: Any
    target: Any
    radius_px: float
    kernel_scale: tuple[float, float]


def render_view(scene: str, view: int, resolution: Any, spp: int, quality: int,
                cache: str | Path, seed: int = 0) -> SceneView:
    """Render (or load from ``cache``) one view of a built-in scene or scene file."""
    from . import groundtruth
    from .app import projected_radius_px, scene_effects
    from .objective import target_from_gbuffer
    from .scenes import get_scene
    from .solve import kernel_scale_candidates

    sc = get_scene(scene)
    key = groundtruth.RenderKey(sc, view, resolution, spp, None, seed)
    gb = groundtruth.render_cached(key, cache, progress=False)
    target = target_from_gbuffer(gb, scene_effects(sc), sc.stem(view))
    radius_px = projected_radius_px(sc.views[view].fov, target, float(gb.meta["radius"]))
    width = gb.z.shape[1]
    ks = kernel_scale_candidates(radius_px, quality, width, factors=(1.0,))[0]
    return SceneView(sc, view, gb, target, radius_px, ks)


@dataclass
class Notebook:
    """What `notebook_setup` returns: paths, the clock, `show`, and the rendered view (or None)."""

    root: Path
    out_dir: Path
    scene_view: SceneView | None = None
    started: float = field(default_factory=time.perf_counter)

    def path(self, relative: str | Path) -> Path:
        """A path relative to the repository root."""
        return self.root / relative

    def show(self, fig: Any, name: str, dpi: int = 80) -> Path:
        """Save a matplotlib figure as ``out_dir / name``, close it and display the PNG (the same
        whatever matplotlib's backend is; the fit's report switches it to Agg)."""
        import matplotlib.pyplot as plt
        from IPython.display import Image, display

        path = self.out_dir / name
        fig.savefig(path, dpi=dpi)
        plt.close(fig)
        display(Image(filename=str(path)))
        return path

    def elapsed(self) -> float:
        """Seconds since the set-up call."""
        return time.perf_counter() - self.started


def notebook_setup(out: str | Path, *, scene: str | None = None, view: int = 0,
                   resolution: Any = (64, 64), spp: int = 64, quality: int = 4,
                   cache: str | Path = "out/cache/notebooks", seed: int = 0) -> Notebook:
    """Find the repository root, create the output folder and, with ``scene``, render (or load
    from the cache) that view: see `render_view`. The clock of `Notebook.elapsed` starts here."""
    started = time.perf_counter()
    root = find_root()
    out_dir = root / out
    out_dir.mkdir(parents=True, exist_ok=True)
    sv = None
    if scene is not None:
        sv = render_view(scene, view, resolution, spp, quality, root / cache, seed)
    return Notebook(root=root, out_dir=out_dir, scene_view=sv, started=started)
