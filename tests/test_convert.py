"""``mitvol convert``: every format pair, the progress reported, refusals, no partial output."""

from __future__ import annotations

import itertools
import os

import numpy as np
import pytest

from mitvol import io
from mitvol.cli import main
from mitvol.io import convert

FORMATS = [".raw", ".nrrd", ".vol", ".npy"]


def source(tmp_path, ext):
    a = (np.arange(3 * 4 * 5, dtype=np.uint16).reshape(3, 4, 5) * 997) % 4099
    path = tmp_path / (f"src_5x4x3_uint16{ext}" if ext == ".raw" else f"src{ext}")
    if ext == ".raw":
        a.tofile(path)
    else:
        io.save(path, io.VolumeData(a, (0.5, 1.0, 2.0)))
    return path, a


@pytest.mark.parametrize("src, dst", list(itertools.permutations(FORMATS, 2)))
def test_convert_every_pair(tmp_path, src, dst, capsys):
    path, a = source(tmp_path, src)
    out = tmp_path / f"out{dst}"
    spacing = ["--spacing", "0.5,1,2"] if src in (".raw", ".npy") else []
    assert main(["convert", str(path), str(out), *spacing]) == 0
    if dst == ".raw":
        out = tmp_path / "out_5x4x3_float32.raw" if src == ".vol" else tmp_path / "out_5x4x3_uint16.raw"
        assert "does not store the spacing 0.5,1,2" in capsys.readouterr().err
    v = io.load(out, **({"spacing": (0.5, 1, 2)} if dst in (".raw", ".npy") else {}))
    np.testing.assert_array_equal(v.data, a.astype(v.data.dtype))
    assert v.spacing == (0.5, 1.0, 2.0)
    assert v.data.dtype == (np.float32 if ".vol" in (src, dst) else np.uint16)


def test_convert_reports_progress_in_bytes(tmp_path, monkeypatch):
    path, a = source(tmp_path, ".raw")
    seen = []

    class Bar:
        def __init__(self, total, disable):
            self.total = total

        def __enter__(self):
            return self

        def __exit__(self, *exc):
            seen.append((self.total, self.n))

        n = 0

        def update(self, k):
            self.n += k

    monkeypatch.setattr(convert, "_progress_bar", Bar)
    assert main(["convert", str(path), str(tmp_path / "o.npy")]) == 0
    assert seen == [(2 * a.nbytes, 2 * a.nbytes)]       # read then written, every byte counted


def test_convert_info_writes_nothing(tmp_path, capsys):
    path, _ = source(tmp_path, ".nrrd")
    assert main(["convert", str(path), "--info"]) == 0
    assert capsys.readouterr().out.strip() == f"{path}: nrrd, 5x4x3 uint16, spacing 0.5×1×2, extent 2.5 × 4 × 6"
    assert sorted(os.listdir(tmp_path)) == ["src.nrrd"]


def test_convert_refuses_bad_input_and_leaves_no_output(tmp_path):
    bad = tmp_path / "cut_8x8x8_uint8.raw"
    bad.write_bytes(bytes(500))
    with pytest.raises(SystemExit, match=r"mitvol convert: .*holds 500 bytes, but 8×8×8 uint8 voxels need 512 bytes"):
        main(["convert", str(bad), str(tmp_path / "o.vol")])
    with pytest.raises(SystemExit, match=r"--dims '8x8' is invalid: expected three numbers"):
        main(["convert", str(bad), str(tmp_path / "o.vol"), "--dims", "8x8"])
    with pytest.raises(SystemExit, match="extension '.tif' is not a volume format"):
        main(["convert", str(bad), str(tmp_path / "o.tif")])
    assert os.listdir(tmp_path) == [bad.name]


def test_convert_keep_name_and_explicit_formats(tmp_path):
    path, a = source(tmp_path, ".npy")
    out = tmp_path / "plain.bin"
    assert main(["convert", str(path), str(out), "--to", "raw", "--keep-name"]) == 0
    np.testing.assert_array_equal(np.fromfile(out, "<u2").reshape(a.shape), a)
    assert main(["convert", str(out), str(tmp_path / "back.npy"), "--from", "raw",
                 "--dims", "5x4x3", "--dtype", "uint16"]) == 0
    np.testing.assert_array_equal(np.load(tmp_path / "back.npy"), a)
