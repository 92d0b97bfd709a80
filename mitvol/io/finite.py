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
same field from then on).
"""

from __future__ import annotations

import warnings

import numpy as np


def nonfinite_fill(values: np.ndarray, source: str) -> tuple[float, float] | None:
    """``(low, high)``: the finite range that replaces NaN/−inf and +inf voxels of
    ``values``, or None when every voxel is finite. Warns with the counts."""
    values = np.asarray(values)
    if values.dtype.kind != "f":
        return None                             # integer data is always finite
    # Slab by slab: a mask of the whole volume would cost a byte per voxel
    n_bad = sum(int(np.count_nonzero(~np.isfinite(slab))) for slab in _slabs(values))
    if n_bad == 0:
        return None
    if n_bad == values.size:
        raise ValueError(f"{source}: all {values.size} voxels are NaN or infinite: expected "
                         "at least one finite value")
    finite = values[np.isfinite(values)]
    low, high = float(finite.min()), float(finite.max())
    n_nan = int(np.count_nonzero(np.isnan(values)))
    n_pos = int(np.count_nonzero(values == np.inf))
    warnings.warn(f"{source}: {n_bad} of {values.size} voxels are not finite ({n_nan} NaN, "
                  f"{n_pos} +inf, {n_bad - n_nan - n_pos} -inf): NaN and -inf are read as the "
                  f"smallest finite value {low:.7g}, +inf as the largest {high:.7g}",
                  stacklevel=3)
    return low, high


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
    if fill is None:
        return values
    low, high = fill
    out = np.where(values == np.inf, high, values)
    out[~np.isfinite(out)] = low                # NaN and -inf
    return out.astype(values.dtype, copy=False)


def finite_tensor(tensor, source: str):
    """A Dr.Jit tensor with non-finite voxels replaced (keeping its AD graph), or
    None when every voxel is finite (checked on a view of the data: no copy, and no
    mask of the whole volume, for clean volumes)."""
    import drjit as dr
    import mitsuba as mi

    # A view of the voxels (no copy), checked slab by slab
    fill = nonfinite_fill(dr.detach(tensor).numpy(), source)
    if fill is None:
        return None
    low, high = fill
    x = tensor.array
    clean = dr.select(x == dr.inf, high, dr.select(dr.isfinite(x), x, low))
    return mi.TensorXf(clean, tensor.shape)
