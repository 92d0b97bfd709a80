"""The box and its chords: affine helpers and the float64 slab test.

Every reference medium lives in a box, the cube ``[-1, 1]³`` mapped to the world by an
affine ``to_world`` (rotation, non-uniform scale, shear, translation). A ray's chord
``[t_enter, t_exit]`` comes from a slab test in the box's local frame
(:func:`box_chord`); by default a grid fills the box (:func:`default_grid_to_world`).
numpy only: written independently of mitvol's slab test (:mod:`mitvol.geometry`), so
that the two can be checked against each other.
"""

from __future__ import annotations

import numpy as np

from .checks import _affine, _rays


def translate(v) -> np.ndarray:
    """The 4×4 translation by ``v`` (a scalar or 3-vector)."""
    m = np.eye(4)
    m[:3, 3] = v
    return m


def scale(v) -> np.ndarray:
    """The 4×4 scale by ``v`` (a scalar or 3-vector)."""
    return np.diag([*np.broadcast_to(np.asarray(v, np.float64), (3,)), 1.0])


def default_grid_to_world(box_to_world) -> np.ndarray:
    """The grid ``to_world`` that fills the box: ``[0, 1]³ → [-1, 1]³ → world``."""
    return _affine(box_to_world, "to_world") @ translate(-1.0) @ scale(2.0)


def box_chord(origins, directions, to_world):
    """Float64 slab test of rays against the box ``to_world · [-1, 1]³``.

    Returns ``(t_enter, t_exit, hit)`` per ray, distances along the (world, unit)
    directions; ``t_enter < 0`` when the origin is inside. Rays are intersected in the
    box's local frame, where the direction is not re-normalised so that ``t`` stays a
    world distance. A zero local direction component gives ``±inf`` per slab, and an
    origin exactly on a face plane ``0·inf = NaN``, which ``fmin``/``fmax`` ignore.
    """
    o, d, lead = _rays(origins, directions)
    inv = np.linalg.inv(_affine(to_world, "to_world"))
    ol = o @ inv[:3, :3].T + inv[:3, 3]
    dl = d @ inv[:3, :3].T
    with np.errstate(divide="ignore", invalid="ignore"):
        ta = (-1.0 - ol) / dl
        tb = (1.0 - ol) / dl
        lo = np.fmin(ta, tb)
        hi = np.fmax(ta, tb)
        # An axis along which the ray is parallel and inside the slab gives (-inf, inf),
        # outside it (+inf, +inf) or (-inf, -inf): both handled by max/min below.
        t_enter = np.max(np.where(np.isnan(lo), -np.inf, lo), axis=1)
        t_exit = np.min(np.where(np.isnan(hi), np.inf, hi), axis=1)
    hit = (t_enter <= t_exit) & (t_exit > 0.0)
    return t_enter.reshape(lead), t_exit.reshape(lead), hit.reshape(lead)
