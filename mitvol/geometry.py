"""Ray–box geometry: the slab test and the oriented box behind a Mitsuba ``cube``.

A volume's bounding box is the cube ``[-1, 1]³`` of its local frame, placed in the
world by an affine ``to_world`` (any rotation, non-uniform scale, shear and
translation). Rays are intersected in that local frame, where the box is axis
aligned. The local direction is not normalised, so distances along it stay world
distances.
"""

from __future__ import annotations

import functools
import math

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


def slab_intersect_box(o, d, lo, hi):
    """:func:`slab_intersect` for the axis-aligned box ``[lo, hi]`` (local
    coordinates; a crop box inside ``[-1, 1]³``): ``(t_enter, t_exit)``."""
    inv_d = 1.0 / d
    t_a = (lo - o) * inv_d
    t_b = (hi - o) * inv_d
    t_lo = dr.fmin(t_a, t_b)
    t_hi = dr.fmax(t_a, t_b)
    return dr.fmax(dr.fmax(t_lo.x, t_lo.y), t_lo.z), dr.fmin(dr.fmin(t_hi.x, t_hi.y), t_hi.z)


def half_space_interval(o, d, point, normal, t0, t1):
    """``[t0, t1]`` cut to the half-space ``normal·(x - point) >= 0`` (the side the
    normal points to) along the ray ``o + t·d``. A ray parallel to the plane keeps its
    interval on the kept side and loses it on the other."""
    s0 = dr.dot(normal, o - point)
    sd = dr.dot(normal, d)
    t_plane = -s0 / sd
    t0 = dr.select(sd > 0.0, dr.maximum(t0, t_plane), t0)
    t1 = dr.select(sd < 0.0, dr.minimum(t1, t_plane), t1)
    t1 = dr.select((sd == 0.0) & (s0 < 0.0), -math.inf, t1)
    return t0, t1


@functools.lru_cache(maxsize=None)
def _canonical_cube_vertices(variant: str) -> np.ndarray:
    """The vertices of Mitsuba's untransformed cube (built once per variant: the
    box of every volume is fitted against them at every render)."""
    cube = mi.load_dict({"type": "cube"})
    return np.array(mi.traverse(cube)["vertex_positions"], np.float64).reshape(-1, 3)


def host_values(x) -> np.ndarray:
    """A small Dr.Jit value of one lane (a ``Matrix4f`` of a sensor's transform, a
    colour) as float64 numpy, read entry by entry with ``dr.slice``: ``np.array`` of it
    launches a kernel each time (measured: one per call), which a render's set-up
    would pay at every frame."""
    if dr.depth_v(x) == 1:
        return np.array([dr.slice(x[i]) for i in range(len(x))], np.float64)
    return np.array([host_values(x[i]) for i in range(len(x))], np.float64)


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
    v_canon = _canonical_cube_vertices(mi.variant())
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


def box_to_index(box_to_world, resolution) -> np.ndarray:
    """The 4×4 map from world points to voxel coordinates of a grid that fills the box
    ``box_to_world·[-1, 1]³`` (texel centres at integers): ``s = (u + 1)·n/2 - ½``."""
    n = np.asarray(resolution, np.float64)
    scale = np.eye(4)
    scale[:3, :3] = np.diag(0.5 * n)
    scale[:3, 3] = 0.5 * n - 0.5
    return scale @ np.linalg.inv(np.asarray(box_to_world, np.float64))


def grid_follows_box(volume, box_to_world: np.ndarray, samples: int = 512) -> bool:
    """Whether a grid volume's voxels fill the box ``box_to_world·[-1, 1]³`` (so that
    bricks of its data are bricks of the box).

    Checked without touching the volume (its data may carry gradients): its values
    at random points of the box must equal the trilinear interpolant of its data
    placed in the box (texel-centred, edge-clamped), computed here from the eight
    voxels around each point (gathered, not copying the grid). Bounds alone cannot
    tell: a grid turned inside its cube has the same bounds. Data that looks the
    same either way (constant, symmetric) has the same bricks either way too.
    """
    box_to_world = np.asarray(box_to_world, np.float64)
    tensor = mi.traverse(volume)["data"]
    nz, ny, nx, nc = (int(n) for n in tensor.shape)
    res = np.array([nx, ny, nz])
    local = np.random.default_rng(0).uniform(-1.0, 1.0, (samples, 3))
    points = (local @ box_to_world[:3, :3].T + box_to_world[:3, 3]).astype(np.float32)

    # Mitsuba maps the point to the grid in float32: a few ulps of the coordinates, in
    # voxels, times the interpolant's slope (a box far from the origin, where those ulps
    # are large, would otherwise look misplaced and lose its skipping)
    shift = 8.0 * np.spacing(np.float32(np.abs(points).max() + 1.0)) * np.abs(np.linalg.inv(box_to_world[:3, :3])).sum(1)
    shift_voxels = float((shift * 0.5 * res).max())
    if shift_voxels > 0.05:
        return False      # float32 cannot place the voxels this finely here: no bricks, every step sampled

    # The volume is looked up at the float32 points: place exactly those in the grid
    to_index = box_to_index(box_to_world, res)
    g = points.astype(np.float64) @ to_index[:3, :3].T + to_index[:3, 3]
    i0 = np.floor(g).astype(np.int64)
    f = g - i0
    expected = np.zeros((samples, nc))
    slope = np.zeros((samples, nc))                            # Σ_k |∂v/∂g_k|: how far a shift moves it
    with dr.suspend_grad():
        corners = []                                           # (bits, voxels (samples, nc)): gathered once
        for corner in range(8):
            bits = np.array([(corner >> k) & 1 for k in range(3)])
            idx = np.clip(i0 + bits, 0, res - 1)
            flat = ((idx[:, 2] * ny + idx[:, 1]) * nx + idx[:, 0]) * nc
            voxels = np.stack([dr.gather(mi.Float, tensor.array, mi.UInt32((flat + c).astype(np.uint32))).numpy()
                               for c in range(nc)], axis=1)
            corners.append((bits, voxels))
        factors = [np.stack([1.0 - f[:, k], f[:, k]]) for k in range(3)]     # weight of bit 0 / 1 per axis
        for bits, voxels in corners:
            w = [factors[k][bits[k]] for k in range(3)]
            expected += (w[0] * w[1] * w[2])[:, None] * voxels
        for k in range(3):                                     # ∂v/∂g_k of the trilinear interpolant
            d = np.zeros((samples, nc))
            for bits, voxels in corners:
                others = np.prod([factors[j][bits[j]] for j in range(3) if j != k], axis=0)
                d += ((1.0 if bits[k] else -1.0) * others)[:, None] * voxels
            slope += np.abs(d)
        it = dr.zeros(mi.Interaction3f, samples)
        it.p = mi.Point3f(points.T)
        if nc == 1:
            got = np.array(volume.eval_1(it), np.float64)[:, None]
        else:
            got = np.array(volume.eval(it), np.float64).T[:, :nc]
    keep = np.all(np.isfinite(got), axis=1) & np.all(np.isfinite(expected), axis=1)
    size = max(float(np.abs(np.where(np.isfinite(expected), expected, 0)).max()), 1e-30)
    tolerance = 1e-4 * size + slope * shift_voxels
    return bool(keep.mean() > 0.5 and np.all(np.abs(got[keep] - expected[keep]) <= tolerance[keep]))

