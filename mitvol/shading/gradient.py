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
"""

from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np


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
