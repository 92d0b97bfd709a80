r"""Rays of Mitsuba's ``perspective`` sensor, computed in float64 from its parameters.

:func:`perspective_rays` gives the rays of Mitsuba's ``perspective`` sensor for film
positions in ``[0, 1]²``, computed from the camera parameters (field of view and
its axis, ``to_world`` or :func:`look_at`, film size, near clip), and
:func:`pixel_rays` those through pixel centres (or any sub-pixel offsets) in
image order ``(row, column)``. To compare a Mitsuba render with the reference
pixel by pixel, render with one sample per pixel placed at the centre
(``stratified`` sampler, ``jitter`` false, ``sample_count`` 1) and a ``box``
reconstruction filter; for an image averaged over pixels (e.g. ``volpath`` at many
spp), average the reference over sub-pixel offsets instead
(:func:`gauss_pixel_offsets`).

numpy and ``math`` only: the sensor model is written from its parameters, not taken
from Mitsuba, and checked against Mitsuba's sensor in the tests.
"""

from __future__ import annotations

import math

import numpy as np

from .checks import _affine, _fail
from .quadrature import _gauss


def look_at(origin, target, up) -> np.ndarray:
    """Mitsuba's ``look_at`` camera-to-world matrix: columns (left, up', forward, origin)."""
    origin, target, up = (np.asarray(v, np.float64) for v in (origin, target, up))
    fwd = target - origin
    if not np.linalg.norm(fwd) > 0.0:
        _fail("target - origin", fwd.tolist(), "a non-zero vector")
    fwd = fwd / np.linalg.norm(fwd)
    left = np.cross(up, fwd)
    if not np.linalg.norm(left) > 1e-12 * np.linalg.norm(up):
        _fail("up", up.tolist(), "a vector not parallel to target - origin")
    left /= np.linalg.norm(left)
    m = np.eye(4)
    m[:3, 0], m[:3, 1], m[:3, 2], m[:3, 3] = left, np.cross(fwd, left), fwd, origin
    return m


def x_fov(fov: float, fov_axis: str, aspect: float) -> float:
    """The horizontal field of view (degrees) of Mitsuba's ``fov``/``fov_axis`` pair."""
    def from_y(f):
        return math.degrees(2.0 * math.atan(math.tan(0.5 * math.radians(f)) * aspect))
    if not (0.0 < fov < 180.0):
        _fail("fov", fov, "degrees in (0, 180)")
    if fov_axis == "x":
        return fov
    if fov_axis == "y":
        return from_y(fov)
    if fov_axis == "diagonal":
        return math.degrees(2.0 * math.atan(math.tan(0.5 * math.radians(fov)) * aspect
                                            / math.sqrt(1.0 + aspect * aspect)))
    if fov_axis == "smaller":
        return from_y(fov) if aspect > 1.0 else fov
    if fov_axis == "larger":
        return fov if aspect > 1.0 else from_y(fov)
    _fail("fov_axis", fov_axis, "one of 'x', 'y', 'diagonal', 'smaller', 'larger'")


def perspective_rays(positions, to_world, fov: float, size, fov_axis: str = "x",
                     near_clip: float = 1e-2):
    """Rays of Mitsuba's ``perspective`` sensor for film ``positions`` in [0, 1]²
    (``(..., 2)``, x right, y down; ``size = (width, height)`` of the film).

    The camera looks along its local +z; film x = 0 is local +x (Mitsuba's "left"),
    ``tan(x_fov/2)`` spans half the width and ``tan(x_fov/2)/aspect`` half the height.
    Like Mitsuba the origin is moved onto the near plane (``near_clip/d_z`` along the
    ray). Returns float64 ``(origins, directions)`` of shape ``(..., 3)``, unit directions.
    """
    pos = np.asarray(positions, np.float64)
    if pos.shape[-1:] != (2,):
        _fail("positions.shape", pos.shape, "(..., 2)")
    width, height = size
    if not (width >= 1 and height >= 1):
        _fail("size", size, "(width, height) >= 1")
    if not near_clip > 0.0:
        _fail("near_clip", near_clip, "a value > 0")
    aspect = width / height
    m = _affine(to_world, "to_world")
    tx = math.tan(0.5 * math.radians(x_fov(fov, fov_axis, aspect)))
    local = np.stack([tx * (1.0 - 2.0 * pos[..., 0]), tx / aspect * (1.0 - 2.0 * pos[..., 1]),
                      np.ones(pos.shape[:-1])], axis=-1)
    local /= np.linalg.norm(local, axis=-1, keepdims=True)
    d = local @ m[:3, :3].T
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    o = m[:3, 3] + d * (near_clip / local[..., 2:3])
    return o, d


def pixel_rays(width: int, height: int, to_world, fov: float, fov_axis: str = "x",
               near_clip: float = 1e-2, offsets=None):
    """Rays through each pixel of a ``width × height`` film, in image order.

    ``offsets``: sub-pixel positions ``(S, 2)`` in [0, 1)² (default: the centre,
    ``(0.5, 0.5)``). Returns ``(origins, directions)`` of shape ``(height, width, 3)``,
    or ``(height, width, S, 3)`` when ``offsets`` is given.
    """
    if not (int(width) == width >= 1 and int(height) == height >= 1):
        _fail("width, height", (width, height), "integers >= 1")
    single = offsets is None
    off = np.array([[0.5, 0.5]]) if single else np.asarray(offsets, np.float64).reshape(-1, 2)
    col, row = np.meshgrid(np.arange(width), np.arange(height))
    pos = np.stack([(col[..., None] + off[:, 0]) / width, (row[..., None] + off[:, 1]) / height], axis=-1)
    o, d = perspective_rays(pos, to_world, fov, (width, height), fov_axis, near_clip)
    return (o[:, :, 0], d[:, :, 0]) if single else (o, d)


def gauss_pixel_offsets(n: int):
    """``n × n`` tensor Gauss–Legendre sub-pixel offsets ``(n², 2)`` and their weights
    ``(n²,)`` (summing to 1): ``Σ w·f(offset)`` is the pixel-area average of a smooth
    ``f``, what a box-filtered render at many samples per pixel converges to."""
    x, w = _gauss(n)
    X, Y = np.meshgrid(x, x)
    return np.stack([X.ravel(), Y.ravel()], axis=1), np.outer(w, w).ravel()
