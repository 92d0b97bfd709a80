"""How much a reader may allocate: the check made before a header's sizes become an array.

A header is a promise that costs nothing to write: a 200-byte Zarr ``zarr.json`` or
TIFF can claim 10¹² voxels. Readers whose data is compressed or chunked cannot compare
the claim with the file's size (as :func:`mitvol.io.files.check_size` does for raw
data), so they compare it with the machine instead, before ``np.empty``: an array
larger than the physical memory could never be filled, and asking for it would either
fail deep inside numpy or, with overcommit, succeed and be killed later.
"""

from __future__ import annotations

import os

import numpy as np

from .files import describe_bytes


def physical_memory() -> int:
    """This machine's physical memory in bytes (2⁴⁰ where the system does not say)."""
    try:
        return os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):     # not POSIX
        return 1 << 40


def check_allocation(source: str, shape, dtype, hint: str = "", axes: str = "z × y × x") -> int:
    """The bytes of an array of ``shape`` and ``dtype``; refuses, in one line naming
    ``source``, one that cannot fit in this machine's memory. ``hint`` says what to
    do instead (read it brick by brick, pick a resolution level); ``axes`` names the
    axes of ``shape`` in the message."""
    count = 1
    for n in shape:
        count *= int(n)
    nbytes = count * np.dtype(dtype).itemsize
    limit = physical_memory()
    if nbytes > limit:
        dims = "×".join(str(int(n)) for n in shape)
        raise ValueError(f"{source}: {dims} ({axes}) {np.dtype(dtype).name} voxels need {describe_bytes(nbytes)}, "
                         f"more than this machine's memory ({describe_bytes(limit)}): expected an "
                         f"array that fits in memory{hint}")
    return nbytes
