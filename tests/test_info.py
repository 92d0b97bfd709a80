"""``mitvol info FILE``: its lines parsed and checked against numpy's own numbers, and
the orientation letters against nibabel's ``aff2axcodes``."""

from __future__ import annotations

import re

import nibabel as nib
import nrrd as pynrrd
import numpy as np
import pytest
import tifffile
import zarr

from mitvol.cli import main

PERCENTILES = (1, 5, 50, 95, 99)


def info(capsys, *args) -> dict[str, str]:
    assert main(["info", *map(str, args)]) == 0
    out = capsys.readouterr().out
    return dict(line.split(": ", 1) for line in out.strip().split("\n"))


def percentiles(text: str) -> list[float]:
    found = re.findall(r"p(\d+) = (\S+?)(?:,|$)", text)
    assert [int(p) for p, _ in found] == list(PERCENTILES), text
    return [float(v) for _, v in found]


def test_nrrd_in_lps_numbers_and_orientation(tmp_path, capsys):
    rng = np.random.default_rng(11)
    a = rng.normal(40, 300, (7, 9, 11)).astype(np.int16)           # (z, y, x)
    # LPS directions, as ITK writes them: x along -L (right), y along +P rotated, z +S
    c, s = np.cos(0.3), np.sin(0.3)
    directions = np.array([[-c * 0.8, -s * 0.8, 0.0], [s * 0.9, -c * 0.9, 0.0], [0.0, 0.0, 2.5]])   # rows: x, y, z
    origin_lps = np.array([10.0, -20.0, 30.0])
    pynrrd.write(str(tmp_path / "ct.nrrd"), a.transpose(2, 1, 0), {
        "space": "left-posterior-superior", "space directions": directions, "space origin": origin_lps})
    lines = info(capsys, tmp_path / "ct.nrrd")
    assert lines["format"] == "nrrd" and lines["dtype"] == "int16"
    assert lines["dims"] == "11 × 9 × 7 (x × y × z), 1 channel"
    assert lines["spacing"] == "0.8 × 0.9 × 2.5"
    lps = np.diag([-1.0, -1.0, 1.0])
    origin = re.match(r"\((.*)\) in RAS", lines["origin"]).group(1)
    np.testing.assert_allclose([float(v) for v in origin.split(",")], lps @ origin_lps)
    affine = np.eye(4)
    affine[:3, :3] = lps @ directions.T            # RAS columns of the index axes
    assert lines["orientation"].split()[0] == "".join(nib.orientations.aff2axcodes(affine))
    lo, hi = re.match(r"(\S+) to (\S+)$", lines["range"]).groups()
    assert (float(lo), float(hi)) == (a.min(), a.max())
    np.testing.assert_allclose(percentiles(lines["percentiles"]), np.percentile(a, PERCENTILES), rtol=1e-9)


def test_non_finite_voxels_are_counted_and_left_out(tmp_path, capsys):
    a = np.random.default_rng(12).random((4, 5, 6)).astype(np.float32) * 10 - 2
    a[0, 0, :3] = np.nan
    a[1, 2, 3] = np.inf
    np.save(tmp_path / "f.npy", a)
    lines = info(capsys, tmp_path / "f.npy", "--spacing", "0.5,1,2")
    assert lines["spacing"] == "0.5 × 1 × 2" and lines["origin"] == "none in the file"
    assert lines["orientation"].startswith("RAS (none in the file")
    finite = a[np.isfinite(a)]
    assert lines["range"] == f"{float(finite.min()):.10g} to {float(finite.max()):.10g} (finite values; 4 voxels not finite)"
    np.testing.assert_allclose(percentiles(lines["percentiles"]), np.percentile(finite, PERCENTILES), rtol=1e-9)


def test_tiff_zarr_and_channels(tmp_path, capsys):
    h = np.random.default_rng(13).integers(0, 4096, (3, 2, 5, 6)).astype(np.uint16)       # z c y x
    tifffile.imwrite(tmp_path / "h.tif", h, imagej=True, resolution=(2.0, 2.0),
                     metadata={"axes": "ZCYX", "spacing": 3.0, "unit": "um"})
    lines = info(capsys, tmp_path / "h.tif", "--channel", "1")
    assert lines["spacing"] == "0.5 × 0.5 × 3 um; from ImageJ metadata"
    np.testing.assert_allclose(percentiles(lines["percentiles"]), np.percentile(h[:, 1], PERCENTILES), rtol=1e-9)

    z = zarr.create_array(str(tmp_path / "z.zarr"), shape=(9, 8, 7), chunks=(4, 4, 4), dtype="float64", zarr_format=3)
    data = np.random.default_rng(14).random((9, 8, 7))
    z[:] = data
    lines = info(capsys, tmp_path / "z.zarr")
    assert lines["level"] == "0 of 1 (0 the finest)" and lines["chunks"] == "4 × 4 × 4 (x × y × z)"
    np.testing.assert_allclose(percentiles(lines["percentiles"]), np.percentile(data, PERCENTILES), rtol=1e-9)

    rgb = np.random.default_rng(15).integers(0, 255, (4, 5, 6, 2)).astype(np.uint8)
    rgb.tofile(tmp_path / "two_6x5x4_uint8.raw")
    lines = info(capsys, tmp_path / "two_6x5x4_uint8.raw", "--channels", "2")
    assert lines["dims"] == "6 × 5 × 4 (x × y × z), 2 channels"
    for c in range(2):
        np.testing.assert_allclose(percentiles(lines[f"percentiles (channel {c})"]),
                                   np.percentile(rgb[..., c], PERCENTILES), rtol=1e-9)


@pytest.mark.parametrize("args, part", [
    (["nowhere.nrrd"], "nowhere.nrrd: no such file or folder"),
    (["{tmp}/h.tif"], "axes ZCYX (shape 3×2×5×6) hold 2 channels on axis C"),
    (["{tmp}/a.npy", "--channel", "1"], "option(s) channel not understood by the .npy reader"),
    (["{tmp}/a.npy", "--spacing", "1,2"], "--spacing '1,2' is invalid: expected three numbers"),
])
def test_errors_are_one_line(tmp_path, capsys, args, part):
    tifffile.imwrite(tmp_path / "h.tif", np.zeros((3, 2, 5, 6), np.uint8), imagej=True, metadata={"axes": "ZCYX"})
    np.save(tmp_path / "a.npy", np.zeros((2, 2, 2), np.uint8))
    assert main(["info", *(a.replace("{tmp}", str(tmp_path)) for a in args)]) == 1
    err = capsys.readouterr().err
    assert err.startswith("mitvol: info: ") and err.count("\n") == 1 and part in err, err


def test_info_prints_a_dicom_series_window(tmp_path):
    from test_presets import write_windowed_series

    write_windowed_series(tmp_path / "ct", "40", "400")
    from mitvol.cli import main
    import contextlib
    import io as _io
    out = _io.StringIO()
    with contextlib.redirect_stdout(out):
        assert main(["info", str(tmp_path / "ct")]) == 0
    assert "window: centre 40, width 400 (from the file)" in out.getvalue()
