"""Compare `benchmarks.bench` tables: each case's median time in B over A, and the spread of
repeated runs of one build, which is what a ratio has to beat on a shared machine.

    python -m benchmarks.compare --a base1.md base2.md --b new1.md new2.md [--out F.md]

Several files per side are repeated runs of one build: a case's time on a side is its best
(lowest) median over them, and the noise floor is the largest ratio between two runs of one
side. Cases are matched on (backend, impl, mode, pass, size, quality). Writes Markdown to
`--out` (atomically) or prints it.
"""

from __future__ import annotations

import argparse
import statistics
from pathlib import Path

from hdao_diff._atomic import atomic_path

KEY = ("backend", "impl", "mode", "pass", "size", "quality")
TIME = "median ms"


def read_table(path: str) -> dict[tuple[str, ...], float]:
    """The case table of one `benchmarks.bench` Markdown file: key -> median ms."""
    lines = Path(path).read_text().splitlines()
    rows: dict[tuple[str, ...], float] = {}
    header: list[str] | None = None
    for line in lines:
        if not line.startswith("|"):
            header = None  # a table ends at its first other line
            continue
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if header is None:
            if all(k in cells for k in (*KEY, TIME)):
                header = cells
            continue
        if set(line) <= set("|-: "):
            continue
        row = dict(zip(header, cells, strict=False))
        try:
            rows[tuple(row[k] for k in KEY)] = float(row[TIME])
        except (KeyError, ValueError):
            continue
    if not rows:
        raise SystemExit(f"{path}: no benchmarks.bench case table ({', '.join(KEY)}, {TIME})")
    return rows


def best(tables: list[dict]) -> dict[tuple[str, ...], float]:
    keys = set.intersection(*(set(t) for t in tables))
    return {k: min(t[k] for t in tables) for k in keys}


def spread(tables: list[dict]) -> float | None:
    """The largest ratio between two runs of one side, over its shared cases (None: one run)."""
    if len(tables) < 2:
        return None
    keys = set.intersection(*(set(t) for t in tables))
    return max(max(t[k] for t in tables) / min(t[k] for t in tables) for k in keys)


def report(a_paths: list[str], b_paths: list[str], tolerance: float) -> str:
    a_tabs, b_tabs = [read_table(p) for p in a_paths], [read_table(p) for p in b_paths]
    a, b = best(a_tabs), best(b_tabs)
    keys = sorted(set(a) & set(b))
    ratios = {k: b[k] / a[k] for k in keys}
    out = [f"- A: {', '.join(a_paths)}", f"- B: {', '.join(b_paths)}", ""]
    for side, tabs in (("A", a_tabs), ("B", b_tabs)):
        s = spread(tabs)
        if s is not None:
            out.append(f"- Run-to-run spread within {side} (largest max/min of a case): {s:.2f}x")
    out += ["", f"{len(keys)} cases; B/A median {statistics.median(ratios.values()):.3f}, "
            f"range {min(ratios.values()):.3f} - {max(ratios.values()):.3f}; outside "
            f"1 +- {tolerance:g}: {sum(abs(r - 1) > tolerance for r in ratios.values())}", ""]
    by_impl: dict[str, list[float]] = {}
    for k, r in ratios.items():
        by_impl.setdefault(f"{k[0]} {k[1]}", []).append(r)
    out += ["| backend impl | cases | B/A median | B/A min | B/A max |",
            "|---|---:|---:|---:|---:|"]
    for name, rs in sorted(by_impl.items()):
        out.append(f"| {name} | {len(rs)} | {statistics.median(rs):.3f} | {min(rs):.3f} | "
                   f"{max(rs):.3f} |")
    out += ["", "| " + " | ".join(KEY) + " | A ms | B ms | B/A |",
            "|" + "---|" * len(KEY) + "---:|---:|---:|"]
    for k in keys:
        mark = " (outside)" if abs(ratios[k] - 1) > tolerance else ""
        out.append("| " + " | ".join(k) + f" | {a[k]:g} | {b[k]:g} | {ratios[k]:.3f}{mark} |")
    return "\n".join(out) + "\n"


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--a", nargs="+", required=True, metavar="MD",
                    help="the baseline's benchmarks.bench outputs (repeated runs of one build)")
    ap.add_argument("--b", nargs="+", required=True, metavar="MD",
                    help="the candidate's outputs, likewise")
    ap.add_argument("--tolerance", type=float, default=0.10,
                    help="mark cases whose B/A is off 1 by more than this (default 0.10)")
    ap.add_argument("--out", help="write the Markdown here (default: print it)")
    args = ap.parse_args(argv)
    text = report(args.a, args.b, args.tolerance)
    if args.out:
        with atomic_path(args.out) as tmp:
            Path(tmp).write_text(text)
    else:
        print(text, end="")


if __name__ == "__main__":
    main()
