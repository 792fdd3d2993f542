"""The NumPy reference checked against the spec by hand: tables, hand-computed cases, limits.

Everything here uses only tests/helpers (the reference and the scenes), not the backends.
"""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np
import pytest

from hdao_diff import _pattern
from tests.helpers import reference as ref
from tests.helpers import scenes

# --------------------------------------------------------------------------------------------
# Tables, parsed from the spec's own text (tests/helpers/spec_tables.md, a verbatim excerpt).

SPEC_TEXT = (Path(__file__).parent / "helpers" / "spec_tables.md").read_text(encoding="utf-8")
#: "ring | offsets" rows of the rings table
SPEC_RINGS = [t.strip() for _, t in
              re.findall(r"^\| (\d+) \| ((?:\(-?\d+,-?\d+\) ?)+)\|$", SPEC_TEXT, re.M)]
#: "ring | offset | four weights" rows of the weights table
SPEC_WEIGHTS = "\n".join(
    " | ".join(r)
    for r in re.findall(r"^\| (\d+) \| (\(-?\d+,-?\d+\)) \| ([\d. ]+) \|$", SPEC_TEXT, re.M)
)


def _numbers(pattern: str) -> tuple[float, ...]:
    """The comma-separated numbers of the excerpt's one sentence `pattern` matches."""
    return tuple(float(v) for v in re.search(pattern, SPEC_TEXT).group(1).split(","))


SPEC_TOTALS = _numbers(r"gathers used: ([\d., \n]+?) for quality")
#: Per ring, f of its weights f / |lane offset|.
RING_F = _numbers(r"with f = ([\d., \n]+?) for rings")
#: Per quality, the gathers and twin pairs the excerpt's prose counts.
SPEC_GATHERS = _numbers(r"means ([\d, ]+?) gathers")
SPEC_PAIRS = _numbers(r"i\.e\. ([\d, ]+?) twin pairs")


def _parse_offsets(text: str) -> list[tuple[int, int]]:
    out = []
    for tok in text.split():
        x, y = tok.strip("()").split(",")
        out.append((int(x), int(y)))
    return out


def test_rings_match_spec():
    assert [list(r) for r in _pattern.RINGS] == [_parse_offsets(t) for t in SPEC_RINGS]
    # cumulative: the prose's gathers and twin pairs per quality
    assert _pattern.QUALITIES == tuple(range(1, len(_pattern.RINGS) + 1))
    for q, gathers, pairs in zip(_pattern.QUALITIES, SPEC_GATHERS, SPEC_PAIRS, strict=True):
        assert sum(len(r) for r in _pattern.RINGS[:q]) == gathers
        assert len(ref.lane_samples(q, (1.0, 1.0))) == pairs == 4 * gathers


def test_lanes_and_normal_pairs_match_spec():
    assert tuple(_pattern.LANES) == ((0, 1), (1, 1), (1, 0), (0, 0))
    assert tuple(_pattern.NORMAL_PAIRS) == ((1, 8), (8, -1), (5, 4), (4, -4))
    assert ref.normal_pairs() == [
        ((1, 8), (-2, -9)),
        ((8, -1), (-9, 0)),
        ((5, 4), (-6, -5)),
        ((4, -4), (-5, 3)),
    ]


def test_spec_tables_parse_whole():
    """The excerpt parses into the whole pattern: rings numbered 1, 2, ... as many as the
    prose counts (and as many f's), one weights row per gather in ring order, and increasing
    totals, one per ring."""
    rings = [_parse_offsets(t) for t in SPEC_RINGS]
    assert len(rings) == len(SPEC_GATHERS) == len(RING_F) >= 4
    rows = [r.split(" | ") for r in SPEC_WEIGHTS.splitlines()]
    assert [(int(q), _parse_offsets(o)[0]) for q, o, _ in rows] == [
        (q + 1, o) for q, ring in enumerate(rings) for o in ring
    ]
    assert all(len(w.split()) == 4 for _, _, w in rows)
    assert len(SPEC_TOTALS) == len(rings) and list(SPEC_TOTALS) == sorted(SPEC_TOTALS)


def test_weights_match_spec_table():
    rows = [line.split("|") for line in SPEC_WEIGHTS.strip().splitlines()]
    for ring in range(len(_pattern.RINGS)):
        spec_rows = [r for r in rows if int(r[0]) == ring + 1]
        assert len(spec_rows) == len(_pattern.WEIGHTS[ring])
        for (offset, w), r in zip(
            zip(_pattern.RINGS[ring], _pattern.WEIGHTS[ring], strict=True), spec_rows, strict=True
        ):
            assert tuple(offset) == _parse_offsets(r[1])[0]
            assert tuple(w) == tuple(float(v) for v in r[2].split())


def test_weights_are_f_over_lane_distance():
    for ring in range(len(_pattern.RINGS)):
        for (ox, oy), ws in zip(_pattern.RINGS[ring], _pattern.WEIGHTS[ring], strict=True):
            for (lx, ly), w in zip(_pattern.LANES, ws, strict=True):
                assert w == pytest.approx(RING_F[ring] / math.hypot(ox + lx, oy + ly), abs=1e-4)


def test_totals_are_sums_of_weights():
    assert tuple(_pattern.TOTAL_WEIGHTS) == SPEC_TOTALS
    running = 0.0
    running_unrounded = 0.0
    for q in range(len(_pattern.RINGS)):
        running += sum(sum(ws) for ws in _pattern.WEIGHTS[q])
        running_unrounded += sum(
            RING_F[q] / math.hypot(ox + lx, oy + ly)
            for ox, oy in _pattern.RINGS[q]
            for lx, ly in _pattern.LANES
        )
        assert _pattern.TOTAL_WEIGHTS[q] == pytest.approx(running, abs=1e-4)
        assert _pattern.TOTAL_WEIGHTS[q] == pytest.approx(running_unrounded, abs=1e-5)


def test_kernel_scale_rounding():
    # floor(s * o + 0.5): halves round up (towards +inf), also for negative offsets
    assert ref.round_half_up(0.5, 1) == 1
    assert ref.round_half_up(0.5, -1) == 0
    assert ref.round_half_up(0.5, 3) == 2
    assert ref.round_half_up(0.5, -3) == -1
    assert ref.round_half_up(0.1, 7) == 1
    assert ref.round_half_up(0.1, -7) == -1
    assert ref.round_half_up(0.1, 1) == 0
    assert ref.round_half_up(1.5, -1) == -1
    # every quad collapses onto the centre's 2x2 quad at tiny scales
    lanes = {(dx, dy) for dx, dy, _ in ref.lane_samples(4, (0.01, 0.01))}
    assert lanes == {(0, 1), (1, 1), (1, 0), (0, 0)}
    # anisotropic: x uses sx, y uses sy; gather (1,-1) at (2, 0.5) -> r = (2, 0)
    first = ref.lane_samples(1, (2.0, 0.5))[:4]
    assert [(dx, dy) for dx, dy, _ in first] == [(2, 1), (3, 1), (3, 0), (2, 0)]
    assert [w for _, _, w in first] == [1.0, 0.5, 0.44721, 0.70711]


# --------------------------------------------------------------------------------------------
# Hand-computed cases.

R, A, INT = 0.07, 0.00312, 2.14  # the sample's GUI defaults
S_RING1_ALL_DX = 1.0 + 0.5 + 0.44721 + 0.70711 + 0.44721 + 0.70711  # = 3.80864, see crease


@pytest.mark.parametrize("quality", _pattern.QUALITIES)
@pytest.mark.parametrize("accept", [A, 0.0])
def test_plane_facing_camera_is_open(quality, accept):
    z = scenes.plane(9, 13, 2.0)
    out = ref.reference_hdao(z, R, accept, INT, quality, (1.0, 1.0))
    assert np.array_equal(out, np.ones_like(z))  # diff = 0 never passes, not even accept = 0
    n = np.zeros((3, 9, 13))
    n[2] = -1.0
    out = ref.reference_hdao(z, R, accept, INT, quality, (1.0, 1.0), normals=n)
    assert np.array_equal(out, np.ones_like(z))


@pytest.mark.parametrize("quality,scale", [(1, (1.0, 1.0)), (4, (0.5, 0.5)), (4, (1.0, 1.0))])
@pytest.mark.parametrize("grad", [(0.013, -0.021), (-0.004, 0.03), (0.05, 0.0)])
def test_slanted_plane_is_open_in_the_interior(quality, scale, grad):
    # z linear in x and y: the twins are point reflections through the centre, so
    # d1 = zc - z(c + o) = -(gx ox + gy oy) = -d2 and at most one of them is positive.
    h, w = 20, 24
    z = scenes.slanted_plane(h, w, 2.0, *grad)
    out = ref.reference_hdao(z, R, A, INT, quality, scale)
    reach = max(max(abs(dx), abs(dy)) for dx, dy, _ in ref.lane_samples(quality, scale))
    interior = out[reach : h - reach, reach : w - reach]
    assert interior.size > 0
    assert np.array_equal(interior, np.ones_like(interior))
    # with normals (those of the plane itself, all equal: the gate closes) also open everywhere
    n = scenes.normals_from_depth(z)
    out_n = ref.reference_hdao(z, R, A, INT, quality, scale, normals=n)
    assert np.array_equal(out_n, np.ones_like(z))


def test_slanted_plane_border_clamp_makes_a_valley_by_hand():
    # Clamp-to-edge breaks the point symmetry on the border (the reference does not special-case
    # it). z = 2 - 0.03 col + 0.01 row, pixel (row 10, col 0), quality 1, scale 1. A lane at
    # (dx, dy) with dx >= 0 samples (10 + dy, dx): d1 = 0.03 dx - 0.01 dy; its twin clamps to
    # (10 - dy, 0): d2 = 0.01 dy. Valleys need dy >= 1 and d1 in (A, R):
    #   gather (1,-1): lanes (1,0) (2,0) (2,-1) (1,-1): dy <= 0 -> none;
    #   gather (0,1): (0,2) d1 = -0.02 no; (1,2) d1 = 0.01, d2 = 0.02 -> 0.44721;
    #                 (1,1) d1 = 0.02, d2 = 0.01 -> 0.70711; (0,1) d1 = -0.01 no.
    # S = 1.15432, AO = 1 - S / (2 * 5.30864). The interior stays open.
    z = scenes.slanted_plane(20, 24, 2.0, -0.03, 0.01)
    out = ref.reference_hdao(z, R, A, 1.0, 1, (1.0, 1.0))
    assert out[10, 0] == pytest.approx(1.0 - (0.44721 + 0.70711) / (2 * 5.30864), abs=1e-15)
    assert np.array_equal(out[2:-2, 2:-2], np.ones((16, 20)))


@pytest.mark.parametrize("row", [0, 4, 8])
def test_v_crease_quality1_by_hand(row):
    # z = 3 - b |col - x0|, b = 0.02, centre on the crease (col x0): every sample at column
    # offset dx has diff = zc - zs = b |dx|, and so does its twin (-dx). Quality 1, scale 1:
    #   gather (1,-1): lanes x,y,z,w at (1,0) (2,0) (2,-1) (1,-1): |dx| = 1, 2, 2, 1
    #       diffs 0.02, 0.04, 0.04, 0.02, all in (0.00312, 0.07): S += 1 + 0.5 + 0.44721 + 0.70711
    #   gather (0,1):  lanes at (0,2) (1,2) (1,1) (0,1): |dx| = 0, 1, 1, 0
    #       diff 0 fails for x and w;           S += 0.44721 + 0.70711
    #   S = 3.80864; occlusion = S / (2 * 5.30864) * intensity; AO = 1 - occlusion.
    # Rows do not matter (z does not depend on the row; clamping rows changes nothing).
    h, w, x0 = 9, 13, 6
    z = scenes.v_crease(h, w, 3.0, 0.02, x0)
    s = 1.0 + 0.5 + 0.44721 + 0.70711 + 0.44721 + 0.70711
    for intensity in (1.0, 2.14):
        out = ref.reference_hdao(z, R, A, intensity, 1, (1.0, 1.0))
        expected = 1.0 - s / (2 * 5.30864) * intensity
        assert out[row, x0] == pytest.approx(expected, abs=1e-15)
        assert out[row, x0] == pytest.approx(1.0 - 0.3587209 * intensity, abs=1e-7)
        # the next column: pairs (dx, -dx) give diffs b(|1+dx|-1), b(|1-dx|-1): for dx = 1
        # (0.02, -0.02), dx = 2 (0.04, 0), dx = 0 (0, 0): never both positive -> open.
        assert out[row, x0 + 1] == 1.0
        assert out[row, x0 - 1] == 1.0
    # steeper crease, b = 0.05: |dx| = 2 gives 0.1 > reject, so only the |dx| = 1 lanes count
    z = scenes.v_crease(h, w, 3.0, 0.05, x0)
    out = ref.reference_hdao(z, R, A, 1.0, 1, (1.0, 1.0))
    s = 1.0 + 0.70711 + 0.44721 + 0.70711
    assert out[row, x0] == pytest.approx(1.0 - s / (2 * 5.30864), abs=1e-15)


def test_v_crease_clips_at_zero():
    z = scenes.v_crease(9, 13, 3.0, 0.02, 6)
    out = ref.reference_hdao(z, R, A, 10.0, 1, (1.0, 1.0))
    assert out[4, 6] == 0.0
    assert out.min() == 0.0 and out.max() == 1.0
    assert np.array_equal(ref.reference_hdao(z, R, A, 0.0, 4, (1.0, 1.0)), np.ones_like(z))


@pytest.mark.parametrize("quality", _pattern.QUALITIES)
def test_step_edge_higher_than_reject_has_no_halo(quality):
    # near side: samples across the edge are farther (diff < 0), same side diff = 0 -> open;
    # far side: samples across the edge have diff = 0.5 > reject -> rejected -> open.
    z = scenes.step_edge(12, 16, z_far=3.0, z_near=2.5, col=8)
    out = ref.reference_hdao(z, R, A, INT, quality, (1.0, 1.0))
    assert np.array_equal(out[:, 8:], np.ones((12, 8)))  # near side
    assert np.array_equal(out, np.ones_like(z))


@pytest.mark.parametrize("height,expect_halo", [(0.05, True), (0.5, False)])
def test_slot_between_near_surfaces(height, expect_halo):
    # A 1-column far slot between near surfaces: for the slot pixels both twins of a pair with
    # dx != 0 land on the near surfaces (diff = height), pairs with dx = 0 stay in the slot
    # (diff 0). Quality 1, scale 1: the same lanes as the crease count, S = 3.80864, if the
    # height is within the radii; a height above reject casts no halo.
    z = scenes.slot(9, 13, z_far=3.0, z_near=3.0 - height, col=6, width=1)
    out = ref.reference_hdao(z, R, A, 1.0, 1, (1.0, 1.0))
    if expect_halo:
        assert out[:, 6] == pytest.approx(np.full(9, 1.0 - S_RING1_ALL_DX / (2 * 5.30864)))
    else:
        assert np.array_equal(out[:, 6], np.ones(9))
    out[:, 6] = 1.0
    assert np.array_equal(out, np.ones_like(z))


@pytest.mark.parametrize("quality", [1, 4])
@pytest.mark.parametrize("normals", [False, True])
def test_accept_at_or_above_reject_is_open(quality, normals):
    z = scenes.add_sky(scenes.random_field(16, 21, seed=3), "blobs")
    n = scenes.flat_and_rough_normals(16, 21, seed=3) if normals else None
    assert (ref.reference_hdao(z, R, A, INT, quality, (1.0, 1.0), normals=n) < 1).any()
    for accept in (R, 2 * R):
        out = ref.reference_hdao(z, R, accept, INT, quality, (1.0, 1.0), normals=n)
        assert np.array_equal(out, np.ones_like(z))


def test_mask_false_pixels_are_open_and_still_samples():
    z = scenes.random_field(16, 21, seed=4)
    n = scenes.flat_and_rough_normals(16, 21, seed=4)
    m = scenes.random_mask(16, 21, seed=4)
    for normals in (None, n):
        full = ref.reference_hdao(z, R, A, INT, 3, (1.0, 1.0), normals=normals)
        masked = ref.reference_hdao(z, R, A, INT, 3, (1.0, 1.0), normals=normals, mask=m)
        assert (full[~m] < 1).any()
        assert np.array_equal(masked[~m], np.ones((~m).sum()))
        assert np.array_equal(masked[m], full[m])  # neighbours still sample masked pixels
        soft = ref.reference_hdao(
            z, R, A, INT, 3, (1.0, 1.0), normals=normals, mask=m, temperature=0.2
        )
        assert np.array_equal(soft[~m], np.ones((~m).sum()))


def test_sky_centre_is_open_and_sky_samples_never_pass():
    z = scenes.v_crease(9, 13, 3.0, 0.02, 6)
    zs = z.copy()
    zs[:, :3] = np.inf
    out = ref.reference_hdao(zs, R, A, 1.0, 1, (1.0, 1.0))
    assert np.array_equal(out[:, :3], np.ones((9, 3)))
    assert np.all(np.isfinite(out))
    # crease pixel unaffected (its samples reach |dx| <= 2 only)
    assert out[4, 6] == pytest.approx(1.0 - S_RING1_ALL_DX / (2 * 5.30864))
    # a crease pixel whose left neighbours are sky: the pairs (dx, -dx) with a sky texel
    # never count; gather (1,-1) lanes y, z (|dx| = 2) and x, w (|dx| = 1) all have a sky twin
    # at col 6 - dx for sky at cols 4, 5; gather (0,1) lanes y, z (dx = 1) have their twin at
    # col 5 (sky) too: S = 0.
    zs = z.copy()
    zs[:, 4:6] = np.inf
    out = ref.reference_hdao(zs, R, A, 1.0, 1, (1.0, 1.0))
    assert out[4, 6] == 1.0
    # also with normals: the normal-offset depth of a sky sample is still sky
    n = np.zeros((3, 9, 13))
    n[2] = -1.0
    n[0, :, 0] = 1.0  # make the normal gate open for every pixel (some pair is not parallel)
    out = ref.reference_hdao(zs, R, A, 1.0, 1, (1.0, 1.0), normals=n)
    assert out[4, 6] == 1.0
    soft = ref.reference_hdao(zs, R, A, 1.0, 1, (1.0, 1.0), normals=n, temperature=0.5)
    assert np.array_equal(soft[:, 4:6], np.ones((9, 2)))
    assert np.all(np.isfinite(soft))


def test_all_sky_is_open():
    z = np.full((5, 7), np.inf)
    assert np.array_equal(ref.reference_hdao(z, R, A, INT, 4, (1.0, 1.0)), np.ones((5, 7)))


def test_normal_rejection_by_hand():
    # Crease along col 6 (b = 0.02) on a 20 x 13 image, quality 1, scale 1, centre (10, 6).
    # All normals (0, 0, -1), except (row 18, col 7): (1, 0, 0) -- the first normal pair of
    # the centre, offset (1, 8) -> (col 7, row 18), its mirror -(2, 9) -> (col 4, row 1).
    # That pair's dot is 0 -> adds 1 - 0/4 = 1; the other three pairs are parallel (dot 1 >
    # 0.98) -> add 0. s = 1, f = 0.5 + 1/4 = 0.75.
    # The normal-offset depths shift every texel the centre samples by the same -0.3 (their nz
    # are all -1; (18, 7) is outside the quality-1 footprint), so the second valley test finds
    # the same valleys: S = 2 * 3.80864 * 0.75 and occlusion = S / (3 * 5.30864).
    h, w = 20, 13
    z = scenes.v_crease(h, w, 3.0, 0.02, 6)
    n = np.zeros((3, h, w))
    n[2] = -1.0
    n[:, 18, 7] = (1.0, 0.0, 0.0)
    out = ref.reference_hdao(z, R, A, 1.0, 1, (1.0, 1.0), normals=n)
    expected = 1.0 - 2 * S_RING1_ALL_DX * 0.75 / (3 * 5.30864)
    assert out[10, 6] == pytest.approx(expected, abs=1e-15)
    # unnormalised normals give the same (normalised per pixel first)
    out2 = ref.reference_hdao(z, R, A, 1.0, 1, (1.0, 1.0), normals=n * 3.7)
    assert out2[10, 6] == out[10, 6]
    # dot = 0.6 < 0.98: adds 1 - 0.6/4 = 0.85, f = 0.7125
    n[:, 18, 7] = (0.8, 0.0, -0.6)
    out = ref.reference_hdao(z, R, A, 1.0, 1, (1.0, 1.0), normals=n)
    # normal-offset depth of (18, 7) changes, but it is not sampled by the centre
    expected = 1.0 - 2 * S_RING1_ALL_DX * (0.5 + 0.85 / 4) / (3 * 5.30864)
    assert out[10, 6] == pytest.approx(expected, abs=1e-15)
    # all normals parallel: a flat region, the gate closes: no occlusion at all
    n[:, 18, 7] = (0.0, 0.0, -1.0)
    out = ref.reference_hdao(z, R, A, 1.0, 1, (1.0, 1.0), normals=n)
    assert np.array_equal(out, np.ones_like(z))
    # nearly parallel (dot = 0.99 > 0.98) still closes it
    n[:, 18, 7] = (math.sqrt(1 - 0.99**2), 0.0, -0.99)
    out = ref.reference_hdao(z, R, A, 1.0, 1, (1.0, 1.0), normals=n)
    assert out[10, 6] == 1.0


def test_normal_offset_valleys_by_hand():
    # A plane (no depth valleys) whose normals' nz make a valley in the normal-offset depths:
    # centre nz = -0.6, every other pixel nz = -0.8 (normal_scale 0.3): offset depths
    # zc' = z - 0.18, zs' = z - 0.24, diff = 0.06 in (A, R) for every sample that is not the
    # centre itself. Quality 1, scale 1, centre (10, 6) on a 20 x 13 plane:
    #   gather (1,-1): all 4 lanes pass (no lane is (0,0)); gather (0,1): all 4 lanes pass.
    #   S_normals = 1 + 0.5 + 0.44721 + 0.70711 + 0.5 + 0.44721 + 0.70711 + 1 = 5.30864.
    # Normal rejection: the centre is in no pair of its own; every pair is (-0.8 family),
    # but the pairs have different x/y: choose all others (0.6, 0, -0.8), so every pair's dot
    # is 1 -> gate closed... so open the gate with pair 1's texel (18, 7) = (-0.6, 0, -0.8):
    # dot = -0.36 + 0.64 = 0.28 -> adds 1 - 0.07 = 0.93, f = 0.5 + 0.2325 = 0.7325.
    h, w = 20, 13
    z = scenes.plane(h, w, 2.0)
    n = np.zeros((3, h, w))
    n[0], n[2] = 0.6, -0.8
    n[:, 10, 6] = (0.8, 0.0, -0.6)
    n[:, 18, 7] = (-0.6, 0.0, -0.8)
    out = ref.reference_hdao(z, R, A, 1.0, 1, (1.0, 1.0), normals=n)
    expected = 1.0 - 5.30864 * 0.7325 / (3 * 5.30864)
    assert out[10, 6] == pytest.approx(expected, abs=1e-15)


# --------------------------------------------------------------------------------------------
# Soft mode.

TEMPS = (1.0, 0.3, 0.1, 0.03, 0.01, 0.003)


@pytest.mark.parametrize("with_normals", [False, True])
def test_soft_converges_to_hard(with_normals):
    # Depths on a 0.01 grid, radii half-way between multiples (accept 0.005, reject 0.045),
    # normal_scale 0.3 (offsets differ by multiples of 0.06), dots in {1, 0.8, 0.64, 0.28}:
    # no threshold ties anywhere, so the error shrinks like exp(-distance / temperature).
    z, n = scenes.quantised_scene(14, 17, seed=5)
    z = scenes.add_sky(z, "column")
    kw = dict(
        reject_radius=0.045,
        accept_radius=0.005,
        intensity=1.5,
        quality=3,
        kernel_scale=(1.0, 1.0),
        normals=n if with_normals else None,
    )
    hard = ref.reference_hdao(z, **kw)
    assert 0.2 < (hard < 1).mean() < 0.9 and hard.min() < 0.8
    errs = [np.abs(ref.reference_hdao(z, temperature=t, **kw) - hard).max() for t in TEMPS]
    assert all(b < a for a, b in zip(errs, errs[1:], strict=False)), errs
    assert errs[0] > 1e-2
    assert errs[-1] < 1e-9, errs


def test_soft_pass_values():
    # pass(d) = sigmoid((d - a) / (T a)) * sigmoid((r - d) / (T r)); at d = a it is ~1/2
    a, r, t = 0.01, 0.1, 0.5
    p = ref._soft_pass(a, a, r, t)
    assert p == pytest.approx(0.5 * ref.sigmoid((r - a) / (t * r)), abs=1e-15)
    # accept = 0 uses 1e-3 * reject as the accept scale
    p0 = ref._soft_pass(1e-4, 0.0, r, 1.0)
    assert p0 == pytest.approx(ref.sigmoid(1e-4 / 1e-4) * ref.sigmoid((r - 1e-4) / r))
    assert ref.sigmoid(-800.0) == 0.0 and ref.sigmoid(800.0) == 1.0
    # gate: s = 0 -> ~0 for small T; s = 0.75 -> ~0.6875
    assert ref._soft_gate(0.0, 0.01) < 1e-40
    assert ref._soft_gate(0.75, 0.01) == pytest.approx(0.6875)


def test_linearize_reference():
    near, far = 0.1, 100.0
    d = np.array([0.0, 0.5, 0.999, 1.0])
    z = ref.reference_linearize(d, near, far, "hardware")
    assert z[0] == pytest.approx(near, rel=1e-15)
    q = far / (far - near)
    assert z[1] == pytest.approx(q * near / (q - 0.5), rel=1e-15)
    assert z[3] == np.inf
    zr = ref.reference_linearize(1.0 - d, near, far, "reversed")
    assert zr[0] == pytest.approx(near, rel=1e-15) and zr[3] == np.inf
    # the formula is monotone and hits far just below d = 1
    assert ref.reference_linearize(np.array([np.nextafter(1.0, 0.0)]), near, far, "hardware")[
        0
    ] == pytest.approx(far, rel=1e-9)
    assert np.array_equal(ref.reference_linearize(d, near, far, "linear"), d)


def test_resolve_reference():
    s = np.array([[[1.0, np.inf]], [[0.5, 2.0]], [[3.0, np.inf]]])
    assert np.array_equal(ref.reference_resolve_msaa(s, "min"), [[0.5, 2.0]])
    assert np.array_equal(ref.reference_resolve_msaa(s, "max"), [[3.0, np.inf]])
    assert np.array_equal(ref.reference_resolve_msaa(s, "sample0"), [[1.0, np.inf]])
