"""``mitvol info FILE``: what a volume holds, before choosing a transfer function.

    mitvol info scenes/data/ct_like.nrrd
    mitvol info cells.tif --channel 1 --time 0
    mitvol info scan.ome.zarr --level 2
    mitvol info big.zarr --header-only          # the header only: no voxel is read

Prints one ``key: value`` line each (stable, for people and for scripts): the format,
``dims`` (x × y × z) and channels, ``dtype``, ``spacing`` (and its unit and source,
when the reader knows them: TIFF and Zarr), ``extent``, ``origin`` and ``orientation``
in mitvol's RAS world (the letters of the world direction each index axis points to,
as NIfTI tools print them, and the directions themselves), the Zarr level and chunks,
then from the voxels: ``range`` (smallest and largest finite value; the count of
non-finite voxels), and ``percentiles`` 1, 5, 50, 95 and 99 of the finite values,
numpy's own (``np.percentile``, linear interpolation), per channel when there are
several. Every format :func:`mitvol.io.load` reads works, with the same reader options
as ``mitvol convert`` (``--dims``, ``--spacing``, ``--channel``, ``--level``, ...).
Errors: one line, as for every subcommand.
"""

from __future__ import annotations

import os
import warnings

import numpy as np

from . import format_of, load, load_info
from .convert import add_read_arguments, read_options

#: The percentiles printed (what a window or a transfer function's ramp is set from).
PERCENTILES = (1, 5, 50, 95, 99)


def add_info_parser(sub) -> None:
    p = sub.add_parser("info", help="print a volume's dims, spacing, placement, type, value range and "
                                    "percentiles", description=__doc__.split("\n\n")[0])
    p.add_argument("input", help="volume to describe (.raw, .nrrd, .nhdr, .vol, .npy, .nii, .nii.gz, .tif, "
                                 ".tiff, a .zarr store, a DICOM series)")
    p.add_argument("--from", dest="in_format", help="input format, if the extension does not say")
    add_read_arguments(p)
    p.add_argument("--header-only", action="store_true",
                   help="print what the header says and read no voxel (no range or percentiles)")
    p.set_defaults(func=cmd_info)


def _number(v) -> str:
    return f"{float(v):.10g}"


def _triple(values) -> str:
    return " × ".join(f"{float(v):g}" for v in values)


#: World direction letters of RAS+: the positive and negative end of each world axis.
_LETTERS = (("R", "L"), ("A", "P"), ("S", "I"))


def orientation(axes) -> str:
    """The orientation code of ``axes`` (columns: the RAS directions of the index axes
    x, y, z), e.g. ``"LPS"``: for each index axis, the world end it points to most."""
    m = np.eye(3) if axes is None else np.asarray(axes, np.float64)
    code = ""
    for column in m.T:
        k = int(np.argmax(np.abs(column)))
        code += _LETTERS[k][0 if column[k] > 0 else 1]
    return code


def describe_header(path, fmt: str, info) -> list[str]:
    """The header lines of ``mitvol info`` (see the module's docstring)."""
    x, y, z = info.dims
    lines = [f"file: {path}", f"format: {fmt}",
             f"dims: {x} × {y} × {z} (x × y × z), {info.channels} channel{'s' if info.channels != 1 else ''}",
             f"dtype: {info.dtype_name}"]
    unit = getattr(info, "unit", None)
    spacing = _triple(info.spacing) + (f" {unit}" if unit else "")
    source = getattr(info, "spacing_from", "")
    lines.append(f"spacing: {spacing}" + (f"; from {source}" if source else ""))
    lines.append(f"extent: {_triple(info.extent)}" + (f" {unit}" if unit else ""))
    if info.origin is None:
        lines.append("origin: none in the file")
    else:
        lines.append(f"origin: ({', '.join(_number(o) for o in info.origin)}) in RAS (centre of voxel 0, 0, 0)")
    if info.axes is None:
        lines.append("orientation: RAS (none in the file: index x, y, z along world +x, +y, +z)")
    else:
        dirs = ", ".join(f"{a} → ({', '.join(f'{c:.6g}' for c in col)})" for a, col in zip("xyz", info.axes.T))
        lines.append(f"orientation: {orientation(info.axes)} (index {dirs} in RAS)")
    if hasattr(info, "levels") and hasattr(info, "chunks"):
        lines.append(f"level: {info.level} of {info.levels} (0 the finest)")
        lines.append(f"chunks: {' × '.join(str(c) for c in reversed(info.chunks))} (x × y × z)")
    return lines


def describe_values(data: np.ndarray) -> list[str]:
    """The value lines of ``mitvol info``: range, non-finite count, percentiles."""
    lines = []
    channels = [data] if data.ndim == 3 else [data[..., c] for c in range(data.shape[3])]
    for c, values in enumerate(channels):
        tag = "" if len(channels) == 1 else f" (channel {c})"
        if np.issubdtype(values.dtype, np.floating):
            finite = np.isfinite(values)
            bad = int(values.size - np.count_nonzero(finite))
            values = values[finite] if bad else values
        else:
            bad = 0
        if values.size == 0:
            lines.append(f"range{tag}: no finite voxel ({bad} not finite)")
            continue
        lo, hi = values.min(), values.max()
        lines.append(f"range{tag}: {_number(lo)} to {_number(hi)}"
                     + (f" (finite values; {bad} voxels not finite)" if bad else ""))
        q = np.percentile(values, PERCENTILES)
        lines.append(f"percentiles{tag}: " + ", ".join(f"p{p} = {_number(v)}" for p, v in zip(PERCENTILES, q)))
    return lines


def cmd_info(args) -> int:
    """Errors are one line (``SystemExit`` with the message, as ``mitvol convert``'s:
    exit status 1), naming the file, the value and what was expected."""
    if not os.path.exists(args.input):
        raise SystemExit(f"mitvol info: {args.input}: no such file or folder")
    caught = []
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            fmt = format_of(args.input, args.in_format)
            try:
                options = read_options(args)
            except SystemExit as e:         # convert's own words for a malformed --dims/--spacing
                raise SystemExit(str(e.code).replace("mitvol convert:", "mitvol info:", 1)) from None
            info = load_info(args.input, format=fmt, **options)
            print("\n".join(describe_header(args.input, fmt, info)), flush=True)
            if not args.header_only:
                volume = load(args.input, format=fmt, **options)
                print("\n".join(describe_values(volume.data)))
                metadata = getattr(volume, "metadata", {}) or {}
                if "WindowCenter" in metadata and "WindowWidth" in metadata:
                    # The scanner's own window (DICOM): what the ct-window preset takes
                    print(f"window: centre {_number(metadata['WindowCenter'])}, width "
                          f"{_number(metadata['WindowWidth'])} (from the file)")
    except (ValueError, TypeError, FileNotFoundError, ImportError, MemoryError) as e:
        raise SystemExit(f"mitvol info: {' '.join(str(e).split())}") from None
    finally:
        # The header and the voxels are read apart: each reader warning is said once
        for message in dict.fromkeys(str(w.message) for w in caught):
            warnings.warn(message, stacklevel=1)
    return 0
