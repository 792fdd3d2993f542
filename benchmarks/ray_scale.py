"""Ground truth on Ray: N renders on one node of 1 CPU against two nodes of 1 CPU each, and what
a 200-view 1920x1080 1024-spp library costs on 1, 8 and 64 nodes.

``python -m benchmarks.ray_scale`` measures, on real Ray clusters bound to 127.0.0.1
(``ray.cluster_utils.Cluster``, every node one CPU):

- the wall time of the N renders through ``fit.cluster.render_views`` on one node and on two
  (fresh cache folders: every render is a task); speed-up = one-node wall / two-node wall;
- the per-view cost: the median of the render seconds the tasks record on the one-node cluster
  (``render_seconds``: the render on one Dr.Jit thread, scene set-up included);
- per-task overhead = one-node wall / N - mean recorded render seconds (scheduling, the
  worker's start-up and Mitsuba import, shipping the EXR bytes, the driver's atomic write).

For reference it also renders each view once in this process on one Dr.Jit thread (after a
warm-up render). On a machine shared with other work every figure moves with the load.

The library estimate scales the measured per-view cost by pixels x spp (the AO rays dominate a
render, and their number is pixels x spp; the primary pass is a small part at high spp) and adds
the per-task overhead: hours = ceil(views / nodes) x (scaled cost + overhead) / 3600, for nodes
of one CPU (a node with c CPUs runs c tasks at a time: divide by c).
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import os
import statistics
import sys
import tempfile
import time
import warnings
from collections.abc import Sequence

LIBRARY = {"views": 200, "resolution": (1920, 1080), "spp": 1024}
NODES = (1, 8, 64)


def requests(n: int, resolution: int, spp: int):
    from fit.cluster import RenderKey
    from fit.scenes import get_scene

    scene = get_scene("crevices")
    # distinct renders: the scene's views in turn, a new seed each time round
    return [RenderKey(scene, k % len(scene.views), (resolution, resolution), spp, None,
                      k // len(scene.views)) for k in range(n)]


def per_view_seconds(reqs) -> list[float]:
    """Each render once in this process, Dr.Jit on one thread, after a warm-up render."""
    from fit import _mitsuba
    from fit.groundtruth import render

    _mitsuba.mitsuba()
    import drjit as dr

    dr.set_thread_count(1)
    render(dataclasses.replace(reqs[0], spp=2, seed=0), progress=False)
    out = []
    for r in reqs:
        t0 = time.perf_counter()
        render(r, progress=False)
        out.append(time.perf_counter() - t0)
    return out


def cluster_wall(reqs, nodes: int) -> tuple[float, list[float]]:
    """Wall seconds of every render as a task on ``nodes`` nodes of one CPU (fresh cache), and
    the render seconds each task recorded."""
    from ray.cluster_utils import Cluster

    from fit.cluster import connect, render_views

    node = dict(num_cpus=1, node_ip_address="127.0.0.1", object_store_memory=80 * 2**20)
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=r"os\.fork\(\) was called")
        c = Cluster(initialize_head=True, connect=False,
                    head_node_args={**node, "include_dashboard": False})
        for _ in range(nodes - 1):
            c.add_node(**node)
        c.wait_for_nodes()
    try:
        with connect(c.address) as engine, tempfile.TemporaryDirectory() as cache:
            t0 = time.perf_counter()
            gbs = render_views(reqs, cache, engine=engine, progress=False)
            return time.perf_counter() - t0, [float(g.meta["render_seconds"]) for g in gbs]
    finally:
        c.shutdown()


def estimate(view_s: float, overhead_s: float, measured_pixels: int, measured_spp: int):
    w, h = LIBRARY["resolution"]
    scale = (w * h * LIBRARY["spp"]) / (measured_pixels * measured_spp)
    per_view = view_s * scale
    rows = [(n, math.ceil(LIBRARY["views"] / n) * (per_view + overhead_s) / 3600.0)
            for n in NODES]
    return scale, per_view, rows


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks.ray_scale", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--renders", type=int, default=8, help="N renders per cluster (default 8)")
    p.add_argument("--resolution", type=int, default=96, help="square size (default 96)")
    p.add_argument("--spp", type=int, default=256, help="AO rays per pixel (default 256)")
    args = p.parse_args(argv)
    os.environ.setdefault("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")  # keep 127.0.0.1 addresses
    reqs = requests(args.renders, args.resolution, args.spp)
    views = per_view_seconds(reqs)
    one, task_s = cluster_wall(reqs, 1)
    two, _ = cluster_wall(reqs, 2)
    view_s = statistics.median(task_s)
    overhead = max(0.0, one / len(reqs) - statistics.mean(task_s))
    n, res, spp = len(reqs), args.resolution, args.spp
    print(f"{n} renders of crevices at {res}x{res}, {spp} spp; cpus on this machine: "
          f"{os.cpu_count()}")
    print("| run | wall s | s per render |")
    print("|---|---|---|")
    print(f"| in process, 1 Dr.Jit thread | {sum(views):.2f} | {sum(views) / n:.3f} |")
    print(f"| Ray, 1 node x 1 CPU | {one:.2f} | {one / n:.3f} |")
    print(f"| Ray, 2 nodes x 1 CPU | {two:.2f} | {two / n:.3f} |")
    print(f"render seconds recorded by the one-node tasks: median {view_s:.3f}, mean "
          f"{statistics.mean(task_s):.3f}")
    print(f"speed-up 2 nodes vs 1: {one / two:.2f}x; per-task overhead {overhead:.3f} s")
    scale, per_view, rows = estimate(view_s, overhead, res * res, spp)
    w, h = LIBRARY["resolution"]
    print(f"\n{LIBRARY['views']}-view library at {w}x{h}, {LIBRARY['spp']} spp: per view "
          f"{view_s:.3f} s x {scale:.0f} (pixels x spp) = {per_view:.0f} s, plus {overhead:.2f} s "
          "overhead per task; nodes of 1 CPU")
    print("| nodes | hours |")
    print("|---|---|")
    for nodes, hours in rows:
        print(f"| {nodes} | {hours:.2f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
