"""NIfTI through nibabel, and the MNI152 scan inside nilearn's wheel.

nibabel and nilearn are in the ``test`` extra (and the ``datasets`` extra): these
tests fail, rather than skip, where they are missing.
"""

from __future__ import annotations

import os

import mitsuba as mi
import nibabel as nib
import numpy as np
import pytest

from mitvol import datasets, io
from mitvol.geometry import cube_to_world

SCENES = os.path.join(os.path.dirname(__file__), "..", "scenes")


@pytest.mark.parametrize("dtype", list(io.DTYPES))
@pytest.mark.parametrize("ext", [".nii", ".nii.gz"])
def test_nifti_round_trip_both_ways(tmp_path, dtype, ext):
    rng = np.random.default_rng(1)
    ijk = (rng.random((7, 5, 3)) * 100).astype(dtype)          # nibabel's order: [i, j, k]
    affine = np.array([[0.0, -0.5, 0.0, 10.0], [0.75, 0.0, 0.0, -4.0], [0.0, 0.0, 2.0, 3.0], [0, 0, 0, 1]])
    path = tmp_path / f"a{ext}"
    nib.save(nib.Nifti1Image(ijk, affine), path)
    v = io.load(path)
    assert v.dims == (7, 5, 3) and v.data.dtype == np.dtype(dtype)
    np.testing.assert_array_equal(v.data, ijk.transpose(2, 1, 0))   # data[z, y, x] = ijk[x, y, z]
    np.testing.assert_allclose(v.spacing, (0.75, 0.5, 2.0))
    np.testing.assert_allclose(v.axes, [[0, -1, 0], [1, 0, 0], [0, 0, 1]])
    np.testing.assert_allclose(v.origin, (10.0, -4.0, 3.0))
    out = tmp_path / f"b{ext}"
    io.save(out, v)
    back = nib.load(out)
    np.testing.assert_array_equal(np.asanyarray(back.dataobj), ijk)
    np.testing.assert_allclose(back.affine, affine)
    # The box of anchor "file" puts voxel (i, j, k) where the affine says.
    box = io.box_to_world(v.dims, v.spacing, "file", v.origin, v.axes)
    np.testing.assert_allclose(io.voxel_center(box, v.dims, (6, 4, 2)), (affine @ [6, 4, 2, 1])[:3], atol=1e-12)


def test_nifti_truncated_and_4d_are_refused(tmp_path):
    path = tmp_path / "a.nii.gz"
    nib.save(nib.Nifti1Image(np.arange(4096, dtype=np.float32).reshape(16, 16, 16), np.eye(4)), path)
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(ValueError, match=f"{path}: NIfTI data could not be read"):
        io.load(path)
    four = tmp_path / "t.nii"
    nib.save(nib.Nifti1Image(np.zeros((4, 4, 4, 3), np.uint8), np.eye(4)), four)
    with pytest.raises(ValueError, match=r"NIfTI image of shape \(4, 4, 4, 3\): expected a 3-D volume"):
        io.load(four)


def test_mni152_is_the_real_scan():
    v = datasets.load("mni152_t1")
    assert v.dims == (197, 233, 189) and v.data.dtype == np.uint8
    assert v.spacing == (1.0, 1.0, 1.0) and v.origin == (-98.0, -134.0, -72.0)
    nonzero = np.mean(v.data > 0)
    assert 0.15 < nonzero < 0.3                         # a head in its bounding box
    # Brain at the origin of MNI space (the anterior commissure), air in the corner.
    box = io.box_to_world(v.dims, v.spacing, "file", v.origin, v.axes)
    centre = np.linalg.solve(box, [0, 0, 0, 1])[:3]      # cube coordinates of world (0, 0, 0)
    x, y, z = np.floor((centre + 1) / 2 * np.array(v.dims)).astype(int)
    assert (x, y, z) == (98, 134, 72)
    assert v.data[z - 5:z + 6, y - 5:y + 6, x - 5:x + 6].mean() > 120      # tissue around it
    assert v.data[:, :, [0, -1]].max() == 0 and v.data[:, [0, -1], :].max() == 0   # air at x, y borders
    with pytest.raises(ValueError, match="dataset = 'bonsai' is not known"):
        datasets.path("bonsai")


def test_mni152_scene_places_the_box_by_the_affine():
    scene = mi.load_file(os.path.join(SCENES, "mni152.xml"), res="16")
    box = cube_to_world(scene.shapes()[0])
    # anchor "file" then scale(0.01): the box's corners are the outer voxel faces in cm·0.01.
    lo = (np.array([-98.0, -134.0, -72.0]) - 0.5) * 0.01
    hi = lo + np.array([197, 233, 189]) * 0.01
    np.testing.assert_allclose(box @ [-1, -1, -1, 1], [*lo, 1], atol=1e-6)
    np.testing.assert_allclose(box @ [1, 1, 1, 1], [*hi, 1], atol=1e-6)
