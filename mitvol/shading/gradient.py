"""The gradient of a volume's field at world points, for shading normals.

* Volumes with an analytic gradient (mitvol's implicit volumes, which say so with
  ``analytic_gradient = True``) give it through ``eval_gradient``.
* For grids, Mitsuba 3.9's ``gridvolume`` does not implement ``eval_gradient``
  ("not implemented"), so the gradient is taken by central differences of
  ``eval_1`` along the world axes, with a half-width ``h`` of half a voxel: the
  stencil spans one voxel, over which the difference of the trilinear interpolant
  is the linear interpolation of neighbouring cells' slopes, continuous across cell
  faces. Measured on a 32³ sampled ball (normals in its falloff band against the
  analytic ones): mean angle error 0.12° (99th percentile 1.5°) with ``h`` half a
  voxel, 0.22° (2.1°) with a whole voxel, 1.8° (3.9°) for the exact gradient of the
  trilinear interpolant (Dr.Jit AD through the lookup), which jumps at every cell
  face. It costs six lookups per sample.
* For a grid whose placement the medium knows (it fills its box), the same
  differences along the grid's own axes come from the 27 voxels around the point,
  gathered once (:func:`grid_gradient`), chained to world axes.
"""

from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np

from ..gathers import unmasked


def has_analytic_gradient(volume) -> bool:
    """Whether ``volume.eval_gradient`` is implemented exactly (mitvol's implicit volumes)."""
    return bool(getattr(volume, "analytic_gradient", False))


def half_voxel(volume) -> mi.ScalarVector3f:
    """Per world axis, half the extent of a voxel: half of the volume's world bounding
    box divided by its resolution (for a grid rotated in the world this is an upper
    bound of the voxel's extent along the axis; any value of that order serves)."""
    bb = volume.bbox()
    extent = np.array(bb.max - bb.min, np.float64).ravel()
    res = np.array(volume.resolution(), np.float64).ravel()
    h = 0.5 * extent / np.maximum(res, 1.0)
    h = np.where(h > 0.0, h, max(float(h.max()), 1e-6))
    return mi.ScalarVector3f(h.astype(np.float32))


def _lookup_offset(volume, p, axis, offset, active):
    """``v(p + offset·e_axis)``, ``offset`` in world units."""
    e = [0.0, 0.0, 0.0]
    e[axis] = offset
    it = dr.zeros(mi.Interaction3f)
    it.p = p + mi.Vector3f(e)
    return volume.eval_1(it, active)


def central_difference_gradient(volume, p, h, active=True):
    """``∇v(p)`` by central differences along the world axes:
    ``(v(p + h_i e_i) - v(p - h_i e_i)) / (2 h_i)``, ``h`` per axis (world units)."""
    return mi.Vector3f([(_lookup_offset(volume, p, i, float(h[i]), active)
                         - _lookup_offset(volume, p, i, -float(h[i]), active)) * (0.5 / float(h[i]))
                        for i in range(3)])


def forward_difference_gradient(volume, p, v, h, active=True):
    """``∇v(p)`` by forward differences from the value ``v = v(p)`` already looked up:
    ``(v(p + h_i e_i) - v) / h_i``. Three lookups instead of six, first order in ``h``."""
    return mi.Vector3f([(_lookup_offset(volume, p, i, float(h[i]), active) - v) * (1.0 / float(h[i]))
                        for i in range(3)])


def gradient(volume, p, active=True, h=None, scheme="central", value=None):
    """``∇v(p)`` in world units: analytic where the volume has it, else central
    differences with half-width ``h`` (default :func:`half_voxel`), or with
    ``scheme="forward"`` forward differences from ``value = v(p)``."""
    if has_analytic_gradient(volume):
        it = dr.zeros(mi.Interaction3f)
        it.p = p
        return mi.Vector3f(volume.eval_gradient(it, active)[1])
    h = half_voxel(volume) if h is None else h
    if scheme == "forward":
        return forward_difference_gradient(volume, p, value, h, active)
    return central_difference_gradient(volume, p, h, active)


# ---------------------------------------------------------------------- from the voxels, once


def index_weights(s):
    """Per grid axis, the weights over the three voxel columns ``j, j+1, j+2``
    (``j = ⌊s - ½⌋``, texel centres at integers) of the trilinear interpolant's value at
    ``s`` and of its central difference over one voxel, ``v(s + ½) - v(s - ½)``.

    The difference samples ``s ∓ ½`` fall in cells ``j`` and ``j + 1`` at the same
    fraction ``g = s - ½ - j``: ``(g - 1, 1 - 2g, g)``. The value's cell ``⌊s⌋`` is
    ``j`` or ``j + 1``: ``(1 - f, f, 0)`` or ``(0, 1 - f, f)``, ``f = s - ⌊s⌋``.
    Returns ``(j, value weights, difference weights)``."""
    j = dr.floor(s - 0.5)
    g = s - 0.5 - j
    cell = dr.floor(s)
    f = s - cell
    low = cell == j
    value = [dr.select(low, 1.0 - f, 0.0), dr.select(low, f, 1.0 - f), dr.select(low, 0.0, f)]
    return j, value, [g - 1.0, 1.0 - 2.0 * g, g]


def grid_gradient(data, resolution, to_index, p, active=True):
    """``∇v(p)`` in world units from the 27 voxels around ``p``: the central difference
    over one voxel along each grid axis (the same stencil as
    :func:`central_difference_gradient` with ``h`` half a voxel, there along the world
    axes), chained to world axes, ``∇_w v = Aᵀ ∇_s v``.

    ``data``: the grid's voxels (a flat ``Float``, x fastest, one channel);
    ``resolution``: ``(nx, ny, nz)``; ``to_index``: a ``Matrix4f`` from world points to
    voxel coordinates ``s`` (texel centres at integers), ``A`` its linear part. Voxel
    indices are clamped to the grid, as the texture's lookups clamp. The three
    differences and the value share their voxels: 27 gathers where six lookups take
    48, and one change of frame instead of six."""
    s = [dr.fma(to_index[i][0], p.x, dr.fma(to_index[i][1], p.y, dr.fma(to_index[i][2], p.z, to_index[i][3])))
         for i in range(3)]
    columns, V, D = [], [], []
    for axis, n in enumerate(resolution):
        j, v_w, d_w = index_weights(s[axis])
        j = mi.Int32(j)
        columns.append([mi.UInt32(dr.clip(j + k, 0, n - 1)) for k in range(3)])
        V.append(v_w)
        D.append(d_w)
    nx, ny = resolution[0], resolution[1]
    # Contract x, then y, then z: value weights along the axes not differenced.
    by_zy_v, by_zy_d = {}, {}
    with unmasked(active, data) as mask:            # indices clamped above: no mask (primal only)
        for z in range(3):
            for y in range(3):
                row = (columns[2][z] * ny + columns[1][y]) * nx
                c = [dr.gather(mi.Float, data, row + columns[0][x], mask) for x in range(3)]
                by_zy_v[z, y] = dr.fma(V[0][0], c[0], dr.fma(V[0][1], c[1], V[0][2] * c[2]))
                by_zy_d[z, y] = dr.fma(D[0][0], c[0], dr.fma(D[0][1], c[1], D[0][2] * c[2]))

    def along_y(w, rows, z):
        return dr.fma(w[0], rows[z, 0], dr.fma(w[1], rows[z, 1], w[2] * rows[z, 2]))

    def along_z(w, cols):
        return dr.fma(w[0], cols[0], dr.fma(w[1], cols[1], w[2] * cols[2]))

    vv = [along_y(V[1], by_zy_v, z) for z in range(3)]
    dv = [along_y(V[1], by_zy_d, z) for z in range(3)]
    vd = [along_y(D[1], by_zy_v, z) for z in range(3)]
    g_s = (along_z(V[2], dv), along_z(V[2], vd), along_z(D[2], vv))
    return mi.Vector3f([to_index[0][k] * g_s[0] + to_index[1][k] * g_s[1] + to_index[2][k] * g_s[2]
                        for k in range(3)])
