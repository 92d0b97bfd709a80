"""Non-finite voxels: one policy, applied where the data is loaded.

Scans carry NaN where there is no data (outside a scanner's field of view, masked
regions) and simulations write ``±inf`` on overflow. Left in a grid, one NaN
voxel spreads over the eight cells its trilinear footprint reaches, turns pixels
NaN and (through a NaN brick maximum) hides whole bricks from empty-space
skipping. So mitvol replaces them once, before anything else sees the grid:

=========  =====================================================================
voxel      becomes
=========  =====================================================================
NaN        the smallest finite value of the volume ("no data": air in a CT, zero
           extinction in a density grid that reaches zero)
−inf       the smallest finite value
+inf       the largest finite value
=========  =====================================================================

Data ranges (``classified``'s default ``range_min``/``range_max``, ``normalize =
minmax``) are therefore ranges of the finite values. A volume with no finite
voxel at all is refused. The replacement warns once per volume with the counts.

Where it applies: every file mitvol reads (``datavolume``, ``volumebox``,
:func:`mitvol.io.load` followed by :func:`mitvol.io.normalized`),
:func:`mitvol.classified_volume`, the ``classified`` medium's volume (at load and
after ``params.update()``), and Mitsuba grid media under ``raymarch`` (the first
render that sees their data replaces it in place, so that ``volpath`` renders the
same field from then on). Sort-last bricks (:mod:`mitvol.dask.sortlast`) take the
whole volume's fill, found from their :class:`FiniteCounts`.
"""

from __future__ import annotations

import dataclasses
import functools
import operator
import warnings

import numpy as np


@dataclasses.dataclass(frozen=True)
class FiniteCounts:
    """What the policy needs to know of some voxels: how many there are (``size``), how
    many are NaN, +inf and −inf, and their smallest and largest finite values (None when
    none is finite). The counts of disjoint parts merge (``a | b``) into the counts of
    their union, so a volume's fill can be found from its pieces' counts (the bricks of
    sort-last rendering) without the pieces meeting in one process."""

    size: int
    nan: int = 0
    pos: int = 0
    neg: int = 0
    low: float | None = None
    high: float | None = None

    @property
    def bad(self) -> int:
        return self.nan + self.pos + self.neg

    def __or__(self, other: "FiniteCounts") -> "FiniteCounts":
        lows = [v for v in (self.low, other.low) if v is not None]
        highs = [v for v in (self.high, other.high) if v is not None]
        return FiniteCounts(self.size + other.size, self.nan + other.nan, self.pos + other.pos,
                            self.neg + other.neg, min(lows) if lows else None, max(highs) if highs else None)


def merged(counts) -> FiniteCounts:
    """The counts of the union of disjoint parts, from the parts' ``counts`` (one or more)."""
    return functools.reduce(operator.or_, counts)


def finite_counts(values: np.ndarray, dtype=None) -> FiniteCounts:
    """The :class:`FiniteCounts` of ``values`` (any real type; read as ``dtype`` first
    when given, slab by slab: float64 beyond float32's range counts as ±inf in a float32
    grid). Integer data is all finite."""
    values = np.asarray(values)
    counts = FiniteCounts(int(values.size))
    for slab in _slabs(values):
        if dtype is not None:
            with np.errstate(over="ignore"):        # beyond float32: +-inf, counted below
                slab = slab.astype(dtype, copy=False)
        if slab.size == 0:
            continue
        low, high = float(slab.min()), float(slab.max())
        if slab.dtype.kind != "f" or (np.isfinite(low) and np.isfinite(high)):
            # min and max propagate NaN and reach ±inf: both finite means every voxel
            # is, in two passes instead of six (the common case: clean data)
            counts = counts | FiniteCounts(0, low=low, high=high)
            continue
        finite = np.isfinite(slab)
        n_finite = int(np.count_nonzero(finite))
        n_nan = int(np.count_nonzero(np.isnan(slab)))
        n_pos = int(np.count_nonzero(slab == np.inf))
        part = FiniteCounts(0, n_nan, n_pos, slab.size - n_finite - n_nan - n_pos)
        if n_finite:
            kept = slab[finite]
            part = dataclasses.replace(part, low=float(kept.min()), high=float(kept.max()))
        counts = counts | part
    return counts


def counts_fill(counts: FiniteCounts, source: str, stacklevel: int = 2) -> tuple[float, float] | None:
    """``(low, high)``: the finite range that replaces NaN/−inf and +inf voxels of the
    voxels ``counts`` describes, or None when every voxel is finite. Warns with the
    counts; refuses voxels none of which is finite."""
    if counts.bad == 0:
        return None
    if counts.bad == counts.size:
        raise ValueError(f"{source}: all {counts.size} voxels are NaN or infinite: expected "
                         "at least one finite value")
    warnings.warn(f"{source}: {counts.bad} of {counts.size} voxels are not finite ({counts.nan} NaN, "
                  f"{counts.pos} +inf, {counts.neg} -inf): NaN and -inf are read as the "
                  f"smallest finite value {counts.low:.7g}, +inf as the largest {counts.high:.7g}",
                  stacklevel=stacklevel + 1)
    return counts.low, counts.high


def nonfinite_fill(values: np.ndarray, source: str) -> tuple[float, float] | None:
    """``(low, high)``: the finite range that replaces NaN/−inf and +inf voxels of
    ``values``, or None when every voxel is finite. Warns with the counts."""
    values = np.asarray(values)
    if values.dtype.kind != "f":
        return None                             # integer data is always finite
    # Slab by slab: a mask of the whole volume would cost a byte per voxel
    return counts_fill(finite_counts(values), source, stacklevel=3)


def _slabs(values: np.ndarray, voxels: int = 1 << 22):
    """``values`` in pieces of about ``voxels`` elements along its first axis (views)."""
    flat = values.reshape(values.shape[0], -1) if values.ndim > 1 else values.reshape(-1, 1)
    step = max(1, voxels // max(flat.shape[1], 1))
    for i in range(0, flat.shape[0], step):
        yield flat[i:i + step]


def finite_voxels(values: np.ndarray, source: str) -> np.ndarray:
    """``values`` with non-finite voxels replaced by the policy above (the array
    itself when every voxel is finite: no copy for clean data)."""
    fill = nonfinite_fill(values, source)
    return values if fill is None else filled(values, fill)


def filled(values: np.ndarray, fill: tuple[float, float]) -> np.ndarray:
    """``values`` with NaN and −inf replaced by ``fill``'s low, +inf by its high (a
    copy; the fill found for a whole volume, applied to any part of it)."""
    low, high = fill
    out = np.where(values == np.inf, high, values)
    out[~np.isfinite(out)] = low                # NaN and -inf
    return out.astype(values.dtype, copy=False)


def finite_tensor(tensor, source: str, counts: FiniteCounts | None = None):
    """A Dr.Jit tensor with non-finite voxels replaced (keeping its AD graph), or
    None when every voxel is finite (checked on a view of the data: no copy, and no
    mask of the whole volume, for clean volumes). ``counts``: the tensor's own
    :class:`FiniteCounts`, when the caller has counted them already."""
    import drjit as dr
    import mitsuba as mi

    # A view of the voxels (no copy), checked slab by slab
    if counts is None:
        counts = finite_counts(dr.detach(tensor).numpy())
    fill = counts_fill(counts, source, stacklevel=2)
    if fill is None:
        return None
    low, high = fill
    x = tensor.array
    clean = dr.select(x == dr.inf, high, dr.select(dr.isfinite(x), x, low))
    return mi.TensorXf(clean, tensor.shape)
