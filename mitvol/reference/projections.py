r"""Projections of a grid's interpolant along rays, exactly: maximum, minimum, mean,
and the first crossing of a level (an iso-surface).

On each lattice piece the trilinear interpolant is a cubic of the ray parameter
(:mod:`.lattice`), so per ray

* the **maximum** (MIP) and **minimum** (MinIP) are those of the cubics over their
  pieces: at a piece's ends or at the critical points inside it;
* the **mean** (average intensity) is the sum of the cubics' exact integrals over the
  chord's length;
* the **first crossing** of a level is the smallest root over the pieces, found on
  the monotone stretches between critical points by bisection to round-off.

Values are those of ``data`` (one channel) as Mitsuba's ``gridvolume`` interpolates
it, times ``scale``, then mapped by ``offset``: ``value = scale·v + offset``
(``classified``'s normalised intensity is ``scale = 1/(max - min)``,
``offset = -min/(max - min)``, before its clamp to [0, 1], which commutes with max,
min and crossings but not with the mean: see :func:`project`). numpy only.
"""

from __future__ import annotations

import numpy as np

from .checks import _affine, _grid, _rays
from .classification import _level_crossings, _monotone_breaks
from .geometry import box_chord, default_grid_to_world
from .lattice import _lattice_cubics
from .polynomials import _polyint, _polyval

MODES = ("max", "min", "mean")


def _pieces(data, to_world, grid_to_world, origins, directions, t_max):
    data = _grid(data, "data", channels=(1,))
    box = _affine(to_world, "to_world")
    grid = default_grid_to_world(box) if grid_to_world is None else _affine(grid_to_world, "grid_to_world")
    o, d, lead = _rays(origins, directions)
    t_enter, t_exit, hit = box_chord(o, d, box)
    t0 = np.maximum(t_enter, 0.0)
    t1 = np.minimum(t_exit, np.inf if t_max is None else t_max)
    hit = hit & (t1 > t0)
    t0, t1 = np.where(hit, t0, 0.0), np.where(hit, t1, 0.0)
    ray, h, c = _lattice_cubics(data, grid, o, d, t0, t1)
    return ray, h, c[:, 0, :], hit, t0, t1, lead


def project(data, to_world, origins, directions, mode: str, *, scale=1.0, offset=0.0,
            clamp=None, grid_to_world=None, t_max=None):
    """Per ray, the ``mode`` (``max``, ``min`` or ``mean``) of ``scale·v + offset``
    over the ray's chord through the box ``to_world·[-1, 1]³`` (from ``t ≥ 0`` to
    ``t_max``). ``clamp = (lo, hi)`` clamps the value first; exact for ``max`` and
    ``min`` (clamping is monotone), and for ``mean`` of a clamped field the integral
    of each piece is split where the cubic crosses ``lo`` and ``hi``.

    Returns ``(value, hit)``; rays that miss the box give NaN.
    """
    if mode not in MODES:
        raise ValueError(f"mode = {mode!r} is invalid: expected one of {MODES}")
    ray, h, c, hit, t0, t1, lead = _pieces(data, to_world, grid_to_world, origins, directions, t_max)
    c = c * scale
    c[:, 0] += offset
    n = hit.size
    if mode in ("max", "min"):
        crit = _monotone_breaks(c)
        xs = np.concatenate([np.zeros((len(c), 1)), np.ones((len(c), 1)), crit], axis=1)
        vals = _polyval(c[:, None, :].repeat(xs.shape[1], 1).reshape(-1, 4), xs.ravel()).reshape(xs.shape)
        if mode == "max":
            per_piece = np.nanmax(np.where(np.isnan(xs), -np.inf, vals), axis=1)
            out = np.full(n, -np.inf)
            np.maximum.at(out, ray, per_piece)
        else:
            per_piece = np.nanmin(np.where(np.isnan(xs), np.inf, vals), axis=1)
            out = np.full(n, np.inf)
            np.minimum.at(out, ray, per_piece)
        if clamp is not None:
            out = np.clip(out, *clamp)
    else:
        if clamp is None:
            integral = _polyval(_polyint(c), np.ones(len(c))) * h
        else:
            integral = _clamped_integral(c, h, *clamp)
        out = np.zeros(n)
        np.add.at(out, ray, integral)
        with np.errstate(invalid="ignore", divide="ignore"):
            out = out / (t1 - t0)
    return np.where(hit, out, np.nan).reshape(lead), hit.reshape(lead)


def _clamped_integral(c, h, lo, hi):
    """``∫ clamp(c(x), lo, hi)`` over each piece, split at the crossings of lo and hi."""
    levels = np.array(sorted({float(lo), float(hi)}))
    piece, x = _level_crossings(c, levels)
    pid = np.concatenate([np.arange(len(c)), np.arange(len(c)), piece])
    xs = np.concatenate([np.zeros(len(c)), np.ones(len(c)), x])
    order = np.lexsort((xs, pid))
    pid, xs = pid[order], xs[order]
    same = pid[1:] == pid[:-1]
    p, xa, xb = pid[:-1][same], xs[:-1][same], xs[1:][same]
    mid = _polyval(c[p], 0.5 * (xa + xb))
    C = _polyint(c[p])
    exact = _polyval(C, xb) - _polyval(C, xa)
    part = np.where(mid > hi, hi * (xb - xa), np.where(mid < lo, lo * (xb - xa), exact))
    out = np.zeros(len(c))
    np.add.at(out, p, part)
    return out * h


def crossing_count(data, to_world, origins, directions, level, *, scale=1.0, offset=0.0,
                   grid_to_world=None, t_max=None):
    """Per ray, how many times ``scale·v + offset`` crosses ``level`` inside the box."""
    ray, h, c, hit, t0, t1, lead = _pieces(data, to_world, grid_to_world, origins, directions, t_max)
    c = c * scale
    c[:, 0] += offset
    piece, _ = _level_crossings(c, np.array([float(level)]))
    return np.bincount(ray[piece], minlength=hit.size).reshape(lead)


def first_crossing(data, to_world, origins, directions, level, *, scale=1.0, offset=0.0,
                   grid_to_world=None, t_max=None):
    """Per ray, the distance ``t`` to the first point where ``scale·v + offset``
    crosses ``level`` inside the box (inf where it does not)."""
    ray, h, c, hit, t0, t1, lead = _pieces(data, to_world, grid_to_world, origins, directions, t_max)
    c = c * scale
    c[:, 0] += offset
    # Where each piece starts along its ray: the pieces come in order along each ray
    start = np.zeros(len(h))
    if len(h):
        csum = np.cumsum(h)
        first = np.r_[True, ray[1:] != ray[:-1]]
        base = np.where(first, csum - h, 0.0)
        base = np.maximum.accumulate(np.where(first, base, -np.inf))
        start = csum - h - base
    piece, x = _level_crossings(c, np.array([float(level)]))
    t = np.full(hit.size, np.inf)
    if piece.size:
        np.minimum.at(t, ray[piece], t0[ray[piece]] + start[piece] + x * h[piece])
    return np.where(hit, t, np.inf).reshape(lead)
