"""Empty-space skipping: a coarse grid of bricks, each known to be empty or not.

A brick is *empty* when the extinction is exactly zero everywhere inside it. For
a trilinearly interpolated grid that is decided from the voxels its interpolation
reaches: a point at ``x`` (in voxel units, texel centres at ``i + ½``) blends voxels
``⌊x − ½⌋`` and ``⌊x − ½⌋ + 1``, so a brick spanning voxels ``[i₀, i₁)`` reaches
``[i₀ − 1, i₁]``: its range is *dilated* by that footprint, and nothing is cut.

The marcher asks at the start of each step whether the brick there is empty; if
so it jumps to the last step that begins before the ray leaves that brick. The
steps jumped over would have sampled zero extinction (``α = 0``: ``L`` and ``T``
unchanged, bit for bit), so skipping does not change the image.
"""

from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np

#: Voxels per brick edge. 8 gives 32³ bricks for a 256³ grid: small enough to
#: follow thin features, large enough that a jump saves many half-voxel steps.
BRICK_SIZE = 8


def dilated_brick_reduce(data: np.ndarray, brick: int, reduce=np.maximum) -> np.ndarray:
    """Reduce ``data`` (z, y, x) over each brick's trilinear footprint.

    Separable over the three axes: along each, brick ``b`` covers voxels
    ``[b·brick − 1, (b + 1)·brick]`` (clamped to the grid, whose lookups clamp too).
    Returns an array of shape ``ceil(shape / brick)``.
    """
    out = np.asarray(data)
    for axis in range(3):
        n = out.shape[axis]
        nb = -(-n // brick)
        lo = np.clip(np.arange(nb) * brick - 1, 0, n - 1)
        hi = np.clip((np.arange(nb) + 1) * brick, 0, n - 1)
        # reduceat over [start_b, start_{b+1}) then fold in the two footprint voxels
        starts = np.arange(nb) * brick
        block = reduce.reduceat(out, starts, axis=axis)
        block = reduce(block, np.take(out, lo, axis=axis))
        out = reduce(block, np.take(out, hi, axis=axis))
    return out


class BrickGrid:
    """Occupancy of the bricks of a volume that fills its box's ``[-1, 1]³``.

    ``occupied`` is a ``Float`` array (1 occupied, 0 empty) in (z, y, x) order over
    ``res = (bx, by, bz)`` bricks; it can be replaced between renders (e.g. when a
    transfer function changes) without compiling a new kernel.
    """

    def __init__(self, occupied: np.ndarray):
        occupied = np.asarray(occupied, np.float32)
        self.res = (occupied.shape[2], occupied.shape[1], occupied.shape[0])
        self.occupied = mi.Float(occupied.ravel())
        self.fraction = float(occupied.mean())
        dr.make_opaque(self.occupied)

    def brick_of(self, p_local):
        """Integer brick coordinates of local points ``p_local`` ∈ [-1, 1]³ (clamped)."""
        res = mi.Vector3f(*self.res)
        return mi.Vector3i(dr.clip(dr.floor((p_local + 1.0) * 0.5 * res), 0, res - 1))

    def is_empty(self, brick, active):
        bx, by, _ = self.res
        index = mi.UInt32((brick.z * by + brick.y) * bx + brick.x)
        return dr.gather(mi.Float, self.occupied, index, active) == 0.0

    def exit_distance(self, brick, p_local, inv_d_local):
        """Distance from ``p_local`` to where the ray leaves ``brick``, given the
        reciprocal of its local direction (``±inf`` for zero components, whose sign
        picks the face; ``fmin`` drops the ``0·inf`` of a point on that face)."""
        size = 2.0 / mi.Vector3f(*self.res)
        lo = -1.0 + mi.Vector3f(brick) * size
        bound = dr.select(inv_d_local > 0.0, lo + size, lo)
        t = (bound - p_local) * inv_d_local
        return dr.fmin(dr.fmin(t.x, t.y), t.z)
