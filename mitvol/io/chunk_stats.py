"""Per-chunk statistics of a Zarr array: what sort-last rendering needs of each chunk
before it reads any voxel.

::

    mitvol stats scan.ome.zarr                      # computed here, written into the array's attributes
    mitvol stats scan.ome.zarr --scheduler local:4  # computed by Dask workers (mitvol.dask.stats)

For each chunk of a 3-D ``(z, y, x)`` array, two :class:`~mitvol.io.finite.FiniteCounts`
read as float32 (the grid's type: how many voxels, how many are NaN, +inf and −inf, the
smallest and largest finite values): of the chunk itself, and of the chunk with a
one-voxel halo (clamped at the array's faces: a brick's trilinear footprint). The
chunks' own counts partition the array, so they merge into the volume's (its non-finite
fill); the haloed counts of the chunks a brick's core touches bound the brick's region
(core and halo), exactly for bricks that are whole chunks. So
:class:`mitvol.dask.sortlast.SortLastRenderer` knows every brick's range without reading
a voxel and never reads a brick its transfer function empties.
:func:`mitvol.io.zarr_store.write` (and ``mitvol convert`` to ``.zarr``) writes them;
:func:`write` (``mitvol stats``) adds them to a store written by another tool.

The attribute, in the array's own attributes (``zarr.json`` or ``.zattrs``), under
:data:`KEY`::

    "mitvol_chunk_stats": {"version": 1, "as": "float32", "halo": 1, "shape": [Z, Y, X],
                           "chunks": [cz, cy, cx], "grid": [nz, ny, nx],
                           "core": {"size": [...], "nan": [...], "pos": [...], "neg": [...],
                                    "low": [...], "high": [...]},
                           "haloed": {... the same fields ...}}

one entry per chunk in C order over the chunk grid (``low``/``high`` null where no voxel
is finite). :func:`read` takes them only when the version, ``as``, ``halo``, shape and
chunks are the array's and every list has one entry per chunk; otherwise it says why
(the renderer then reads every brick first, as without statistics). A tool that
rewrites the voxels without rewriting the attribute leaves stale statistics that the
shape and chunks cannot reveal: rerun ``mitvol stats`` after such a change. Arrays with
time or channel axes, or stored in another axis order, have none.
"""

from __future__ import annotations

import itertools

import numpy as np

from .finite import FiniteCounts, finite_counts, merged

#: The attribute's key and format version.
KEY = "mitvol_chunk_stats"
VERSION = 1
#: The halo of the haloed counts: the trilinear footprint (mitvol.dask.sortlast.HALO).
HALO = 1
_FIELDS = ("size", "nan", "pos", "neg", "low", "high")


def chunk_grid(shape, chunks) -> tuple:
    """Chunks along z, y, x."""
    return tuple(-(-int(n) // int(c)) for n, c in zip(shape, chunks))


def chunk_indices(shape, chunks) -> list:
    """Every chunk's index ``(z, y, x)``, in C order over the chunk grid (the attribute's
    order)."""
    return list(itertools.product(*[range(n) for n in chunk_grid(shape, chunks)]))


def chunk_slices(index, shape, chunks, halo: int = 0) -> tuple:
    """The slices ``(z, y, x)`` of chunk ``index``, with ``halo`` voxels around it (clamped)."""
    return tuple(slice(max(i * c - halo, 0), min((i + 1) * c + halo, n)) for i, c, n in zip(index, chunks, shape))


def counts_of(values: np.ndarray) -> FiniteCounts:
    """Counts of some voxels read as float32 (as a brick's grid reads them)."""
    return finite_counts(values, np.float32)


def chunk_counts(read_region, index, shape, chunks) -> tuple[FiniteCounts, FiniteCounts]:
    """``(core, haloed)`` counts of chunk ``index``, from one read of it and its halo
    (``read_region(zyx slices) -> numpy``)."""
    outer = chunk_slices(index, shape, chunks, HALO)
    values = read_region(outer)
    inner = tuple(slice(a.start - o.start, a.stop - o.start)
                  for a, o in zip(chunk_slices(index, shape, chunks), outer))
    return counts_of(values[inner]), counts_of(values)


def _encode_counts(counts: dict, order) -> dict:
    out = {}
    for field in _FIELDS:
        values = [getattr(counts[i], field) for i in order]
        out[field] = [None if v is None else (float(v) if field in ("low", "high") else int(v)) for v in values]
    return out


def encode(shape, chunks, counts: dict) -> dict:
    """The attribute's value for ``counts`` (chunk index ``(z, y, x)`` -> ``(core, haloed)``,
    every chunk)."""
    order = chunk_indices(shape, chunks)
    missing = [i for i in order if i not in counts]
    if missing:
        raise ValueError(f"chunk statistics: {len(missing)} of {len(order)} chunks have no counts "
                         f"(first {missing[0]}): expected every chunk's")
    return {"version": VERSION, "as": "float32", "halo": HALO, "shape": [int(v) for v in shape],
            "chunks": [int(v) for v in chunks], "grid": list(chunk_grid(shape, chunks)),
            "core": _encode_counts({i: c[0] for i, c in counts.items()}, order),
            "haloed": _encode_counts({i: c[1] for i, c in counts.items()}, order)}


def decode(value, shape, chunks) -> tuple[dict | None, str]:
    """``(counts, "")`` (chunk index -> ``(core, haloed)``) from an attribute's ``value``
    that matches an array of ``shape`` and ``chunks``, else ``(None, why)``."""
    if value is None:
        return None, "absent"
    if (not isinstance(value, dict) or value.get("version") != VERSION or value.get("as") != "float32"
            or value.get("halo") != HALO):
        version = value.get("version") if isinstance(value, dict) else None
        return None, f"version {version!r}: expected {VERSION} (as float32, halo {HALO})"
    shape, chunks = [int(v) for v in shape], [int(v) for v in chunks]
    if value.get("shape") != shape or value.get("chunks") != chunks:
        return None, (f"written for shape {value.get('shape')} and chunks {value.get('chunks')}, "
                      f"the array has {shape} and {chunks}")
    order = chunk_indices(shape, chunks)
    n = len(order)
    parts = [value.get("core"), value.get("haloed")]
    if any(not isinstance(p, dict) or not isinstance(p.get(f), list) or len(p[f]) != n
           for p in parts for f in _FIELDS):
        return None, f"expected {n} entries per field, one per chunk"
    counts = {}
    for k, index in enumerate(order):
        counts[index] = tuple(FiniteCounts(*(p[f][k] for f in _FIELDS)) for p in parts)
    return counts, ""


def region_counts(counts: dict, chunks, core_lo, core_hi) -> FiniteCounts:
    """Counts bounding the region of a brick of core voxels ``[core_lo, core_hi)`` (z, y,
    x) and a one-voxel halo: the merged haloed counts of the chunks its core touches
    (every core voxel's neighbours lie in its chunk's halo). Exact for a brick of whole
    chunks; a superset of the region's voxels otherwise."""
    spans = [range(a // c, (b - 1) // c + 1) for a, b, c in zip(core_lo, core_hi, chunks)]
    return merged(counts[index][1] for index in itertools.product(*spans))


def volume_counts(counts: dict) -> FiniteCounts:
    """The whole array's counts (the chunks' own counts partition it)."""
    return merged(core for core, _ in counts.values())


def compute(volume, indices=None) -> dict:
    """Chunk index -> ``(core, haloed)`` for ``indices`` (default every chunk) of a
    :class:`~mitvol.io.zarr_store.ZarrVolume`, read in this process a row of chunks along
    x at a time: the row's chunks and their halo in one read (a chunk read by itself with
    its halo would decode up to 26 neighbours: measured 6× the reads of whole chunks)."""
    shape, chunks = volume.shape, volume.chunks
    indices = chunk_indices(shape, chunks) if indices is None else [tuple(i) for i in indices]
    rows = {}
    for index in indices:
        rows.setdefault(index[:2], []).append(index[2])
    out = {}
    for (z, y), xs in rows.items():
        first = chunk_slices((z, y, min(xs)), shape, chunks, HALO)
        last = chunk_slices((z, y, max(xs)), shape, chunks, HALO)
        box = first[:2] + (slice(first[2].start, last[2].stop),)
        values = volume.read_region(box)

        def read(zyx, values=values, box=box):
            return values[tuple(slice(s.start - b.start, s.stop - b.start) for s, b in zip(zyx, box))]

        for x in xs:
            out[z, y, x] = chunk_counts(read, (z, y, x), shape, chunks)
    return {index: out[index] for index in indices}


def check_spatial(volume, path) -> None:
    """Refuse, in one line, an array that is not three space axes stored (z, y, x):
    statistics are kept per chunk of such arrays only."""
    if not volume.spatial:
        raise ValueError(f"{path}: chunk statistics are for (z, y, x) arrays: the array has axes "
                         f"{volume.axis_roles}: expected three space axes stored z, y, x")


def read(volume) -> tuple[dict | None, str]:
    """The statistics of a :class:`~mitvol.io.zarr_store.ZarrVolume` (``(counts, "")``),
    or ``(None, why)``: absent, of another version, or not matching its shape and chunks."""
    if not volume.spatial:
        return None, "the array has time or channel axes or is not stored (z, y, x)"
    return decode(volume.attrs.get(KEY), volume.shape, volume.chunks)
