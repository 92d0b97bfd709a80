"""Argument checks of the reference: every bad input is refused in one line.

``ValueError("mitvol.reference: NAME = VALUE is invalid: expected WHAT")``, raised by
:func:`_fail`. The other helpers read what a caller passes (matrices, rays, colours,
grids) into float64 numpy arrays of a fixed shape, or refuse it. numpy only.
"""

from __future__ import annotations

import numpy as np


def _fail(name, value, expected):
    """Refuse ``value`` of ``name``: one ``ValueError`` line saying what was expected."""
    raise ValueError(f"mitvol.reference: {name} = {value!r} is invalid: expected {expected}")


def _affine(m, name: str) -> np.ndarray:
    """A 4×4 invertible affine matrix as float64 (from anything numpy can read,
    e.g. ``np.array(mi.ScalarTransform4f(...).matrix)``)."""
    m = np.asarray(getattr(m, "matrix", m), np.float64)
    if m.shape != (4, 4) or not np.all(np.isfinite(m)):
        _fail(name, m.shape if m.shape != (4, 4) else "non-finite entries", "a finite 4×4 matrix")
    if np.abs(m[3] - (0.0, 0.0, 0.0, 1.0)).max() > 1e-12:
        _fail(name, m[3].tolist(), "an affine matrix (last row 0, 0, 0, 1)")
    det = np.linalg.det(m[:3, :3])
    scale = np.abs(m[:3, :3]).max()
    if not abs(det) > 1e-12 * scale ** 3:
        _fail(f"det({name})", det, "an invertible matrix")
    return m


def _rays(origins, directions):
    """Flattened float64 ``(N, 3)`` origins and unit directions, and the leading shape."""
    o = np.asarray(origins, np.float64)
    d = np.asarray(directions, np.float64)
    if o.shape[-1:] != (3,):
        _fail("origins.shape", o.shape, "(..., 3)")
    if d.shape != o.shape:
        _fail("directions.shape", d.shape, f"the shape of origins, {o.shape}")
    lead = o.shape[:-1]
    o, d = o.reshape(-1, 3), d.reshape(-1, 3)
    if not (np.all(np.isfinite(o)) and np.all(np.isfinite(d))):
        _fail("origins/directions", "non-finite entries", "finite values")
    norm = np.linalg.norm(d, axis=1)
    bad = np.flatnonzero(np.abs(norm - 1.0) > 1e-6)
    if bad.size:
        _fail(f"|directions[{bad[0]}]|", float(norm[bad[0]]),
              "unit vectors (within 1e-6; distances are measured along d): normalise them")
    return o, d, lead


def _background(background, n: int) -> np.ndarray:
    """``L_bg`` as ``(n, 3)``: from a scalar, RGB or one value per ray."""
    bg = np.asarray(background, np.float64)
    if bg.ndim == 0 or bg.shape == (1,):
        return np.full((n, 3), float(bg.reshape(-1)[0]))
    if bg.shape == (3,):
        return np.broadcast_to(bg, (n, 3))
    bg = bg.reshape(-1, 3) if bg.shape[-1:] == (3,) else bg
    if bg.shape != (n, 3):
        _fail("background.shape", np.shape(background), f"a scalar, (3,) or (..., 3) with {n} rays")
    return bg


def _rgb(value, name: str) -> np.ndarray:
    """A finite scalar or RGB triple as ``(3,)``."""
    c = np.asarray(value, np.float64)
    if c.ndim == 0:
        c = np.full(3, float(c))
    if c.shape != (3,) or not np.all(np.isfinite(c)):
        _fail(name, value, "a finite scalar or RGB triple")
    return c


def _grid(data, name: str, channels=(1, 3)) -> np.ndarray:
    """Grid data as float64 ``(Z, Y, X, C)`` (Mitsuba's tensor layout)."""
    a = np.asarray(data, np.float64)
    if a.ndim == 3:
        a = a[..., None]
    if a.ndim != 4 or a.shape[3] not in channels or min(a.shape[:3]) < 1:
        _fail(f"{name}.shape", np.shape(data), f"(Z, Y, X) or (Z, Y, X, C) with C in {channels}")
    if not np.all(np.isfinite(a)):
        _fail(name, "non-finite entries", "finite values")
    return a
