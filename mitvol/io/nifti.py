"""NIfTI-1/2 volumes (``.nii``, ``.nii.gz``), through nibabel (an optional dependency).

Install with ``pip install mitvol[datasets]`` (nibabel; nilearn adds the MNI152 scan
of :mod:`mitvol.datasets`). NIfTI indexes voxels ``[i, j, k]`` with i fastest on
disk, like mitvol's file index ``(x, y, z)``; nibabel's array ``[i, j, k]`` is
transposed to mitvol's ``data[z, y, x]``. The header becomes:

================  =======================================================================
NIfTI             becomes
================  =======================================================================
dim               dims ``(X, Y, Z)``; a 4-D file with one volume is read as 3-D
datatype          the dtype (after the ``scl_slope``/``scl_inter`` scaling, if any)
affine (q/sform)  spacing = the length of each column, axes = their directions,
                  origin = the world position of voxel (0, 0, 0)'s centre, in RAS
                  (mitvol's world frame, and NIfTI's): the sform if ``sform_code`` > 0,
                  else the qform if ``qform_code`` > 0 (nibabel's choice); neither:
                  spacing from ``pixdim``, no origin or axes
================  =======================================================================

Options: none.
"""

from __future__ import annotations

import numpy as np

from .files import atomic_write, require_file
from .volume_data import VolumeData, VolumeInfo, dtype_name

EXTENSIONS = (".nii.gz", ".nii")


def _nibabel():
    try:
        import nibabel
    except ImportError:
        raise ImportError("reading NIfTI files needs nibabel: pip install 'mitvol[datasets]' "
                          "(or pip install nibabel)") from None
    return nibabel


def _image(path: str):
    nib = _nibabel()
    try:
        img = nib.load(path)
    except Exception as e:      # nibabel raises its own hierarchy and plain OSErrors
        raise ValueError(f"{path}: not a readable NIfTI file: {e}") from None
    shape = img.shape
    if len(shape) == 4 and shape[3] == 1:
        shape = shape[:3]
    if len(shape) != 3:
        raise ValueError(f"{path}: NIfTI image of shape {img.shape}: expected a 3-D volume "
                         "(or 4-D with a single volume)")
    return img, shape


def _placement(img):
    """``(spacing, origin, axes)`` in mitvol's RAS world (NIfTI's own frame).

    The transform is nibabel's choice (``img.affine``): the sform when its code is
    set, else the qform when its code is set. ITK (and so 3D Slicer) makes the same
    choice, except that it may take the qform when both are set, differ, and the
    sform's code is not "scanner" (1), or the sform is sheared. With neither code
    set the file has no world placement: nibabel would invent an Analyze-style
    one (x mirrored, centred) and ITK another (identity at 0), so mitvol takes only
    the voxel size from ``pixdim`` and leaves origin and axes unset (``anchor =
    'file'`` is then refused, saying so).
    """
    header = img.header
    codes = [int(header.get(k, 0)) for k in ("sform_code", "qform_code")] \
        if "sform_code" in header else [1]          # NIfTI only: Analyze has no codes
    if not any(codes):
        zooms = tuple(float(z) for z in header.get_zooms()[:3])
        return zooms, None, None
    affine = np.asarray(img.affine, np.float64)
    columns = affine[:3, :3]
    spacing = np.linalg.norm(columns, axis=0)
    return tuple(spacing), tuple(affine[:3, 3]), columns / spacing


def read_info(path) -> VolumeInfo:
    path = require_file(path)
    img, shape = _image(path)
    spacing, origin, axes = _placement(img)
    dtype = img.get_data_dtype() if img.dataobj.slope == 1 and img.dataobj.inter == 0 \
        else np.dtype(np.float64)
    try:
        name = dtype_name(dtype)
    except ValueError as e:
        raise ValueError(f"{path}: {e}") from None
    return VolumeInfo(shape, name, 1, spacing, origin, axes, source=path)


def read(path, progress=None) -> VolumeData:
    info = read_info(path)
    img, shape = _image(info.source)
    try:
        data = np.asanyarray(img.dataobj).reshape(shape)
    except Exception as e:      # a truncated .nii.gz fails while decompressing
        raise ValueError(f"{info.source}: NIfTI data could not be read (truncated or corrupt): {e}") from None
    data = np.ascontiguousarray(data.transpose(2, 1, 0))
    data = data.astype(data.dtype.newbyteorder("="), copy=False)
    if progress is not None:
        progress(data.nbytes)
    return VolumeData(data, info.spacing, info.origin, info.axes, source=info.source)


def write(path, volume: VolumeData, progress=None) -> None:
    """Write a single-channel ``volume`` as NIfTI-1 with its spacing, axes and origin
    in the affine (sform and qform)."""
    nib = _nibabel()
    if volume.channels != 1:
        raise ValueError(f"{path}: mitvol writes single-channel NIfTI files only, got {volume.channels} channels")
    affine = np.eye(4)
    axes = np.eye(3) if volume.axes is None else volume.axes
    affine[:3, :3] = axes * np.asarray(volume.spacing)
    affine[:3, 3] = (0.0, 0.0, 0.0) if volume.origin is None else volume.origin
    img = nib.Nifti1Image(np.ascontiguousarray(volume.data.transpose(2, 1, 0)), affine)
    img.set_qform(affine, code=1)
    img.set_sform(affine, code=1)
    with atomic_write(path) as tmp:
        nib.save(img, tmp)
    if progress is not None:
        progress(volume.data.nbytes)
