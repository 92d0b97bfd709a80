"""DICOM test series written by pydicom, and where their voxels are, from their tags.

The truth the DICOM tests compare mitvol against: every file here is built by
pydicom from explicit tags, and every expected world position is computed in float64
from those same tags (``ImagePositionPatient + i·Δc·row + j·Δr·column``, LPS, then x and
y negated for RAS), independently of mitvol's reader and of its placement code.
"""

from __future__ import annotations

import os

import numpy as np
from pydicom import uid
from pydicom.dataset import Dataset, FileMetaDataset
from pydicom.sequence import Sequence

LPS_TO_RAS = np.diag([-1.0, -1.0, 1.0])

#: Slice orientations in LPS: (row direction, column direction); the normal is their cross.
AXIAL = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0))
CORONAL = ((1.0, 0.0, 0.0), (0.0, 0.0, -1.0))
SAGITTAL = ((0.0, 1.0, 0.0), (0.0, 0.0, -1.0))


def oblique(a=0.35, b=-0.5, c=0.2):
    """An oblique orientation: the axial one rotated about z, x and y."""
    def rot(axis, angle):
        k = np.array(axis, float)
        K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
        return np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K
    r = rot((0, 0, 1), a) @ rot((1, 0, 0), b) @ rot((0, 1, 0), c)
    return tuple(r[:, 0]), tuple(r[:, 1])


def ds_string(x: float) -> str:
    """``x`` as a DICOM decimal string: the most digits that 16 characters hold."""
    for digits in range(17, 0, -1):
        text = f"{float(x):.{digits}g}"
        if len(text) <= 16:
            return text
    raise ValueError(f"{x} does not fit a decimal string")


def decimal(values):
    return [ds_string(v) for v in values]


def ct_dataset(sop_class):
    """A CT dataset of ``sop_class`` with its file meta (explicit VR little endian) and a
    new SOPInstanceUID."""
    meta = FileMetaDataset()
    meta.MediaStorageSOPClassUID = sop_class
    sop = uid.generate_uid()
    meta.MediaStorageSOPInstanceUID = sop
    meta.TransferSyntaxUID = uid.ExplicitVRLittleEndian
    ds = Dataset()
    ds.file_meta = meta
    ds.SOPClassUID = sop_class
    ds.SOPInstanceUID = sop
    ds.Modality = "CT"
    return ds


def image_dataset(stored, *, series, study, position, orientation, pixel_spacing=(0.8, 0.6),
                  slope=1.0, intercept=-1024.0, bits_stored=12, signed=False, bits=16,
                  instance=1, description="test series", number=1, thickness=9.0):
    """One CT image: ``stored`` (rows, columns) are its stored pixel values."""
    stored = np.asarray(stored)
    ds = ct_dataset(uid.CTImageStorage)
    ds.PatientName = "Test^Tree"
    ds.PatientID = "T1"
    ds.StudyInstanceUID = study
    ds.SeriesInstanceUID = series
    ds.FrameOfReferenceUID = uid.generate_uid()
    ds.SeriesDescription = description
    ds.SeriesNumber = number
    ds.InstanceNumber = instance
    ds.ImagePositionPatient = decimal(position)
    ds.ImageOrientationPatient = decimal(np.r_[orientation[0], orientation[1]])
    ds.PixelSpacing = decimal(pixel_spacing)
    ds.SliceThickness = ds_string(thickness)         # deliberately not the spacing: never read for it
    ds.Rows, ds.Columns = stored.shape
    ds.SamplesPerPixel = 1
    ds.PhotometricInterpretation = "MONOCHROME2"
    ds.BitsAllocated = bits
    ds.BitsStored = bits_stored
    ds.HighBit = bits_stored - 1
    ds.PixelRepresentation = int(signed)
    ds.RescaleSlope = ds_string(slope)
    ds.RescaleIntercept = ds_string(intercept)
    ds.RescaleType = "HU"
    ds.PixelData = stored.astype(f"<{'i' if signed else 'u'}{bits // 8}").tobytes()
    return ds


def save(ds, path, syntax=uid.ExplicitVRLittleEndian):
    """Write ``ds`` in ``syntax`` (pydicom encodes RLE itself and deflates on writing)."""
    if syntax == uid.RLELossless:
        ds.compress(uid.RLELossless, encoding_plugin="pydicom")
    elif syntax != ds.file_meta.TransferSyntaxUID:
        if syntax == uid.ExplicitVRBigEndian and ds.BitsAllocated > 8:
            # pydicom writes the pixel bytes as they are: big-endian ones are ours to make
            kind = f"{'i' if ds.PixelRepresentation else 'u'}{ds.BitsAllocated // 8}"
            ds.PixelData = np.frombuffer(ds.PixelData, "<" + kind).astype(">" + kind).tobytes()
        ds.file_meta.TransferSyntaxUID = syntax
    ds.save_as(path, enforce_file_format=True)


def write_series(folder, stored, *, orientation=AXIAL, origin=(-40.0, 25.0, 110.0), step=None,
                 pixel_spacing=(0.8, 0.6), slice_spacing=1.25, positions=None, seed=0,
                 syntax=uid.ExplicitVRLittleEndian, series=None, description="test series", number=1,
                 **tags):
    """Write ``stored`` (Z, rows, columns) as one file per slice, slice k at
    ``origin + k·step`` (``step`` default: ``slice_spacing`` along the normal) or at
    ``positions[k]``; files named and numbered in a shuffled order, so that neither the
    names nor ``InstanceNumber`` follow the positions. Returns the slices' positions
    (LPS, in slice order) and the file paths (in slice order)."""
    os.makedirs(folder, exist_ok=True)
    row, col = (np.asarray(v, float) for v in orientation)
    normal = np.cross(row, col)
    if positions is None:
        step = slice_spacing * normal if step is None else np.asarray(step, float)
        positions = [np.asarray(origin, float) + k * step for k in range(len(stored))]
    rng = np.random.default_rng(seed)
    names = rng.permutation(len(stored))
    numbers = rng.permutation(len(stored)) + 1
    series = series or uid.generate_uid()
    study = tags.pop("study", None) or uid.generate_uid()
    paths = []
    for k, plane in enumerate(stored):
        ds = image_dataset(plane, series=series, study=study, position=positions[k],
                           orientation=(row, col), pixel_spacing=pixel_spacing, instance=int(numbers[k]),
                           description=description, number=number, **tags)
        path = os.path.join(folder, f"IM{names[k]:04d}")
        save(ds, path, syntax)
        paths.append(path)
    # What the reader gets back from the decimal strings it reads.
    written = [np.array([float(ds_string(v)) for v in p]) for p in positions]
    return written, paths


def world(position, orientation, pixel_spacing, i, j):
    """RAS world position of pixel (column i, row j) of a slice at ``position`` (LPS):
    ``position + i·Δcolumn·row + j·Δrow·column``, DICOM's own formula (PS3.3 C.7.6.2.1.1)."""
    row, col = (np.array([float(ds_string(c)) for c in v]) for v in orientation)
    dr, dc = (float(ds_string(s)) for s in pixel_spacing)
    return LPS_TO_RAS @ (np.asarray(position, float) + i * dc * row + j * dr * col)


def enhanced_ct(stored, positions, orientation, pixel_spacing, *, slope, intercept, order=None,
                frames=None, series=None):
    """An Enhanced CT Image (one multi-frame file): positions per frame, orientation,
    pixel measures and rescale in the shared functional groups; frames stored in
    ``order`` (a permutation of the slices). ``frames`` overrides NumberOfFrames."""
    n = len(stored)
    order = list(range(n)) if order is None else list(order)
    ds = ct_dataset(uid.EnhancedCTImageStorage)
    ds.StudyInstanceUID = uid.generate_uid()
    ds.SeriesInstanceUID = series or uid.generate_uid()
    ds.SeriesDescription = "enhanced"
    ds.SeriesNumber = 3
    ds.NumberOfFrames = n if frames is None else frames
    ds.Rows, ds.Columns = stored.shape[1:]
    ds.SamplesPerPixel = 1
    ds.PhotometricInterpretation = "MONOCHROME2"
    ds.BitsAllocated, ds.BitsStored, ds.HighBit, ds.PixelRepresentation = 16, 12, 11, 0
    shared = Dataset()
    measures = Dataset()
    measures.PixelSpacing = decimal(pixel_spacing)
    measures.SliceThickness = "7"
    shared.PixelMeasuresSequence = Sequence([measures])
    plane = Dataset()
    plane.ImageOrientationPatient = decimal(np.r_[orientation[0], orientation[1]])
    shared.PlaneOrientationSequence = Sequence([plane])
    values = Dataset()
    values.RescaleSlope, values.RescaleIntercept, values.RescaleType = ds_string(slope), ds_string(intercept), "HU"
    shared.PixelValueTransformationSequence = Sequence([values])
    ds.SharedFunctionalGroupsSequence = Sequence([shared])
    per_frame = []
    for k in order:
        item = Dataset()
        pos = Dataset()
        pos.ImagePositionPatient = decimal(positions[k])
        item.PlanePositionSequence = Sequence([pos])
        per_frame.append(item)
    ds.PerFrameFunctionalGroupsSequence = Sequence(per_frame)
    ds.PixelData = np.ascontiguousarray(stored[order]).astype("<u2").tobytes()
    return ds
