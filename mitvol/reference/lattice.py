r"""Mitsuba's ``gridvolume`` interpolant, and its exact restriction to a ray.

The grid interpolant
--------------------
Mitsuba's ``gridvolume`` (a Dr.Jit ``Texture3f``, linear filter, clamp wrap mode)
maps a world point to grid coordinates ``u = to_local · p`` in ``[0, 1]³``; voxel
``i`` of ``n`` sits at ``u = (i + ½)/n`` (texel centres). With ``g = n·u - ½``,
``i₀ = ⌊g⌋`` and ``f = g - i₀``, the value is ``(1-f)·v[clamp(i₀)] + f·v[clamp(i₀+1)]``
per axis (trilinear), indices clamped to ``[0, n-1]``: beyond the outermost texel
centres the field is constant along that axis, also outside ``[0, 1]³``.
The grid's own ``to_world`` maps ``[0, 1]³`` to the world; by default
``box_to_world · translate(-1) · scale(2)`` (the grid fills the box). The march
is restricted to the box either way, as Mitsuba's ``volpath`` is (it leaves the
medium at the null-BSDF boundary).

Lattice pieces
--------------
Along a ray, ``g(t)`` is affine in ``t``; the planes ``g_axis ∈ {0, …, n-1}``
(through texel centres) cut the chord into *lattice pieces*. On each piece the
interpolant is a product of three affine functions of ``t`` per corner: a cubic
polynomial (:func:`_piece_cubics`), so ``τ`` of a grid medium on the piece is its
exact antiderivative (no quadrature).

numpy only: the interpolant is written from the definition above, not from Dr.Jit's
texture code, and checked against Mitsuba's ``gridvolume`` in the tests.
"""

from __future__ import annotations

import numpy as np

from .checks import _affine, _grid
from .polynomials import _polymul


def _grid_frame(grid_to_world, res_xyz):
    """World → lattice coordinates ``g = n·u - ½`` as a 3×4 affine map."""
    inv = np.linalg.inv(_affine(grid_to_world, "grid_to_world"))[:3]
    frame = np.asarray(res_xyz, np.float64)[:, None] * inv
    frame[:, 3] -= 0.5
    return frame


def grid_interpolate(data, grid_to_world, points) -> np.ndarray:
    """Mitsuba ``gridvolume``'s interpolant at world ``points`` (``(..., 3)``).

    ``data`` is ``(Z, Y, X)`` or ``(Z, Y, X, C)``; returns ``(...)`` or ``(..., C)``
    (the shape of the data's channel axis). Trilinear on texel centres, edge-clamped.
    """
    squeeze = np.ndim(data) == 3
    a = _grid(data, "data", channels=range(1, 1 << 16))
    p = np.asarray(points, np.float64)
    lead = p.shape[:-1]
    p = p.reshape(-1, 3)
    res = np.array(a.shape[2::-1])                                   # (nx, ny, nz)
    frame = _grid_frame(grid_to_world, res)
    g = p @ frame[:, :3].T + frame[:, 3]
    i0 = np.floor(g).astype(np.int64)
    f = g - i0
    out = np.zeros((len(p), a.shape[3]))
    for corner in range(8):
        bits = [(corner >> k) & 1 for k in range(3)]
        idx = [np.clip(i0[:, k] + bits[k], 0, res[k] - 1) for k in range(3)]
        w = np.prod([f[:, k] if bits[k] else 1.0 - f[:, k] for k in range(3)], axis=0)
        out += w[:, None] * a[idx[2], idx[1], idx[0]]
    out = out.reshape(*lead, a.shape[3])
    return out[..., 0] if squeeze else out


def _lattice_pieces(o, d, t0, t1, grid_to_world, res):
    """Cut each chord ``[t0, t1]`` at the planes through texel centres.

    Returns ``(ray, ta, tb, g_a, g_d)``: per piece its ray, its ends, and the lattice
    coordinates ``g(t) = g_a + (t - ta)·g_d`` along it.
    """
    frame = _grid_frame(grid_to_world, res)
    g0 = o @ frame[:, :3].T + frame[:, 3]                     # lattice coords at t = 0
    gd = d @ frame[:, :3].T                                   # per unit t
    cuts = [t0[:, None], t1[:, None]]
    for k in range(3):
        ga = g0[:, k] + t0 * gd[:, k]
        gb = g0[:, k] + t1 * gd[:, k]
        lo = np.maximum(np.ceil(np.minimum(ga, gb)), 0.0)
        hi = np.minimum(np.floor(np.maximum(ga, gb)), res[k] - 1.0)
        count = np.where(gd[:, k] != 0.0, np.maximum(hi - lo + 1.0, 0.0), 0.0).astype(np.int64)
        width = int(count.max(initial=0))
        if width == 0:
            continue
        j = np.arange(width)[None, :]
        with np.errstate(divide="ignore", invalid="ignore"):
            t = (lo[:, None] + j - g0[:, k, None]) / gd[:, k, None]
        # Padding and round-off beyond the chord become zero-length pieces at its ends.
        cuts.append(np.clip(np.where(j < count[:, None], t, t1[:, None]), t0[:, None], t1[:, None]))
    cuts = np.sort(np.concatenate(cuts, axis=1), axis=1)
    ta, tb = cuts[:, :-1], cuts[:, 1:]
    ray, col = np.nonzero(tb > ta)
    ta, tb = ta[ray, col], tb[ray, col]
    return ray, ta, tb, g0[ray] + ta[:, None] * gd[ray], gd[ray]


def _piece_cubics(data, ta, tb, ga, gd):
    """The interpolant on each piece as a cubic in ``x ∈ [0, 1]`` (``t = ta + x·h``):
    coefficients ``(P, C, 4)``."""
    res = np.array(data.shape[2::-1])
    h = tb - ta
    gm = ga + 0.5 * h[:, None] * gd                            # the cell is the midpoint's
    cell = np.floor(gm)
    f_a = ga - cell                                           # local coordinate at x = 0
    f_d = h[:, None] * gd                                     # its change over the piece
    i0 = np.clip(cell, 0, res - 1).astype(np.int64)
    i1 = np.clip(cell + 1, 0, res - 1).astype(np.int64)
    # Weights of the lower and upper corner along each axis, linear in x. At clamped
    # cells i0 == i1 and the two weights sum to 1: the factor is constant, as it must be.
    w = [np.stack([np.stack([1.0 - f_a[:, k], -f_d[:, k]], -1), np.stack([f_a[:, k], f_d[:, k]], -1)])
         for k in range(3)]                                   # w[k][corner] : (P, 2)
    idx = [(i0[:, k], i1[:, k]) for k in range(3)]
    s = 0.0
    for cz in (0, 1):
        sz = 0.0
        for cy in (0, 1):
            sy = 0.0
            for cx in (0, 1):
                v = data[idx[2][cz], idx[1][cy], idx[0][cx]]   # (P, C)
                sy = sy + v[:, :, None] * w[0][cx][:, None, :]
            sz = sz + _polymul(sy, w[1][cy][:, None, :])
        s = s + _polymul(sz, w[2][cz][:, None, :])
    return s


def _lattice_cubics(data, grid_to_world, o, d, t0, t1):
    """The chords ``[t0, t1]`` of rays ``o + t·d`` cut into lattice pieces, and the
    interpolant of ``data`` on each as a cubic: ``(ray, h, coefficients (P, C, 4))``,
    with ``h`` the pieces' lengths, in order along each ray."""
    res = np.array(data.shape[2::-1])
    ray, ta, tb, ga, gd = _lattice_pieces(o, d, t0, t1, grid_to_world, res)
    return ray, tb - ta, _piece_cubics(data, ta, tb, ga, gd)
