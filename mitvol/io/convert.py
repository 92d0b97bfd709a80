"""``mitvol convert IN OUT``: a volume from one format to another, with a progress bar.

    mitvol convert bonsai_256x256x256_uint8.raw bonsai.vol
    mitvol convert scan.raw scan.nrrd --dims 512x512x300 --dtype int16 --byte-order big \\
        --spacing 0.4,0.4,1.25
    mitvol convert ct.nrrd ct.raw            # OUT named ct_XxYxZ_TYPE.raw unless --keep-name
    mitvol convert ct.nrrd --info            # print what the file holds, write nothing

The formats come from the extensions (``--from``/``--to`` override them). Reading
and writing show one progress bar in bytes (tqdm, on stderr). The output is written
to a temporary file and renamed into place, so a failed or interrupted conversion
leaves no partial file. Placement is kept in mitvol's RAS world: a NIfTI affine
becomes NRRD ``space directions``/``space origin`` in ``space:
left-posterior-superior`` (as ITK and 3D Slicer write), and back. Converting to
``.vol`` stores float32 (exact up to 16-bit
integers; a warning says when values are rounded); converting to ``.raw`` drops the
spacing, and to ``.tif`` the origin and axes, which the command says. ``.zarr`` is
written as a Zarr v3 store with OME-NGFF 0.5 metadata (spacing and origin). A TIFF
hyperstack or an OME-Zarr image with several channels or time points needs
``--channel``/``--time``; ``--level`` picks an OME-Zarr resolution level.
"""

from __future__ import annotations

import os
import sys
import time
import warnings

import numpy as np

from . import format_of, load, load_info, save
from .raw import parse_name, scivis_name


def add_convert_parser(sub) -> None:
    p = sub.add_parser("convert", help="convert a volume between .raw, .nrrd, .vol, .npy, NIfTI, TIFF and Zarr",
                       description=__doc__.split("\n\n")[0])
    p.add_argument("input", help="volume file to read (.raw, .nrrd, .nhdr, .vol, .npy, .nii, .nii.gz, "
                   ".tif, .tiff, a .zarr store), "
                   "or a DICOM series (a folder, a DICOMDIR, a .dcm file)")
    p.add_argument("output", nargs="?", help="volume file to write (.raw, .nrrd, .vol, .npy, .nii, .nii.gz, .tif, .zarr)")
    p.add_argument("--from", dest="in_format", help="input format, if the extension does not say")
    p.add_argument("--to", dest="out_format", help="output format, if the extension does not say")
    add_read_arguments(p)
    p.add_argument("--encoding", choices=("gzip", "raw"), help=".nrrd output encoding (default gzip)")
    p.add_argument("--keep-name", action="store_true",
                   help=".raw output: keep OUT as given instead of naming it NAME_XxYxZ_TYPE.raw")
    p.add_argument("--info", action="store_true", help="print what INPUT holds and write nothing")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_convert)


def add_read_arguments(p) -> None:
    """The reader options on the command line (``mitvol convert``, ``mitvol info``):
    :func:`read_options` turns the given ones into ``io.load`` keywords."""
    p.add_argument("--dims", help=".raw input: XxYxZ (default: from an Open SciVis file name)")
    p.add_argument("--dtype", help=".raw input: voxel type (default: from the file name)")
    p.add_argument("--byte-order", choices=("little", "big"), help=".raw input byte order (default little)")
    p.add_argument("--offset", type=int, help=".raw input: header bytes to skip")
    p.add_argument("--channels", type=int, help=".raw input: values per voxel")
    p.add_argument("--spacing", help=".raw/.npy input: voxel size sx,sy,sz (default 1,1,1); "
                   ".tif/.zarr input: overrides the file's")
    p.add_argument("--series", help="DICOM input: the SeriesInstanceUID or SeriesNumber of one series")
    p.add_argument("--resample", action="store_true",
                   help="DICOM input: resample an irregular or tilted series onto a regular grid")
    p.add_argument("--channel", type=int, help="TIFF/Zarr input: the channel to read (0-based)")
    p.add_argument("--time", type=int, help="TIFF/Zarr input: the time point to read (0-based)")
    p.add_argument("--level", type=int, help="OME-Zarr input: the resolution level (default 0, the finest)")


def _triple(text: str, option: str, cast):
    parts = [t for t in text.replace("x", ",").replace("×", ",").split(",") if t.strip()]
    try:
        values = tuple(cast(t) for t in parts)
    except ValueError:
        values = ()
    if len(values) != 3:
        raise SystemExit(f"mitvol convert: {option} {text!r} is invalid: expected three numbers, "
                         f"e.g. {'256x256x178' if option == '--dims' else '1,1,2'}")
    return values


def read_options(args) -> dict:
    """The reader options given on the command line (only those given)."""
    options = {}
    if args.dims is not None:
        options["dims"] = _triple(args.dims, "--dims", int)
    if args.spacing is not None:
        options["spacing"] = _triple(args.spacing, "--spacing", float)
    for key in ("dtype", "byte_order", "offset", "channels", "series", "channel", "time", "level"):
        if getattr(args, key) is not None:
            options[key] = getattr(args, key)
    if args.resample:
        options["resample"] = True
    return options


def output_path(args, volume) -> str:
    """OUT, renamed to the Open SciVis convention for a .raw that does not follow it,
    so that the written file can be read back without remembering its layout."""
    out = args.output
    if format_of(out, args.out_format) != "raw" or args.keep_name or volume.channels != 1:
        return out
    named = parse_name(out)
    if named is not None:
        return out
    stem = os.path.splitext(out)[0]
    return os.path.join(os.path.dirname(stem), scivis_name(os.path.basename(stem), volume.dims,
                                                               volume.data.dtype))


def _progress_bar(total: int, disable: bool):
    from tqdm import tqdm
    return tqdm(total=total, unit="B", unit_scale=True, unit_divisor=1024, desc="mitvol convert",
                disable=disable, file=sys.stderr, leave=False)


def cmd_convert(args) -> int:
    try:
        fmt_in = format_of(args.input, args.in_format)
        if not args.info:
            if args.output is None:
                raise SystemExit("mitvol convert: OUT is required (or pass --info)")
            fmt_out = format_of(args.output, args.out_format)      # refuse before reading
        options = read_options(args)
        info = load_info(args.input, format=fmt_in, **options)
        if args.info:
            print(f"{args.input}: {fmt_in}, {info.describe()}, extent "
                  f"{' × '.join(f'{e:g}' for e in info.extent)}"
                  + (f", origin ({', '.join(f'{o:g}' for o in info.origin)}) in the RAS world"
                     if info.origin is not None else ""))
            return 0
        nbytes = info.voxel_count * np.dtype(info.dtype_name).itemsize
        t0 = time.perf_counter()
        with _progress_bar(2 * nbytes, args.no_progress or not sys.stderr.isatty()) as bar:
            volume = load(args.input, format=fmt_in, progress=bar.update, **options)
            out = output_path(args, volume)
            write_options = {"encoding": args.encoding} if args.encoding and fmt_out == "nrrd" else {}
            with warnings.catch_warnings(record=True) as caught:
                warnings.simplefilter("always")
                save(out, volume, format=fmt_out, progress=bar.update, **write_options)
    except (ValueError, TypeError, FileNotFoundError) as e:
        raise SystemExit(f"mitvol convert: {e}") from None
    for w in caught:
        print(f"mitvol convert: warning: {w.message}", file=sys.stderr)
    if fmt_out in ("raw", "npy") and volume.spacing != (1.0, 1.0, 1.0):
        sp = ",".join(f"{s:g}" for s in volume.spacing)
        print(f"mitvol convert: note: .{fmt_out} does not store the spacing {sp}: pass it when "
              f"reading {out} (spacing option, or --spacing {sp})", file=sys.stderr)
    if fmt_out == "tiff" and (volume.origin is not None or volume.axes is not None):
        print(f"mitvol convert: note: .tif does not store the origin or axes of {args.input}: "
              f"{out} holds the grid and its spacing only", file=sys.stderr)
    print(f"mitvol convert: {args.input} → {out}: {volume.describe()} in "
          f"{time.perf_counter() - t0:.2f} s")
    return 0
