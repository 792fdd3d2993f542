"""The hard-mode finish of a fit: a 1-D search per parameter around the solver's point, and the
probes that find where the data stops pinning a radius (its undetermined side and bound).

Hard HDAO is piecewise constant in the radii, which the soft objective only approximates; the
exact shader scored on a few log-spaced points per radius settles what the soft basin leaves.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np

#: Log10 half-spans of the polish rounds per parameter it moves: the radii, widest for accept
#: (the hard error can keep falling far below the soft basin's accept), and the normal path's
#: two (accept angle as 1 - angle). The intensity is not searched: the profiled score gives
#: every scored point its best intensity.
SPANS = {
    "reject_radius": (0.8, 0.1, 0.025, 0.006),
    "accept_radius": (2.0, 0.25, 0.06),
    "normal_scale": (1.0, 0.12, 0.03),
    "accept_angle": (2.0, 0.25, 0.06),
}
#: Points per parameter per round (odd: the centre is the current value, not scored again):
#: the first round explores, the later ones refine.
POINTS = (13, 5, 5, 5)
#: Relative error change below which a parameter counts as not pinned by the data.
FLAT = 1e-3
#: How a radius can run off with the error unchanged: reject upwards (no depth step is that
#: large), accept downwards (no depth difference is that small). Log10 offsets probed.
SIDES = {"reject_radius": "above", "accept_radius": "below"}
FAR = 3.0
BOUND_PROBES = 8

Scorer = Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]


@dataclass
class Undetermined:
    """A parameter the data does not pin: every value on `side` ("above" or "below") of
    `bound` gives the same error to within `FLAT`; `bound` itself was scored."""

    side: str
    bound: float


def _valid(p: Mapping[str, float]) -> bool:
    ok = 0 < p["accept_radius"] < p["reject_radius"] and p["intensity"] > 0
    return ok and ("accept_angle" not in p or -1 < p["accept_angle"] < 1)


def _moved(value: float, name: str, log_offset: float) -> float:
    if name == "accept_angle":  # moved as 1 - angle, which must stay in (0, 2)
        return 1.0 - (1.0 - value) * 10.0**log_offset
    return value * 10.0**log_offset


def polish(
    score: Scorer,
    names: Sequence[str],
    params: Mapping[str, float],
    error: float,
    anchors: Mapping[str, Sequence[float]] | None = None,
    spans: Mapping[str, Sequence[float]] = SPANS,
    points: Sequence[int] = POINTS,
) -> tuple[dict[str, float], float, int]:
    """Rounds of 1-D hard-mode scans, one per parameter of `spans` from the same point and
    scored in one batch; the round then moves to the best single move or to all improving moves
    together, whichever scores better. `anchors`: absolute values per parameter that the first
    round also scores. Returns (params, error, evaluations)."""
    names = list(names)
    best, best_err = dict(params), float(error)
    evals = 0
    coords = [c for c in spans if c in names]
    for rnd in range(max(len(spans[c]) for c in coords)):
        offsets = np.linspace(-1.0, 1.0, points[min(rnd, len(points) - 1)])
        offsets = offsets[np.abs(offsets) > 1e-12]
        rows, tags = [], []
        for c in (c for c in coords if rnd < len(spans[c])):
            values = [_moved(best[c], c, o) for o in offsets * spans[c][rnd]]
            values += list((anchors or {}).get(c, ())) if rnd == 0 else []
            for v in values:
                p = {**best, c: float(v)}
                if _valid(p):
                    rows.append([p[n] for n in names])
                    tags.append(c)
        if not rows:
            continue
        errs, scored = score(np.asarray(rows))
        evals += len(rows)
        moves: dict[str, tuple[dict[str, float], float]] = {}
        for row, c, e in zip(scored, tags, errs, strict=True):
            if np.isfinite(e) and e < best_err and (c not in moves or e < moves[c][1]):
                moves[c] = (dict(zip(names, map(float, row), strict=True)), float(e))
        if not moves:
            continue
        c1 = min(moves, key=lambda c: moves[c][1])
        step = moves[c1]
        if len(moves) > 1:
            both = {**best, **{c: p[c] for c, (p, _) in moves.items()}}
            both["intensity"] = step[0]["intensity"]
            if _valid(both):
                e, scored = score(np.asarray([[both[n] for n in names]]))
                evals += 1
                if np.isfinite(e[0]) and e[0] < step[1]:
                    step = (dict(zip(names, map(float, scored[0]), strict=True)), float(e[0]))
        best, best_err = step
    return best, best_err, evals


def undetermined(
    score: Scorer,
    names: Sequence[str],
    params: Mapping[str, float],
    error: float,
) -> tuple[dict[str, Undetermined], int]:
    """Probe each radius `FAR` decades out on its `SIDES` side; where the error stays within
    `FLAT`, scan `BOUND_PROBES` points in between for the nearest from which it stays flat.
    Returns ({name: Undetermined}, evaluations)."""
    names = list(names)
    out: dict[str, Undetermined] = {}
    evals = 0
    tol = error * (1.0 + FLAT) + 1e-12

    def row_at(name, log_offset):
        sign = 1.0 if SIDES[name] == "above" else -1.0
        p = {**params, name: params[name] * 10.0 ** (sign * log_offset)}
        if name == "accept_radius":
            p["accept_radius"] = min(p["accept_radius"], 0.999 * p["reject_radius"])
        if name == "reject_radius":
            p["reject_radius"] = max(p["reject_radius"], 1.001 * p["accept_radius"])
        return p

    far = [(n, row_at(n, FAR)) for n in SIDES if n in names]
    errs, _ = score(np.asarray([[p[n] for n in names] for _, p in far]))
    evals += len(far)
    for (name, _), e in zip(far, errs, strict=True):
        if not (np.isfinite(e) and e <= tol):
            continue
        offs = np.linspace(FAR / (BOUND_PROBES + 1), FAR, BOUND_PROBES, endpoint=False)
        probes = [row_at(name, o) for o in offs]
        pe, _ = score(np.asarray([[p[n] for n in names] for p in probes]))
        evals += len(probes)
        flat = np.isfinite(pe) & (pe <= tol)
        # the nearest probe from which every farther one (and the far probe) is flat
        k = len(flat)
        while k > 0 and flat[k - 1]:
            k -= 1
        bound = probes[k][name] if k < len(probes) else row_at(name, FAR)[name]
        out[name] = Undetermined(SIDES[name], float(bound))
    return out, evals
