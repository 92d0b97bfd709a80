"""A grid volume whose placement is a Dr.Jit value: grids of one shape share a kernel.

Mitsuba's ``gridvolume`` keeps its ``to_world`` as a scalar transform, so a kernel that
looks one up holds its placement as literals: two grids of the same shape at two places
trace two kernels. Sort-last rendering (:mod:`mitvol.dask.sortlast`) renders hundreds of
equal bricks of one volume, each a grid at its own place in the volume's box; with this
volume the placement is an opaque ``mi.Transform4f`` (a kernel input, like the voxels),
so every brick of one shape launches the same march kernel, on any worker.

The lookup is ``gridvolume``'s: the world point mapped to the grid's ``[0, 1]³`` by the
inverse placement, then a trilinear, edge-clamped ``mi.Texture3f`` lookup (Mitsuba's grid
is the same texture). ``mi.traverse`` shows ``data`` as for a ``gridvolume`` (the
classified medium reads and fills it there).
"""

from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np


class PlacedGrid(mi.Volume):
    """``data`` (a ``TensorXf`` ``(Z, Y, X, 1)``) filling the box ``to_world·[0, 1]³``
    (``to_world`` a 4×4 array), looked up as ``gridvolume`` looks up, its placement held
    opaque."""

    #: Its lookups clamp their texel indices as integers (mitvol.gathers may unmask them)
    clamped_lookups = True

    def __init__(self, data: mi.TensorXf, to_world):
        to_world = np.asarray(to_world, np.float64)
        if data.ndim != 4 or data.shape[3] != 1:
            raise ValueError(f"placed grid: data has shape {tuple(data.shape)}: expected (z, y, x, 1)")
        if to_world.shape != (4, 4) or abs(np.linalg.det(to_world[:3, :3])) < 1e-30:
            raise ValueError(f"placed grid: to_world = {to_world.tolist()} is invalid: expected an "
                             "invertible 4×4 transform")
        base = mi.Properties("placedgrid")
        base["to_world"] = mi.ScalarTransform4f(np.ascontiguousarray(to_world, np.float32))
        super().__init__(base)                     # bbox() from the placement
        self.data = data
        self.to_local = mi.Transform4f(np.linalg.inv(to_world).astype(np.float32))
        self._texture()

    def _texture(self):
        # Opaque first: a literal placement would be traced into the kernel
        dr.make_opaque(self.to_local)
        self.texture = mi.Texture3f(self.data, use_accel=False, migrate=False,
                                    filter_mode=dr.FilterMode.Linear, wrap_mode=dr.WrapMode.Clamp)

    def traverse(self, cb):
        cb.put("data", self.data, mi.ParamFlags.NonDifferentiable)

    def parameters_changed(self, keys):
        self._texture()

    def eval_1(self, it: mi.Interaction3f, active: mi.Bool = True) -> mi.Float:
        q = self.to_local @ mi.Point3f(it.p)
        return dr.select(active, self.texture.eval(q, active)[0], 0.0)

    def eval(self, it: mi.Interaction3f, active: mi.Bool = True):
        return mi.UnpolarizedSpectrum(self.eval_1(it, active))

    def max(self) -> float:
        return float(np.max(self.data.numpy()))

    def min(self) -> float:
        return float(np.min(self.data.numpy()))

    def max_per_channel(self):
        return [self.max()]

    def channel_count(self) -> int:
        return 1

    def resolution(self):
        nz, ny, nx = (int(n) for n in self.data.shape[:3])
        return mi.ScalarVector3i(nx, ny, nz)

    def to_string(self):
        return f"PlacedGrid[resolution={list(self.resolution())}]"
