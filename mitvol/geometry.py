"""Ray–box geometry: the slab test and the oriented box behind a Mitsuba ``cube``.

A volume's bounding box is the cube ``[-1, 1]³`` of its local frame, placed in the
world by an affine ``to_world`` (any rotation, non-uniform scale, shear and
translation). Rays are intersected in that local frame, where the box is axis
aligned. The local direction is not normalised, so distances along it stay world
distances.
"""

from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np


def slab_intersect(o, d):
    """Entry and exit distance of the ray ``o + t·d`` through the cube ``[-1, 1]³``.

    Per axis the ray is inside the slab between ``t_a = (-1 - o)/d`` and
    ``t_b = (1 - o)/d``. The ray is inside the box where it is inside all three
    slabs: it enters at the *largest* per-slab minimum and leaves at the *smallest*
    per-slab maximum, and it hits when ``t_enter <= t_exit`` and ``t_exit >= 0``.

    A zero direction component gives ``t = ±inf`` (the ray never leaves that slab, or
    never enters it), except for an origin exactly on that face plane, where
    ``0·inf = NaN``; the NaN-ignoring ``fmin``/``fmax`` drop that axis.

    Returns ``(hit, t_enter, t_exit)``; ``t_enter`` is negative when the origin is
    inside the box.
    """
    inv_d = 1.0 / d
    t_a = (-1.0 - o) * inv_d
    t_b = (1.0 - o) * inv_d
    t_lo = dr.fmin(t_a, t_b)
    t_hi = dr.fmax(t_a, t_b)
    t_enter = dr.fmax(dr.fmax(t_lo.x, t_lo.y), t_lo.z)
    t_exit = dr.fmin(dr.fmin(t_hi.x, t_hi.y), t_hi.z)
    hit = (t_enter <= t_exit) & (t_exit >= 0.0)
    return hit, t_enter, t_exit


def _canonical_cube_vertices() -> np.ndarray:
    cube = mi.load_dict({"type": "cube"})
    return np.array(mi.traverse(cube)["vertex_positions"], np.float64).reshape(-1, 3)


def cube_to_world(shape) -> np.ndarray | None:
    """The 4×4 affine matrix that maps ``[-1, 1]³`` onto a Mitsuba ``cube`` shape.

    Mitsuba bakes a cube's ``to_world`` into its mesh vertices, so it is recovered
    from them: a float64 least-squares fit of the affine map from the cube's
    canonical vertices to its current ones. Returns None for a shape that is not a
    ``cube`` or whose vertices are no longer an affine image of one (the caller
    then intersects the shape itself).
    """
    if shape.class_name() != "Cube":
        return None
    v_world = np.array(mi.traverse(shape)["vertex_positions"], np.float64).reshape(-1, 3)
    v_canon = _canonical_cube_vertices()
    if v_world.shape != v_canon.shape:
        return None
    design = np.hstack([v_canon, np.ones((len(v_canon), 1))])
    sol, *_ = np.linalg.lstsq(design, v_world, rcond=None)
    residual = np.abs(design @ sol - v_world).max()
    extent = max(np.abs(v_world - v_world.mean(0)).max(), 1e-30)
    if residual > 1e-4 * extent:
        return None
    m = np.eye(4)
    m[:3, :] = sol.T
    if abs(np.linalg.det(m[:3, :3])) < 1e-30:
        return None
    return m


def box_edge_lengths(to_world: np.ndarray) -> np.ndarray:
    """World lengths of the box's three edges (the local cube is 2 units wide)."""
    return 2.0 * np.linalg.norm(np.asarray(to_world)[:3, :3], axis=0)
