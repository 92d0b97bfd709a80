"""mitvol's world convention (RAS+, NIfTI's frame): every format is converted into it.

A scan must land in the same place whatever file it comes in: the MNI152 template
as its NIfTI and as the LPS NRRD that ITK or 3D Slicer would write of it (same
voxels, x and y of the directions and origin negated) give the same box, the same
world position for every voxel and the same image.
"""

from __future__ import annotations

import mitsuba as mi
import nibabel as nib
import nrrd as pynrrd
import numpy as np
import pytest

from mitvol import datasets, io
from mitvol.io import placement

LPS = np.diag([-1.0, -1.0, 1.0])        # RAS ↔ LPS: x and y negated, its own inverse
LAS = np.diag([-1.0, 1.0, 1.0])


def write_nrrd(path, ijk, space, directions, origin, encoding="raw"):
    """pynrrd's own writer, as a third-party tool writes: ``ijk`` in file index order
    ``[i, j, k]``, ``directions`` rows the index axes' vectors in ``space``."""
    header = {"encoding": encoding, "space directions": np.asarray(directions, float),
              "space origin": np.asarray(origin, float)}
    if space is not None:
        header["space"] = space
    else:
        header["space dimension"] = 3
    pynrrd.write(str(path), ijk, header, index_order="F")


def placed(v, anchor="file"):
    return io.box_to_world(v.dims, v.spacing, anchor, v.origin, v.axes)


@pytest.fixture(scope="module")
def mni_pair(tmp_path_factory):
    """The MNI152 template as read from its NIfTI and from an ITK-style LPS NRRD."""
    nifti_path = datasets.path("mni152_t1")
    img = nib.load(nifti_path)
    affine = np.asarray(img.affine, float)
    path = tmp_path_factory.mktemp("mni") / "mni152_lps.nrrd"
    # What ITK writes for this image: the voxels unchanged, the RAS affine in LPS.
    write_nrrd(path, np.asarray(img.dataobj), "left-posterior-superior",
               (LPS @ affine[:3, :3]).T, LPS @ affine[:3, 3])
    return io.load(nifti_path), io.load(path), affine


def test_mni152_as_lps_nrrd_is_placed_like_its_nifti(mni_pair):
    nifti, nrrd, affine = mni_pair
    np.testing.assert_array_equal(nrrd.data, nifti.data)
    assert nrrd.spacing == nifti.spacing
    np.testing.assert_allclose(nrrd.origin, nifti.origin, atol=1e-12)
    np.testing.assert_allclose(nrrd.axes, nifti.axes, atol=1e-12)
    for anchor in ("file", "center", "corner"):
        np.testing.assert_allclose(placed(nrrd, anchor), placed(nifti, anchor), atol=1e-12)
    # Every voxel where the NIfTI affine (the RAS truth) puts it: corners and inside.
    box = placed(nrrd)
    for ijk in [(0, 0, 0), (196, 0, 0), (0, 232, 0), (0, 0, 188), (196, 232, 188), (98, 134, 72), (10, 200, 50)]:
        np.testing.assert_allclose(io.voxel_center(box, nrrd.dims, ijk), (affine @ [*ijk, 1.0])[:3], atol=1e-9)
    # The anterior commissure at the world origin, in tissue, in both.
    assert np.allclose(io.voxel_center(box, nrrd.dims, (98, 134, 72)), 0.0)


def render(volume, anchor, res=32):
    scene = mi.load_dict({
        "type": "scene",
        "integrator": {"type": "raymarch", "jitter": False},
        "sensor": {"type": "perspective", "fov": 30.0,
                   "to_world": mi.ScalarTransform4f().look_at(origin=[-3.2, 2.4, 1.6], target=[0, -0.18, 0.1],
                                                                up=[0, 0, 1]),
                   "sampler": {"type": "independent", "sample_count": 1},
                   "film": {"type": "hdrfilm", "width": res, "height": res, "rfilter": {"type": "box"}}},
        "emitter": {"type": "constant", "radiance": {"type": "rgb", "value": 1.0}},
        "head": io.shape_dict(volume, scale=4.0, normalize="dtype", anchor=anchor,
                              to_world=np.diag([0.01, 0.01, 0.01, 1.0])),
    })
    return np.asarray(mi.render(scene))[..., 0]


def test_mni152_nifti_and_lps_nrrd_render_the_same_image(mni_pair):
    nifti, nrrd, _ = mni_pair
    a, b = render(nifti, "file"), render(nrrd, "file")
    # The head is in view (some rays absorbed, some pass beside it): not an empty image.
    assert a.min() < 0.5 and a.max() > 0.99
    np.testing.assert_allclose(b, a, rtol=0, atol=4 * np.finfo(np.float32).eps)


def test_ras_las_and_lps_nrrd_of_one_placement_read_alike(tmp_path):
    # An oblique scan (rotated about z and x, anisotropic) placed at o in RAS, and
    # the same placement written in each named frame, by full name and abbreviation.
    c, s = np.cos(0.3), np.sin(0.3)
    rot = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]) @ np.array([[1, 0, 0], [0, c, s], [0, -s, c]])
    columns = rot * [0.5, 0.75, 2.0]                    # RAS vectors of the index axes
    origin = np.array([-12.0, 30.0, 7.5])
    ijk = np.arange(5 * 4 * 3, dtype=np.int16).reshape(5, 4, 3)
    reads = {}
    for space, frame in [("right-anterior-superior", np.eye(3)), ("RAS", np.eye(3)),
                         ("left-posterior-superior", LPS), ("LPS", LPS),
                         ("left-anterior-superior", LAS), ("LAS", LAS),
                         ("scanner-xyz", np.eye(3)), ("3D-right-handed", np.eye(3)), (None, np.eye(3))]:
        path = tmp_path / f"{space}.nrrd"
        write_nrrd(path, ijk, space, (frame @ columns).T, frame @ origin)
        reads[space] = io.load(path)
    for space, v in reads.items():
        np.testing.assert_allclose(v.spacing, (0.5, 0.75, 2.0), err_msg=space)
        np.testing.assert_allclose(v.origin, origin, atol=1e-12, err_msg=space)
        np.testing.assert_allclose(v.axes, rot, atol=1e-12, err_msg=space)
        np.testing.assert_allclose(placed(v), placed(reads["RAS"]), atol=1e-12, err_msg=space)
    # DICOM's patient frame is LPS too: the map a later DICOM reader would use.
    np.testing.assert_array_equal(placement.space_to_ras("LPS"), LPS)


@pytest.mark.parametrize("space, piece", [
    ("bogus-frame", "'space' is 'bogus-frame', which is not a space mitvol knows: expected right-anterior-superior"),
    ("3D-left-handed", "'space' is '3D-left-handed', a left-handed frame"),
    ("right-anterior-superior-time", "'space' is 'right-anterior-superior-time': expected a 3-D space"),
])
def test_unknown_or_unusable_nrrd_space_is_refused(tmp_path, space, piece):
    path = tmp_path / "s.nrrd"
    dim = 4 if space.endswith("time") else 3
    directions = np.eye(3, dim)
    path.write_bytes(b"NRRD0004\ntype: uchar\ndimension: 3\nsizes: 2 2 2\nencoding: raw\n"
                     + f"space: {space}\nspace directions: ".encode()
                     + " ".join("(" + ",".join(f"{x:g}" for x in row) + ")" for row in directions).encode()
                     + b"\n\n" + bytes(8))
    for call in (io.load, io.load_info):
        with pytest.raises(ValueError) as e:
            call(path)
        assert str(e.value).startswith(f"{path}: NRRD field ") and piece in str(e.value), str(e.value)


def test_written_nrrd_names_its_space_and_reads_back_in_place(tmp_path):
    # mitvol wrote RAS numbers without a `space`, which ITK and Slicer read as LPS.
    rot = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    v = io.VolumeData(np.arange(24, dtype=np.uint8).reshape(2, 3, 4), (0.5, 1.0, 2.0), (3.0, -4.0, 5.0), rot)
    path = tmp_path / "w.nrrd"
    io.save(path, v)
    _, header = pynrrd.read(str(path))
    assert header["space"] == "left-posterior-superior"
    np.testing.assert_allclose(header["space origin"], LPS @ [3.0, -4.0, 5.0])
    np.testing.assert_allclose(header["space directions"], (LPS @ rot * [0.5, 1.0, 2.0]).T, atol=1e-15)
    back = io.load(path)
    np.testing.assert_allclose(placed(back), placed(v), atol=1e-12)


def test_nifti_transform_choice(tmp_path):
    # sform when its code is set (even if a qform differs), else the qform, else
    # no world placement at all: nibabel's Analyze-style fallback (x mirrored,
    # centred) is nothing the file said, and ITK's fallback is another.
    data = np.zeros((4, 3, 2), np.uint8)
    sform = np.array([[-2.0, 0, 0, 10], [0, 2.0, 0, -6], [0, 0, 3.0, 1], [0, 0, 0, 1]])
    qform = np.array([[2.0, 0, 0, -1], [0, 2.0, 0, -2], [0, 0, 3.0, -3], [0, 0, 0, 1]])
    cases = {"both": (sform, 2, qform, 1), "qform": (None, 0, qform, 1), "neither": (None, 0, None, 0)}
    got = {}
    for name, (s, scode, q, qcode) in cases.items():
        img = nib.Nifti1Image(data, None)
        img.header.set_zooms((2.0, 2.0, 3.0))
        img.set_sform(s, code=scode)
        img.set_qform(q, code=qcode)
        path = tmp_path / f"{name}.nii"
        nib.save(img, path)
        got[name] = io.load(path)
    np.testing.assert_allclose(placed(got["both"]), placed(io.VolumeData(data.transpose(2, 1, 0), (2, 2, 3),
                                                                             (10, -6, 1), np.diag([-1.0, 1, 1]))))
    assert got["qform"].origin == (-1.0, -2.0, -3.0)
    np.testing.assert_allclose(got["qform"].axes, np.eye(3), atol=1e-7)
    v = got["neither"]
    assert v.spacing == (2.0, 2.0, 3.0) and v.origin is None and v.axes is None
    with pytest.raises(ValueError, match="anchor = 'file' needs the file's origin"):
        placed(v)
    np.testing.assert_allclose(placed(v, "center"), np.diag([4.0, 3.0, 3.0, 1.0]))
