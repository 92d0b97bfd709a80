"""Loading speed of a DICOM series: 512×512×400 int16 slices read by ``mitvol.io.load``.

Writes the series with pydicom into a temporary folder (one file per slice, explicit VR
little endian, signed 16-bit, ``RescaleIntercept`` −1024, the slices' files and
``InstanceNumber`` shuffled; the CT-like potted tree of
``mitvol.volumes.procedural.ct_like``, nearest-neighbour upsampled), then times, as
medians over ``--runs``:

* ``read_info``: the headers only (dims, spacing, placement, type);
* ``load``: the whole series into an int16 volume in the RAS world (headers, ordering,
  checks, pixels, rescale).

The files were just written, so they are in the page cache: this is the reader's own
cost, not the disk's. Prints the times and the machine (``benchmarks.common.machine``).

    python benchmarks/data/dicom_load.py [--slices 400] [--size 512] [--runs 3]
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
if __package__ in (None, ""):               # run as a script: import the suite as the package it is
    sys.path.insert(0, str(ROOT))

from mitvol.llvm import select_libllvm  # noqa: E402

select_libllvm()

import numpy as np  # noqa: E402
from pydicom import uid  # noqa: E402
from pydicom.dataset import Dataset, FileMetaDataset  # noqa: E402

from benchmarks.common.machine import describe, markdown  # noqa: E402
from mitvol import io  # noqa: E402
from mitvol.volumes.procedural import ct_like  # noqa: E402


def write_series(folder: str, size: int, slices: int) -> np.ndarray:
    """One CT slice file per slice in ``folder``; returns the HU volume written (Z, Y, X)."""
    tree = ct_like(128)
    zi = np.arange(slices) * 128 // slices
    yi = np.arange(size) * 128 // size
    hu = (np.round(tree[zi][:, yi][:, :, yi] * 2000.0) - 1000.0).astype(np.int16)
    rng = np.random.default_rng(0)
    names, numbers = rng.permutation(slices), rng.permutation(slices) + 1
    series, study = uid.generate_uid(), uid.generate_uid()
    for k in range(slices):
        meta = FileMetaDataset()
        meta.MediaStorageSOPClassUID = uid.CTImageStorage
        meta.MediaStorageSOPInstanceUID = sop = uid.generate_uid()
        meta.TransferSyntaxUID = uid.ExplicitVRLittleEndian
        ds = Dataset()
        ds.file_meta = meta
        ds.SOPClassUID, ds.SOPInstanceUID, ds.Modality = uid.CTImageStorage, sop, "CT"
        ds.StudyInstanceUID, ds.SeriesInstanceUID, ds.SeriesNumber = study, series, 1
        ds.InstanceNumber = int(numbers[k])
        ds.ImagePositionPatient = [-128.0, -150.0, -200.0 + 0.625 * k]
        ds.ImageOrientationPatient = [1, 0, 0, 0, 1, 0]
        ds.PixelSpacing = [0.5, 0.5]
        ds.SliceThickness = 0.625
        ds.Rows = ds.Columns = size
        ds.SamplesPerPixel, ds.PhotometricInterpretation = 1, "MONOCHROME2"
        ds.BitsAllocated, ds.BitsStored, ds.HighBit, ds.PixelRepresentation = 16, 16, 15, 1
        ds.RescaleSlope, ds.RescaleIntercept = 1, -1024
        ds.PixelData = (hu[k] + np.int16(1024)).astype("<i2").tobytes()
        ds.save_as(os.path.join(folder, f"{names[k]:05d}"), enforce_file_format=True)
    return hu


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--slices", type=int, default=400)
    ap.add_argument("--size", type=int, default=512, help="rows and columns of a slice")
    ap.add_argument("--runs", type=int, default=3)
    args = ap.parse_args(argv)
    machine = describe()
    with tempfile.TemporaryDirectory(prefix="mitvol-dicom-") as folder:
        t0 = time.perf_counter()
        hu = write_series(folder, args.size, args.slices)
        print(f"wrote {args.slices} slices of {args.size}×{args.size} in {time.perf_counter() - t0:.1f} s "
              f"({hu.nbytes / 2**20:.0f} MiB of int16)", file=sys.stderr)
        info_times, load_times = [], []
        for _ in range(args.runs):
            t0 = time.perf_counter()
            info = io.load_info(folder)
            info_times.append(time.perf_counter() - t0)
            t0 = time.perf_counter()
            volume = io.load(folder)
            load_times.append(time.perf_counter() - t0)
            # The benchmark reads what it wrote: a fast wrong read is no result.
            assert volume.data.dtype == np.int16 and np.array_equal(volume.data, hu)
            del volume
    assert info.dims == (args.size, args.size, args.slices) and info.dtype_name == "int16"
    print(f"{args.size}×{args.size}×{args.slices} int16 DICOM series ({info.describe()}), "
          f"median of {args.runs}: read_info {statistics.median(info_times):.2f} s, "
          f"load {statistics.median(load_times):.2f} s (runs: {', '.join(f'{t:.2f}' for t in load_times)} s)")
    print(markdown(machine))
    return 0


if __name__ == "__main__":
    sys.exit(main())
