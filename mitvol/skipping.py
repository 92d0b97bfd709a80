"""Empty-space skipping: a coarse grid of bricks, each known to be empty or not.

A brick is *empty* when the extinction is exactly zero everywhere inside it. For
a trilinearly interpolated grid that is decided from the voxels its interpolation
reaches: a point at ``x`` (in voxel units, texel centres at ``i + ½``) blends voxels
``⌊x − ½⌋`` and ``⌊x − ½⌋ + 1``, so a brick spanning voxels ``[i₀, i₁)`` reaches
``[i₀ − 1, i₁]``: its range is *dilated* by that footprint, and nothing is cut.

The marcher asks at the start of each step whether the brick there is empty; if
so it jumps to the last step that begins before the ray leaves that brick. The
steps jumped over would have sampled zero extinction (``α = 0``: ``L`` and ``T``
unchanged, bit for bit), so skipping does not change the image.
"""

from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np

from .gathers import allowed, unmasked

#: Voxels per brick edge. 8 gives 32³ bricks for a 256³ grid: small enough to
#: follow thin features, large enough that a jump saves many half-voxel steps.
BRICK_SIZE = 8

#: The finer bricks a sparse volume is skipped with (:func:`choose_brick_size`).
FINE_BRICK_SIZE = 4

#: Finer bricks are chosen where their occupied fraction is at most this share of the
#: coarse bricks' (measured on the peer scene, 256³ Marschner–Lobb, 0.97 of it: finer
#: bricks made the frame 5-15 % slower; on the CT-like sparse sweep 0.64-0.74 of it:
#: 20-30 % faster, at 8 and 16 lanes; docs/performance.md).
FINE_OCCUPANCY = 0.85

#: Finer bricks are classified only where at most this share of the coarse ones is
#: occupied: a dense volume keeps its coarse bricks without the finer bricks' set-up
#: (on the peer scene 77 % of them are occupied, and 75 % of the finer ones).
FINE_IF_COARSE_AT_MOST = 0.5

#: At most this many finer bricks (a 512³ grid has 128³): their intensity ranges,
#: kept beside the coarse ones, and an edit's classification of them stay small.
FINE_MAX_BRICKS = 1 << 21


def dilated_brick_reduce(data: np.ndarray, brick: int, reduce=np.maximum, progress=None) -> np.ndarray:
    """Reduce ``data`` (z, y, x) over each brick's trilinear footprint.

    Separable over the three axes: along each, brick ``b`` covers voxels
    ``[b·brick − 1, (b + 1)·brick]`` (clamped to the grid, whose lookups clamp too).
    Returns an array of shape ``ceil(shape / brick)``.

    One layer of bricks at a time: the planes of its footprint along z reduce to one
    plane (``brick + 2`` planes, the data read once and a quarter), which
    :func:`_reduce_axis` then reduces along y and x. The temporaries are a plane, not an
    eighth of the grid (512 MiB of a 1024³ float32 scan). ``progress(n)``: called with
    the bytes of each layer of bricks read.
    """
    data = np.asarray(data)
    n = data.shape[0]
    layers = []
    for b in range(-(-n // brick)):
        lo, hi = max(b * brick - 1, 0), min((b + 1) * brick + 1, n)
        plane = reduce.reduce(data[lo:hi], axis=0)
        layers.append(_reduce_axis(_reduce_axis(plane, 0, brick, reduce), 1, brick, reduce))
        if progress is not None:
            progress(data[b * brick:(b + 1) * brick].nbytes)
    return np.stack(layers)


def _reduce_axis(values: np.ndarray, axis: int, brick: int, reduce) -> np.ndarray:
    """``values`` reduced along ``axis`` over each brick's footprint ``[b·brick − 1,
    (b + 1)·brick]``: the brick's own voxels by a reshape (a view: splitting an axis
    never copies), the partial last brick apart, then the two footprint voxels either
    side folded in, one slice at a time and in place."""
    n = values.shape[axis]
    nb = -(-n // brick)
    whole = n // brick
    moved = np.moveaxis(values, axis, 0)
    parts = []
    if whole:
        parts.append(reduce.reduce(moved[:whole * brick].reshape(whole, brick, *moved.shape[1:]), axis=1))
    if whole * brick < n:
        parts.append(reduce.reduce(moved[whole * brick:], axis=0)[None])
    block = np.concatenate(parts) if len(parts) > 1 else parts[0]
    for b in range(nb):
        for i in (min(max(b * brick - 1, 0), n - 1), min((b + 1) * brick, n - 1)):
            reduce(block[b], moved[i], out=block[b])
    return np.moveaxis(block, 0, axis)


def piece_bricks(offset, shape, brick: int = BRICK_SIZE) -> tuple:
    """The bricks of a grid (z, y, x; bricks cut from its first voxel) that a *piece* of
    it, ``shape`` voxels from voxel ``offset``, can classify:
    those that meet the part of the grid where the piece's trilinear lookups are the
    whole grid's (voxel coordinates ``[offset + ½, offset + shape − ½]``, to the grid's
    face where the piece reaches it; a sort-last brick's core lies a voxel inside its
    halo, so within it). Returns ``(first, end)``, the half-open range of such bricks
    along z, y, x."""
    first = tuple(o // brick for o in offset)
    end = tuple((o + r - 1) // brick + 1 for o, r in zip(offset, shape))
    return first, end


def piece_brick_reduce(data: np.ndarray, offset, brick: int = BRICK_SIZE, reduce=np.maximum):
    """For a piece ``data`` (z, y, x) at voxel ``offset`` of a grid,
    :func:`dilated_brick_reduce` of each brick of :func:`piece_bricks` over its
    footprint ``[b·brick − 1, (b + 1)·brick]`` *clipped to the piece*: the voxels that
    the brick's points in the piece's exact part blend. Where the footprint lies inside
    the piece, the whole grid's value. Returns ``(first, values)``: the first brick
    (z, y, x) and the reduction over bricks ``[first, end)``.

    So a brick the result calls empty has zero extinction at every point of it where
    the piece's lookups are the whole grid's, not necessarily elsewhere: skipping by
    it is exact for the steps sampled there (a sort-last brick's own), and only those.
    """
    data = np.asarray(data)
    first, end = piece_bricks(offset, data.shape, brick)
    values = data
    for axis, (f, e, o, r) in enumerate(zip(first, end, offset, data.shape)):
        moved = np.moveaxis(values, axis, 0)
        layers = [reduce.reduce(moved[max(b * brick - 1, o) - o:min((b + 1) * brick + 1, o + r) - o], axis=0)
                  for b in range(f, e)]
        values = np.moveaxis(np.stack(layers), 0, axis)
    return first, values


def brick_slices(index, shape, brick: int = BRICK_SIZE, halo: int = 1) -> tuple:
    """Array slices (z, y, x) of brick ``index = (bz, by, bx)`` of a grid of ``shape``
    voxels, with ``halo`` voxels around it, clamped to the grid. ``halo = 1`` is the
    brick's trilinear footprint (see :func:`dilated_brick_reduce`)."""
    return tuple(slice(max(b * brick - halo, 0), min((b + 1) * brick + halo, n))
                 for b, n in zip(index, shape))


def choose_brick_size(fine_occupied: np.ndarray, coarse_occupied: np.ndarray) -> int:
    """:data:`FINE_BRICK_SIZE` where the finer bricks leave at most
    :data:`FINE_OCCUPANCY` of the coarse bricks' occupied fraction (a sparse volume,
    whose rim around thin features the coarse bricks take as occupied) and at most
    :data:`FINE_IF_COARSE_AT_MOST` of the coarse bricks are occupied, else
    :data:`BRICK_SIZE`. ``fine_occupied`` may be None where the second does not hold
    (:func:`wants_fine_bricks`: then they need not be classified)."""
    coarse = float(np.mean(coarse_occupied))
    if wants_fine_bricks(coarse_occupied) and float(np.mean(fine_occupied)) <= FINE_OCCUPANCY * coarse:
        return FINE_BRICK_SIZE
    return BRICK_SIZE


def wants_fine_bricks(coarse_occupied: np.ndarray) -> bool:
    """Whether the finer bricks are worth classifying, given the coarse ones."""
    return 0.0 < float(np.mean(coarse_occupied)) <= FINE_IF_COARSE_AT_MOST


def empty_distance(occupied: np.ndarray, at_least: np.ndarray | None = None) -> np.ndarray:
    """Per brick, the chessboard distance (in bricks) to the nearest occupied brick:
    0 for an occupied brick, ``d`` when every brick within ``d - 1`` bricks (along
    each axis) is empty, and ``max(shape) + 1`` everywhere where none is occupied.

    A few 3×3×3 dilations in numpy settle a dense volume (each costs a pass over the
    bricks); where empty space reaches further, SciPy's chamfer distance transform with
    the chessboard metric (exact for it) takes over: a 128³ grid of bricks in 0.05 s,
    where dilations took 0.38 s. Its import costs 0.2 s, which a dense volume is spared.

    ``at_least``: a lower bound of the distance per brick (:func:`fine_distance_bound`).
    Where given, bricks the dilations do not reach get the larger of it and one more
    than the dilations: a distance no larger than the true one, which is all a leap
    needs (it then stops short of the farthest empty brick, never beyond it)."""
    occupied = np.asarray(occupied, bool)
    far = max(occupied.shape) + 1
    if not occupied.any():
        return np.full(occupied.shape, far, np.float32)
    dist = np.where(occupied, 0, far).astype(np.float32)
    reached = occupied
    for d in range(1, _DILATIONS + 1):
        if reached.all():
            return dist
        grown = reached.copy()
        for axis in range(3):
            shifted = np.zeros_like(grown)
            n = grown.shape[axis]
            lo, hi = [slice(None)] * 3, [slice(None)] * 3
            lo[axis], hi[axis] = slice(0, n - 1), slice(1, n)
            shifted[tuple(lo)] |= grown[tuple(hi)]
            shifted[tuple(hi)] |= grown[tuple(lo)]
            grown |= shifted
        dist[grown & ~reached] = d
        reached = grown
    if reached.all():
        return dist
    if at_least is not None:
        return np.where(reached, dist, np.maximum(np.float32(_DILATIONS + 1), at_least)).astype(np.float32)
    from scipy.ndimage import distance_transform_cdt

    return distance_transform_cdt(~occupied, metric="chessboard").astype(np.float32)


def fine_distance_bound(coarse_distance: np.ndarray, fine_shape) -> np.ndarray:
    """A lower bound of each finer brick's :func:`empty_distance` from the distance of
    the brick of twice its edge that holds it, where every occupied finer brick lies in
    an occupied coarse one: an occupied finer brick ``g`` in coarse brick ``G`` at
    chessboard distance ``d_c`` or more from coarse brick ``B`` is at least
    ``2·d_c - 1`` finer bricks from every finer brick of ``B`` (along the axis where
    ``|G - B| ≥ d_c``, ``|g - f| ≥ 2·|G - B| - 1``)."""
    bound = (2.0 * np.asarray(coarse_distance, np.float32) - 1.0).repeat(2, 0).repeat(2, 1).repeat(2, 2)
    return bound[:fine_shape[0], :fine_shape[1], :fine_shape[2]]


#: Dilations :func:`empty_distance` tries before the distance transform.
_DILATIONS = 4


def aligned_floats(values: np.ndarray) -> mi.Float:
    """``values`` as a ``Float`` on a 64-byte aligned buffer. Dr.Jit maps a numpy array
    rather than copying it, and a kernel bakes into its loads whether the mapped buffer
    is 64-byte aligned: a one-brick grid's distance, read as a scalar, compiled a second
    march kernel whenever numpy placed a rebuilt array elsewhere (every other
    transfer-function edit, measured)."""
    values = np.ascontiguousarray(values, np.float32).ravel()
    buffer = np.empty(values.nbytes + 64, np.uint8)
    start = -buffer.ctypes.data % 64
    out = buffer[start:start + values.nbytes].view(np.float32)
    out[...] = values
    return mi.Float(out)


class BrickGrid:
    """Which bricks of a volume that fills its box's ``[-1, 1]³`` are empty, and how
    far empty space reaches around them.

    ``distance`` is a ``Float`` array in (z, y, x) order over ``res = (bx, by, bz)``
    bricks: 0 for an occupied brick, else the chessboard distance ``d`` to the nearest
    occupied one (:func:`empty_distance`). A ray in an empty brick may leap to where
    it leaves the cube of ``2d - 1`` bricks around it: all of it is empty. It can be
    replaced between renders (e.g. when a transfer function changes) without
    compiling a new kernel.

    Bricks are cut in *voxels*, as :func:`dilated_brick_reduce` cuts them: brick
    ``b`` spans voxel coordinates ``[b·brick, (b + 1)·brick)`` of a grid of ``N``
    voxels, i.e. local ``[-1 + 2·b·brick/N, …)``, and the last brick of an axis
    whose ``N`` is not a multiple of ``brick`` is a partial one. (Cutting the box
    into ``ceil(N/brick)`` equal parts instead misplaces every brick but the first.)

    ``occupied`` may cover a *window* of the grid's bricks, from brick ``origin``
    (z, y, x): a piece of the volume knows only the bricks its voxels decide
    (:func:`piece_bricks`, sort-last rendering). Every brick outside the window is
    occupied: a ring of occupied bricks is added on each side where the window stops
    short of the grid's face, and points beyond the window clamp into it. The window's
    placement and size are opaque values, so windows of any size share one kernel.
    ``distance_at_least``: a lower bound of :func:`empty_distance` per brick of
    ``occupied`` (:func:`fine_distance_bound`), which spares the distance transform.
    """

    def __init__(self, occupied: np.ndarray, grid_shape, brick: int = BRICK_SIZE, origin=None,
                 distance_at_least: np.ndarray | None = None):
        occupied = np.asarray(occupied, bool)
        self.brick = int(brick)
        nz, ny, nx = (int(n) for n in grid_shape[:3])
        expected = tuple(-(-n // brick) for n in (nz, ny, nx))
        if origin is None and occupied.shape != expected:
            raise ValueError(f"BrickGrid: occupancy of shape {occupied.shape} does not cut a grid "
                             f"of {(nz, ny, nx)} voxels into bricks of {brick}: expected {expected}")
        origin = (0, 0, 0) if origin is None else tuple(int(o) for o in origin)
        if occupied.ndim != 3 or any(o < 0 or o + m > e or m < 1 for o, m, e in zip(origin, occupied.shape, expected)):
            raise ValueError(f"BrickGrid: a window of {occupied.shape} bricks from brick {origin} does not lie in "
                             f"the {expected} bricks of {brick} of a grid of {(nz, ny, nx)} voxels: expected "
                             "a non-empty window inside them")
        self.fraction = float(occupied.mean())
        before = [int(o > 0) for o in origin]
        after = [int(o + m < e) for o, m, e in zip(origin, occupied.shape, expected)]
        occupied = np.pad(occupied, list(zip(before, after)), constant_values=True)
        origin = tuple(o - b for o, b in zip(origin, before))
        self.res = (occupied.shape[2], occupied.shape[1], occupied.shape[0])
        # Kernel inputs, not literals: the window's placement and size
        self.origin = mi.Vector3f(origin[2], origin[1], origin[0])
        self.res_v = mi.Vector3i(*self.res)
        # Local units [-1, 1] per brick edge, and bricks per local unit (from the voxel counts)
        self.brick_extent = mi.Vector3f(*(2.0 * brick / n for n in (nx, ny, nz)))
        self.bricks_per_unit = mi.Vector3f(*(0.5 * n / brick for n in (nx, ny, nz)))
        # A lower bound of the distance (empty_distance) holds for the grid as given, unpadded
        at_least = distance_at_least if not any(before + after) else None
        self.distance = aligned_floats(empty_distance(occupied, at_least))
        dr.make_opaque(self.distance, self.origin, self.res_v, self.brick_extent, self.bricks_per_unit)

    @staticmethod
    def local_ray(to_local, o, d):
        """The march's ray in the box's frame: ``(o_local, d_local, 1/d_local)`` (the
        reciprocal once per ray, not per step)."""
        d_local = to_local @ d
        return to_local @ o, d_local, 1.0 / d_local

    def brick_of(self, p_local):
        """Integer brick coordinates, in the window, of local points ``p_local`` ∈ [-1, 1]³
        (clamped as integers: whatever ``p_local`` holds, NaN included, the brick is in
        the window, so :meth:`empty_reach` may gather without a mask)."""
        b = dr.floor((p_local + 1.0) * self.bricks_per_unit) - self.origin
        return dr.clip(mi.Vector3i(b), 0, self.res_v - 1)

    def empty_reach(self, brick, active):
        """The distance of ``brick`` (in the window, :meth:`brick_of`) to occupied space
        (0: occupied)."""
        res = self.res_v
        index = mi.UInt32((brick.z * res.y + brick.y) * res.x + brick.x)
        with allowed(), unmasked(active, self.distance) as mask:   # the marcher's own; brick clamped
            return dr.gather(mi.Float, self.distance, index, mask)

    def exit_distance(self, brick, reach, p_local, inv_d_local):
        """Distance from ``p_local`` to where the ray leaves the empty cube of
        ``2·reach - 1`` bricks around ``brick``, given the reciprocal of its local
        direction (``±inf`` for zero components, whose sign picks the face; ``fmin``
        drops the ``0·inf`` of a point on that face)."""
        size = self.brick_extent
        b = mi.Vector3f(brick) + self.origin
        lo = -1.0 + (b - (reach - 1.0)) * size
        hi = -1.0 + (b + reach) * size
        bound = dr.select(inv_d_local > 0.0, hi, lo)
        t = (bound - p_local) * inv_d_local
        return dr.fmin(dr.fmin(t.x, t.y), t.z)


@dr.syntax
def leap(bricks: BrickGrid, ray_local, u_s, u_seg, k, Δt, inv_Δt, ξ, u_b, u_event, active, in_any):
    """The empty-space leap of a step sampled at ``u_s`` (the marcher's ``u``, along
    the local ray ``o_local + u·d_local``): if that sample lies in an empty brick,
    this step and every later one sampled inside the empty cube of bricks around it
    see zero extinction, so the march jumps to the first step sampled beyond it.

    Steps stay on the lattice ``u_seg + (k + ξ)·Δt`` of their segment, so the
    samples after the leap are bit for bit the ones a march without it takes.
    ``ray_local`` is :meth:`BrickGrid.local_ray`. Returns ``(skip, u_b, k)``: whether
    this step is skipped, and the step's new end and count. A symbolic branch:
    packets in occupied space pass the leap by.
    """
    o_local, d_local, inv_d_local = ray_local
    p_local = o_local + u_s * d_local
    brick = bricks.brick_of(p_local)
    reach = bricks.empty_reach(brick, active)
    skip = active & in_any & (reach > 0.0)
    if skip:
        u_exit = u_s + bricks.exit_distance(brick, reach, p_local, inv_d_local)
        k_next = dr.maximum(dr.ceil((u_exit - u_seg) * inv_Δt - ξ), k + 1.0)
        u_b = dr.minimum(u_seg + k_next * Δt, u_event)
        k = k_next - 1.0
    return skip, u_b, k
