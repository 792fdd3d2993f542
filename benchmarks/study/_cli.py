"""``python -m benchmarks.study``: the options, their errors as one line, the exit codes."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from hdao_diff import QUALITIES

from ._config import resolve_config
from ._run import run_study


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m benchmarks.study",
        description="Accuracy against time: fit HDAO per scene and quality level against "
        "ray-traced AO, time the 1920x1080 forward, and measure the ground truth's noise and "
        "cost against spp. Writes accuracy_vs_time.{json,md,png} into --out. Every option "
        "defaults to the full study (or to --tiny's configuration with --tiny).",
    )
    p.add_argument("--tiny", action="store_true",
                   help="a seconds-scale configuration: crevices, qualities 1 2, 32x32, 32 spp, "
                   "one kernel scale, frame time at 64x36 (what the test suite runs)")
    p.add_argument("--scenes", nargs="+", metavar="NAME",
                   help="built-in scenes or Mitsuba XML files (default: every built-in scene)")
    p.add_argument("--resolution", metavar="N|WxH", help="fit resolution (default 128)")
    p.add_argument("--qualities", nargs="+", type=int, metavar="Q",
                   help="quality levels to fit and time (default "
                   f"{' '.join(map(str, QUALITIES))})")
    p.add_argument("--spp", type=int, help="ground-truth spp of the fits (default 1024)")
    p.add_argument("--views", type=int, help="views per scene fitted together (default 1)")
    p.add_argument("--scale-factors", nargs="+", type=float, metavar="F",
                   help="kernel-scale candidates as multiples of the projected-radius scale "
                   "(default: fit.solve.SCALE_FACTORS)")
    p.add_argument("--noise-scene", metavar="NAME",
                   help="scene of the ground-truth noise curve (default: the first scene)")
    p.add_argument("--noise-resolution", metavar="N|WxH",
                   help="resolution of the noise curve (default 64)")
    p.add_argument("--noise-spp", nargs="+", type=int, metavar="SPP",
                   help="spp list of the noise curve (default 64 256 1024 4096); the reference "
                   "is rendered at 4x the largest with another seed")
    p.add_argument("--time-resolution", metavar="WxH",
                   help="frame size of the forward timing (default 1920x1080)")
    p.add_argument("--repeats", type=int, help="timed rounds over every configuration (default 7)")
    p.add_argument("--temperature", type=float, help="soft-mode temperature timed (default 0.1)")
    p.add_argument("--seed", type=int, default=0, help="ground-truth random stream (default 0)")
    p.add_argument("--cache", default="out/cache",
                   help="ground-truth cache root (default out/cache; the study uses "
                   "study-* folders in it)")
    p.add_argument("--out", default="docs", help="output folder (default docs)")
    p.add_argument("--no-progress", action="store_true", help="no tqdm progress bars")
    p.add_argument("--ray", metavar="ADDRESS",
                   help="run the renders and the study points (scene x quality) as Ray tasks: "
                   "local, auto, HOST:PORT or ray://HOST:PORT (default: in this process)")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    from fit.cluster import ClusterError, parse_address

    try:
        cfg = resolve_config(vars(args))
        if args.ray is not None:
            parse_address(args.ray, "--ray")
    except ValueError as exc:  # SceneError is a ValueError
        print(f"benchmarks.study: error: {exc}", file=sys.stderr)
        return 2
    try:
        run_study(cfg, out=args.out, cache=args.cache,
                  progress=False if args.no_progress else None, ray=args.ray)
    except ClusterError as exc:
        print(f"benchmarks.study: error: {exc}", file=sys.stderr)
        return 1
    return 0
