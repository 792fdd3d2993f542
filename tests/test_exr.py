"""fit.exr: OpenEXR round trips, refused inputs, corrupt files, atomic writes, sidecars."""

from __future__ import annotations

import os

import numpy as np
import pytest

from fit.exr import EXRError, atomic_path, read_exr, read_json, write_exr, write_json


def _channels(h=5, w=7):
    rng = np.random.default_rng(0)
    z = rng.uniform(1, 10, (h, w)).astype(np.float32)
    z[0, 0] = np.inf
    return {
        "Z": z,
        "AO": rng.uniform(0, 1, (h, w)).astype(np.float32),
        "AO.var": np.zeros((h, w), np.float32),
        "N.X": np.full((h, w), -0.5, np.float32),
        "MSAA.3": rng.uniform(0, 1, (h, w)).astype(np.float32),
        "Y": rng.uniform(0, 1, (h, w)).astype(np.float16),
    }


def test_round_trip_keeps_names_values_and_dtypes(tmp_path):
    path = tmp_path / "a.exr"
    ch = _channels()
    write_exr(path, ch)
    back = read_exr(path)
    assert set(back) == set(ch)
    for name, value in ch.items():
        assert back[name].dtype == value.dtype
        np.testing.assert_array_equal(back[name], value)
    assert np.isposinf(back["Z"][0, 0])


@pytest.mark.parametrize("compression", ["zip", "piz", "none"])
def test_compressions_are_lossless_for_float32(tmp_path, compression):
    ch = {"Z": np.linspace(0, 1, 64 * 48, dtype=np.float32).reshape(48, 64)}
    write_exr(tmp_path / "c.exr", ch, compression=compression)
    np.testing.assert_array_equal(read_exr(tmp_path / "c.exr")["Z"], ch["Z"])


def test_non_contiguous_views_are_written_correctly(tmp_path):
    base = np.arange(6 * 20, dtype=np.float32).reshape(6, 20)
    views = {
        "strided": base[:, ::2],
        "transposed": base[:, :10].copy().reshape(10, 6).T,
        "flipped": base[::-1, :10],
    }
    write_exr(tmp_path / "v.exr", views)
    back = read_exr(tmp_path / "v.exr")
    for name, value in views.items():
        np.testing.assert_array_equal(back[name], value)


@pytest.mark.parametrize("dtype", [np.float64, np.bool_, np.int64, np.int32])
def test_wrong_dtypes_are_refused(tmp_path, dtype):
    with pytest.raises(EXRError, match="dtype"):
        write_exr(tmp_path / "x.exr", {"Z": np.ones((3, 3), dtype=dtype)})
    assert os.listdir(tmp_path) == []


@pytest.mark.parametrize(
    "channels",
    [
        {},
        {"Z": np.ones(4, np.float32)},
        {"Z": np.ones((2, 3), np.float32), "AO": np.ones((3, 2), np.float32)},
        {"Z": np.ones((0, 3), np.float32)},
    ],
)
def test_bad_shapes_are_refused(tmp_path, channels):
    with pytest.raises(EXRError):
        write_exr(tmp_path / "x.exr", channels)


def test_failed_write_keeps_the_old_file_and_leaves_no_temp(tmp_path):
    path = tmp_path / "keep.exr"
    write_exr(path, {"Z": np.ones((2, 2), np.float32)})
    before = path.read_bytes()
    with pytest.raises(EXRError):
        write_exr(path, {"Z": np.ones((2, 2), np.float64)})
    with pytest.raises(EXRError):
        write_exr(path, {"Z": np.ones((2, 2), np.float32)}, compression="lzma")
    assert path.read_bytes() == before
    assert os.listdir(tmp_path) == ["keep.exr"]


def test_atomic_path_cleans_up_on_error(tmp_path):
    target = tmp_path / "t.bin"
    with pytest.raises(RuntimeError), atomic_path(target) as tmp:
        with open(tmp, "wb") as f:
            f.write(b"half")
        raise RuntimeError("interrupted")
    assert os.listdir(tmp_path) == []
    with atomic_path(target) as tmp, open(tmp, "wb") as f:
        f.write(b"whole")
    assert target.read_bytes() == b"whole"
    assert os.listdir(tmp_path) == ["t.bin"]


def test_missing_corrupt_and_truncated_files_raise_exr_error(tmp_path):
    good = tmp_path / "good.exr"
    write_exr(good, {"Z": np.random.default_rng(1).random((64, 64), dtype=np.float32)})
    data = good.read_bytes()
    cases = {
        "missing.exr": None,
        "garbage.exr": b"this is not an EXR file at all",
        "empty.exr": b"",
        "header-only.exr": data[:40],
        "half.exr": data[: len(data) // 2],
        "minus-one.exr": data[:-1],
    }
    for name, content in cases.items():
        path = tmp_path / name
        if content is not None:
            path.write_bytes(content)
        with pytest.raises(EXRError) as info:
            read_exr(path)
        assert isinstance(info.value, ValueError)
        assert str(path) in str(info.value)
        assert info.value.path == str(path)


def test_json_sidecars(tmp_path):
    path = tmp_path / "s.json"
    write_json(path, {"spp": np.int64(4), "radius": np.float32(0.5), "resolution": (8, 6)})
    assert read_json(path) == {"spp": 4, "radius": 0.5, "resolution": [8, 6]}
    with pytest.raises(ValueError):
        write_json(path, {"radius": float("nan")})
    assert read_json(path) == {"spp": 4, "radius": 0.5, "resolution": [8, 6]}  # untouched
    path.write_text('{"truncated": ')
    assert read_json(path) is None
    path.write_text("[1, 2]")
    assert read_json(path) is None
    assert read_json(tmp_path / "none.json") is None
