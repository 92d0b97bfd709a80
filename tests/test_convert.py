"""``mitvol convert``: every format pair, the progress reported, refusals, no partial output."""

from __future__ import annotations

import itertools
import os
import re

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


def test_convert_refuses_bad_input_and_leaves_no_output(tmp_path, capsys):
    # The command line prints a refusal as one line and exits with status 1.
    bad = tmp_path / "cut_8x8x8_uint8.raw"
    bad.write_bytes(bytes(500))
    for args, match in [([str(tmp_path / "o.vol")], r"holds 500 bytes, but 8×8×8 uint8 voxels need 512 bytes"),
                        ([str(tmp_path / "o.vol"), "--dims", "8x8"], r"--dims '8x8' is invalid: expected three numbers"),
                        ([str(tmp_path / "o.xyz")], r"extension '.xyz' is not a volume format")]:
        assert main(["convert", str(bad), *args]) == 1
        err = capsys.readouterr().err
        assert err.startswith("mitvol: convert: ") and err.count("\n") == 1 and re.search(match, err), err
    assert os.listdir(tmp_path) == [bad.name]


def test_convert_keep_name_and_explicit_formats(tmp_path):
    path, a = source(tmp_path, ".npy")
    out = tmp_path / "plain.bin"
    assert main(["convert", str(path), str(out), "--to", "raw", "--keep-name"]) == 0
    np.testing.assert_array_equal(np.fromfile(out, "<u2").reshape(a.shape), a)
    assert main(["convert", str(out), str(tmp_path / "back.npy"), "--from", "raw",
                 "--dims", "5x4x3", "--dtype", "uint16"]) == 0
    np.testing.assert_array_equal(np.load(tmp_path / "back.npy"), a)


def test_convert_nifti_to_nrrd_and_back_keeps_the_world_placement(tmp_path, capsys):
    # convert wrote NIfTI's RAS numbers into the NRRD without a `space` field, which
    # ITK and 3D Slicer read as LPS: the scan came out mirrored in x and y there.
    import nibabel as nib
    import nrrd as pynrrd

    c, s = np.cos(0.4), np.sin(0.4)
    affine = np.eye(4)
    affine[:3, :3] = np.array([[-c, -s, 0.0], [s, -c, 0.0], [0.0, 0.0, 1.0]]) * [0.8, 0.9, 2.5]
    affine[:3, 3] = (40.0, -25.0, 12.0)
    ijk = np.arange(6 * 5 * 4, dtype=np.int16).reshape(6, 5, 4)
    nii = tmp_path / "scan.nii.gz"
    nib.save(nib.Nifti1Image(ijk, affine), nii)
    assert main(["convert", str(nii), str(tmp_path / "scan.nrrd")]) == 0
    _, header = pynrrd.read(str(tmp_path / "scan.nrrd"))
    lps = np.diag([-1.0, -1.0, 1.0])
    assert header["space"] == "left-posterior-superior"
    np.testing.assert_allclose(header["space directions"], (lps @ affine[:3, :3]).T, atol=1e-12)
    np.testing.assert_allclose(header["space origin"], lps @ affine[:3, 3], atol=1e-12)
    a, b = io.load(nii), io.load(tmp_path / "scan.nrrd")
    box = io.box_to_world(a.dims, a.spacing, "file", a.origin, a.axes)
    np.testing.assert_allclose(io.box_to_world(b.dims, b.spacing, "file", b.origin, b.axes), box, atol=1e-12)
    np.testing.assert_array_equal(b.data, a.data)
    # ... and back to NIfTI: the affine the scan started with.
    assert main(["convert", str(tmp_path / "scan.nrrd"), str(tmp_path / "back.nii")]) == 0
    np.testing.assert_allclose(nib.load(tmp_path / "back.nii").affine, affine, atol=1e-6)
    assert main(["convert", str(tmp_path / "scan.nrrd"), "--info"]) == 0
    assert "origin (40, -25, 12) in the RAS world" in capsys.readouterr().out
