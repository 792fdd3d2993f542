"""hdao-fit's and hdao-render's failures: a numeric argument out of its range exits 2 (argparse),
a failure once the arguments parsed is one line and exit code 1 (``--debug`` adds the
traceback) with nothing written, and a fit that cannot fit in memory is refused before it
renders."""

from __future__ import annotations

import numpy as np
import pytest

from fit import _options
from fit.cli import fit_main, render_main
from fit.exr import write_exr
from hdao_diff import ParameterError

MAIN = {"fit": fit_main, "render": render_main}

# (command, arguments): each numeric argument just outside its range, or not a number at all
OUT_OF_RANGE = [
    ("fit", ["--fov", "0"]),
    ("fit", ["--fov", "1e-30"]),
    ("fit", ["--fov", "180"]),
    ("fit", ["--fov", "nan"]),
    ("fit", ["--kernel-scale", "1e9"]),
    ("fit", ["--kernel-scale", f"1,{_options.MAX_KERNEL_SCALE * 1.01}"]),
    ("fit", ["--kernel-scale", "0"]),
    ("fit", ["--kernel-scale", "inf"]),
    ("fit", ["--radius", "nan"]),
    ("fit", ["--radius", "-1"]),
    ("fit", ["--radius", "1e39"]),
    ("fit", ["--radius", "1e-50"]),
    ("fit", ["--near", "0"]),
    ("fit", ["--far", "inf"]),
    ("fit", ["--near", "2", "--far", "1"]),
    ("fit", ["--quality", "0"]),
    ("fit", ["--quality", "5"]),
    ("fit", ["--spp", "0"]),
    ("fit", ["--spp", str(_options.SPP_RANGE[1] + 1)]),
    ("fit", ["--seed", "-1"]),
    ("fit", ["--views", "0"]),
    ("fit", ["--views", str(_options.MAX_VIEWS + 1)]),
    ("fit", ["--resolution", f"{_options.MAX_SIDE + 1}"]),
    ("render", ["--radius", "inf"]),
    ("render", ["--radius", "0"]),
    ("render", ["--spp", "1e3"]),
    ("render", ["--seed", str(2**63)]),
    ("render", ["--views", "0"]),
]


@pytest.mark.parametrize("which,argv", OUT_OF_RANGE,
                         ids=[f"{w} {' '.join(a)}" for w, a in OUT_OF_RANGE])
def test_numeric_argument_out_of_range_exits_2_with_one_line(which, argv, tmp_path, capsys):
    with pytest.raises(SystemExit) as info:
        MAIN[which]([*argv, "--out", str(tmp_path / "o")])
    assert info.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "error" in err[0], err
    assert argv[0] in err[0] or "--near" in err[0], err
    assert not (tmp_path / "o").exists()


def _constant_depth(tmp_path):
    write_exr(tmp_path / "d.exr", {"Z": np.full((16, 16), 2.0, np.float32)})
    write_exr(tmp_path / "r.exr", {"AO": np.ones((16, 16), np.float32)})
    return ["--depth", str(tmp_path / "d.exr"), "--reference", str(tmp_path / "r.exr"),
            "--out", str(tmp_path / "o"), "--cache", str(tmp_path / "c"), "--no-progress"]


def test_constant_depth_fails_in_one_line_and_writes_nothing(tmp_path, capsys):
    assert fit_main(_constant_depth(tmp_path)) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("hdao-fit: error: d: the depth is constant"), err
    assert not (tmp_path / "o").exists()


def test_debug_keeps_the_traceback_after_the_one_line(tmp_path, capsys):
    assert fit_main([*_constant_depth(tmp_path), "--debug"]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert err[0].startswith("hdao-fit: error: d: the depth is constant"), err
    assert err[1].startswith("Traceback") and "ParameterError" in err[-1], err


def test_a_fit_too_large_for_memory_is_refused_before_it_renders(tmp_path, capsys):
    side = _options.MAX_SIDE  # the largest accepted, every pixel scored: far beyond any
    # test machine's memory
    rc = fit_main(["--resolution", str(side), "--views", "1", "--pixels", "all",
                   "--out", str(tmp_path / "o"), "--cache", str(tmp_path / "c"),
                   "--no-progress"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 1 and len(err) == 1, err
    assert f"{side}x{side} needs about" in err[0] and "GiB" in err[0], err
    assert not (tmp_path / "o").exists()
    assert not any(p.suffix == ".exr" for p in (tmp_path / "c").rglob("*"))


def test_the_memory_estimate_follows_the_pixel_count():
    from fit.solve import peak_bytes

    one = peak_bytes([[64 * 64]])
    assert peak_bytes([[128 * 128]]) == 4 * one
    assert peak_bytes([[64 * 64, 64 * 64]]) == 2 * one
    assert peak_bytes([[64 * 64], [64 * 64]]) == one  # problems are scored one at a time


def test_a_pixel_budget_lets_a_4k_view_fit_and_every_pixel_stays_refused():
    """The estimate counts the scored pixels' work on the sample, the whole images beside it."""
    from fit.app import check_memory, fit_memory

    px, gib = 3840 * 2160, 2**30
    budgeted, full = fit_memory([[(28_000, px, 12)]]), fit_memory([[(px, px, 12)]])
    assert budgeted < 2 * gib and full > 16 * gib
    check_memory([[(28_000, px, 12)]], (2160, 3840))  # accepted wherever 2 GiB are free
    side = _options.MAX_SIDE
    with pytest.raises(ParameterError, match=f"at {side}x{side} needs about"):
        check_memory([[(side * side, side * side, 12)]], (side, side))
    # every view's whole arrays count (normals and a mask too), the sample's work barely
    eight = fit_memory([[(28_000, px, 12)] * 8])
    assert eight - budgeted > 7 * 12 * px
    assert fit_memory([[(28_000, px, 25)]]) - budgeted == 13 * px
    assert fit_memory([[(56_000, px, 12)]]) - budgeted < 0.05 * budgeted


def test_the_memory_check_of_a_budgeted_fit_counts_its_sample():
    from fit.app import ViewGroup, fit_views, memory_views
    from fit.objective import Target

    z = np.full((64, 48), 2.0, np.float32)
    t = Target(z=z, ao=np.ones_like(z), weight=np.ones_like(z))
    p = ViewGroup("v", ["v"], [t], ["v"])
    assert memory_views(p, fit_views(p, 100)) == [(100, 64 * 48, 12)]
    p = ViewGroup("v", ["v"], [t], ["v"])
    assert memory_views(p, fit_views(p, None)) == [(64 * 48, 64 * 48, 12)]
