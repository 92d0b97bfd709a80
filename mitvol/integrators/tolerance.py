r"""The step and the early-termination threshold that ``raymarch``'s ``tolerance``
chooses: small numpy functions, called once per render (cached) and by the tests.

A pixel's error (jitter off, the midpoint rule) is bounded by three terms,

.. math::

    |L - L_Δ| \le \underbrace{a Δ^2 + b Δ}_{\text{step}}
               + \underbrace{(1 - θ)\,C}_{\text{termination}}
               + \underbrace{F\,C\,D/Δ}_{\text{float32}},

``C = max(c_max, L_bg)``, ``D/Δ`` the steps that round (in bricks that are not empty,
weighted by the transmittance in front) along the longest line, ``F`` the float32
error per step at ``C = 1`` (:data:`FLOAT32_PER_STEP`, measured). docs/raymarch.md
("Choosing the step from a tolerance") derives the step terms: the midpoint rule's
leading error, integrated by parts along the ray, is

.. math::

    \frac{Δ^2}{24}\Big\{\big[T\,(σ c' - σ'(I - c))\big]_0^D - \int_0^D T σ^2 c'\,dt\Big\}

plus, per crossing of a transfer-function kink (slope jump ``J``) or of a clamped half
voxel's inner edge at the faces, a deviation of at most ``Δ²/12·(C J_σ + σ J_c)|s'|``
from its mean, and per crossing of a jump (height ``K``) at most
``Δ/2·(C K_σ + σ K_c)``. So

* ``a = (2 max_ends(C|σ'| + σ|c'|) + max σ|c'|)/24 + (2·clamp + max_lines Σ T·kinks)/12``,
* ``b = max_lines Σ T·jumps``,

with ``σ' = S_σ G``, ``c' = S_c G`` per brick of 8³ voxels (``S``: the transfer
function's largest slope over the brick's values, ``G``: the value's largest slope
along a ray, :func:`value_slopes`) and sums over lines through the brick grid in the 26
lattice directions, each brick weighted by the least transmittance in front of it
(:func:`line_maxima`). Per brick and control point in its value range the crossings'
slopes ``|s'|`` sum to at most ``G + V/2`` (:func:`slope_variations`) and the crossings
number at most :data:`CROSSINGS_PER_BRICK`; ``σ`` of a kink or jump is the extinction at
its control point.
:func:`largest_step` solves for the step; the threshold takes :data:`TERMINATION_SHARE`
of the tolerance. That step holds for every ray and is loose (10-25× below the largest
that meets the tolerance on the benchmark's scenes): where every camera is outside the
volumes, the integrator lengthens it with probe rays (:mod:`.probes`), from the
``reference_step`` this module chooses for :data:`~.probes.REFERENCE_SHARE` of the
budget.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
from dataclasses import dataclass

import drjit as dr
import mitsuba as mi
import numpy as np

from ..geometry import host_values
from ..skipping import BRICK_SIZE, dilated_brick_reduce
from .probes import MARGIN, REFERENCE_SHARE, REFERENCE_TERMINATION

#: Float32 error per step on long rays through a constant medium, where the midpoint
#: rule is exact (benchmarks/accuracy/float_floor.py: at most 1.75e-8 per step over
#: 1,000–90,000 steps and optical depths 0.5–10; it grows with the steps, as the
#: rounding of ``T·(1 - α)`` repeats).
FLOAT32_PER_STEP = 2e-8

#: No tolerance below this is taken at all: the float32 floor at 1,000 steps (measured
#: 8.2e-6), about the fewest a grid volume's longest chord takes.
FLOAT32_FLOOR = 1e-5

#: The share of the tolerance given to early ray termination.
TERMINATION_SHARE = 0.1

#: The largest step chosen, in voxels: beyond it the bound's leading terms stop
#: describing the midpoint rule's error.
MAX_STEP_VOXELS = 2.0


@dataclass
class Choice:
    """What ``tolerance`` chose: ``step`` (world units), ``threshold`` (the opacity
    threshold), and the bound's parts: ``a``, ``b`` (step terms), ``C``, the
    chord ``D``, and the bound at the chosen step. The probe rays
    (:mod:`.probes`) lengthen ``step`` from the bound's own, ``bound_step``: they
    compare with the ``reference_step`` at ``reference_threshold`` (bound
    ``reference_bound``), up to
    ``max_step``; ``probed`` is their largest difference at ``step`` (None: not
    lengthened; nor where rays may start inside a volume, ``entry_anywhere``) and
    ``probe_s`` the seconds they took when first run (0: cached or none), ``key``
    what the choice depends on (for caching the probes)."""
    step: float
    threshold: float
    a: float
    b: float
    C: float
    D: float
    bound: float
    bound_step: float = math.inf
    reference_step: float | None = None
    reference_threshold: float = 1.0
    reference_bound: float | None = None
    max_step: float = math.inf
    probed: float | None = None
    probe_s: float = 0.0
    entry_anywhere: bool = True
    key: tuple = ()

    @property
    def estimate(self) -> float:
        """The error the choice meets: the bound's at ``bound_step`` where the probes
        did not lengthen the step, else the probes' (see :mod:`.probes`)."""
        if self.probed is None:
            return self.bound
        return MARGIN * self.probed + self.reference_bound


# ------------------------------------------------------------------ the data

def _directional(R, inverse):
    """``max ‖J⁻ᵀ(±R)‖`` per brick: the largest ``Σ_a |w_a|·R_a`` over unit world
    directions, ``w = J⁻¹d`` the index steps per unit length (``R``: x, y, z arrays;
    ``inverse``: ``J⁻¹``, as ``e @ J⁻¹`` is ``(J⁻ᵀe)ᵀ``)."""
    out = np.zeros(R[0].shape)
    for sy, sz in itertools.product((1.0, -1.0), repeat=2):
        out = np.maximum(out, np.linalg.norm(np.stack([R[0], sy * R[1], sz * R[2]], -1) @ inverse, axis=-1))
    return out


def value_slopes(v: np.ndarray, box_to_world: np.ndarray) -> np.ndarray:
    """Per brick (z, y, x) of ``v`` (voxels ``(z, y, x)``, the value): ``G ≥ |ds/dt|``
    of the trilinear interpolant along any unit-speed ray through the box
    ``box_to_world·[-1, 1]³`` that the grid fills.

    Along an index axis the interpolant's slope is a blend of the forward differences
    on the cell's edges along it (0 in the clamped half voxel by the faces), so their
    largest magnitudes ``g`` over the brick's footprint bound it; along a ray
    ``ds/dt = Σ_a ∂_a s·(J⁻¹d)_a`` (``J``: world per index step), whose largest value
    over unit ``d`` and the signs of the slopes is ``max ‖J⁻ᵀ(±g)‖``."""
    v = np.asarray(v, np.float64)
    J = np.asarray(box_to_world, np.float64)[:3, :3] * (2.0 / np.array(v.shape[::-1], np.float64))
    g = []
    for axis in (2, 1, 0):                             # x, y, z
        width = [(0, 0)] * 3
        width[axis] = (0, 1)                           # one cell fewer than voxels
        g.append(dilated_brick_reduce(np.pad(np.abs(np.diff(v, axis=axis)), width), BRICK_SIZE, np.maximum))
    return _directional(g, np.linalg.inv(J))


def slope_variations(v: np.ndarray, box_to_world: np.ndarray) -> np.ndarray:
    """Per brick (z, y, x) of ``v``: ``V ≥`` the total variation of ``ds/dt`` of the
    trilinear interpolant along any unit-speed chord through the brick, its jumps at
    cell faces and the clamped half voxels' edges included.

    Within a cell ``s`` is a cubic along the chord, ``s'' = Σ_{a≠b} w_a w_b ∂_a∂_b s``
    (``w = J⁻¹d``; ``∂_a∂_b s`` a blend of the cell's mixed differences ``M_ab``), and
    the chord's extent along each index axis is at most ``BRICK_SIZE``: ``∫|s''| ≤
    BRICK_SIZE·Σ_a |w_a| Σ_{b≠a} M_ab``. At a face across axis ``a`` the slope jumps by
    ``w_a`` times a blend of second differences (``M_aa``), and the chord crosses at most
    ``BRICK_SIZE + 1`` such faces. So ``V = (BRICK_SIZE + 1)·max ‖J⁻ᵀ(±R)‖``,
    ``R_a = M_aa + Σ_{b≠a} M_ab``. Between two crossings of a level the slope changes
    sign: the slopes ``v_i`` at a level's crossings along the chord sum to at most
    ``G + V/2`` (:func:`brick_rates`)."""
    v = np.asarray(v, np.float64)
    J = np.asarray(box_to_world, np.float64)[:3, :3] * (2.0 / np.array(v.shape[::-1], np.float64))
    reduce = lambda x: dilated_brick_reduce(x, BRICK_SIZE, np.maximum)
    second, mixed = [], {}
    for a in (2, 1, 0):                                # x, y, z (array axes 2, 1, 0)
        width = [(0, 0)] * 3
        width[a] = (1, 1)                              # the slope is 0 beyond the half voxels
        second.append(reduce(np.abs(np.diff(np.pad(np.diff(v, axis=a), width), axis=a))))
    for a, b in ((2, 1), (2, 0), (1, 0)):              # xy, xz, yz
        m = np.abs(np.diff(np.diff(v, axis=a), axis=b))
        width = [(0, 0)] * 3
        width[a] = width[b] = (0, 1)
        mixed[a, b] = mixed[b, a] = reduce(np.pad(m, width))
    axes = (2, 1, 0)
    R = [second[i] + sum(mixed[a, b] for b in axes if b != a) for i, a in enumerate(axes)]
    return (BRICK_SIZE + 1) * _directional(R, np.linalg.inv(J))


def face_slopes(v: np.ndarray, box_to_world: np.ndarray) -> list:
    """Per face of the box (``(axis, side)``, axis 0, 1, 2 for x, y, z), per brick on it
    (arrays with one brick along the axis): ``(axis, lo, hi, G_along, g_across)``, the
    range of the face's voxel layer, the largest slope along the face (a unit-speed
    ray's, world units) and the largest difference across it, between the face's
    layer and the next (per index step).

    Lookups clamp: within half a voxel of a face the interpolant is constant across
    it, so where a chord ends on a face its value moves only along the face; and a ray
    crossing that half voxel's inner edge meets a kink, the slope across the face
    switching from 0 to the difference between the layers."""
    v = np.asarray(v, np.float64)
    J = np.asarray(box_to_world, np.float64)[:3, :3] * (2.0 / np.array(v.shape[::-1], np.float64))
    inverse = np.linalg.inv(J)
    reduce = lambda x, how=np.maximum: dilated_brick_reduce(x, BRICK_SIZE, how)
    faces = []
    for axis in range(3):
        ax = 2 - axis                                  # its array axis (z, y, x order)
        n = v.shape[ax]
        for side, inner in ((0, min(1, n - 1)), (n - 1, max(n - 2, 0))):
            layer = np.take(v, [side], axis=ax)
            across = np.abs(np.take(v, [inner], axis=ax) - layer)
            g = []
            for other in range(3):                     # x, y, z
                oax = 2 - other
                if other == axis or v.shape[oax] == 1:
                    g.append(np.zeros(reduce(layer).shape))
                    continue
                width = [(0, 0)] * 3
                width[oax] = (0, 1)
                g.append(reduce(np.pad(np.abs(np.diff(layer, axis=oax)), width)))
            faces.append((axis, reduce(layer, np.minimum), reduce(layer), _directional(g, inverse), reduce(across)))
    return faces


# ------------------------------------------------------------------ the transfer function

def tf_pieces(u, σ, c):
    """A classification given at its breakpoints ``(u, σ, c)`` (sorted; a jump: a
    breakpoint listed twice, left value first), constant beyond its ends and beyond
    [0, 1] (the value clamps), as numpy arrays: pieces ``(lo, hi, |σ'|, |c'|)`` and
    breakpoints ``(u, kink σ, kink c, jump σ, jump c)`` (a kink: the change of slope;
    colour: the largest over its channels)."""
    u, σ = np.asarray(u, np.float64), np.asarray(σ, np.float64)
    c = np.asarray(c, np.float64).reshape(len(u), -1)
    rows = [(x, s, col) for x, s, col in zip(u, σ, c) if 0.0 <= x <= 1.0]
    for end in (0.0, 1.0):                 # the clamp's kinks: the value stops at 0 and 1
        if not any(x == end for x, _, _ in rows):
            value = (np.interp(end, u, σ), np.array([np.interp(end, u, c[:, k]) for k in range(c.shape[1])]))
            rows.insert(0 if end == 0.0 else len(rows), (end, *value))
    pieces, jumps = [], {}
    for (x0, s0, c0), (x1, s1, c1) in zip(rows[:-1], rows[1:]):
        if x1 > x0:
            pieces.append((x0, x1, (s1 - s0) / (x1 - x0), (c1 - c0) / (x1 - x0)))
        else:
            jumps[x0] = (abs(s1 - s0), float(np.max(np.abs(c1 - c0))))
    points = []
    for x in sorted({r[0] for r in rows}):
        left = [p for p in pieces if p[1] == x]
        right = [p for p in pieces if p[0] == x]
        zero = (0.0, np.zeros(c.shape[1]))
        sl, cl = (left[0][2], left[0][3]) if left else zero
        sr, cr = (right[0][2], right[0][3]) if right else zero
        points.append((x, abs(sr - sl), float(np.max(np.abs(cr - cl))), *jumps.get(x, (0.0, 0.0))))
    pieces = np.array([(a, b, abs(s), float(np.max(np.abs(k)))) for a, b, s, k in pieces]).reshape(-1, 4)
    return pieces, np.array(points).reshape(-1, 5)


#: Bricks × pieces evaluated at once by :func:`brick_rates` (its temporaries' size).
CHUNK = 1 << 22


#: Crossings of one level along a chord through a brick, at most: a cubic per cell (at
#: most 3 roots), in at most ``1 + 3·BRICK_SIZE`` cells (one more per face crossed).
CROSSINGS_PER_BRICK = 3 * (1 + 3 * BRICK_SIZE)


def brick_rates(lo, hi, G, table, C, V=None):
    """Per brick with values in ``[lo, hi]``, ``|ds/dt| ≤ G`` and the variation of
    ``ds/dt`` along a chord at most ``V`` (:func:`slope_variations`; None: 0, the faces'
    rates, whose kinks are not used): ``(C|σ'|, σ|c'|, kinks, jumps, σ_min, σ_max)``,
    bounds of the terms of the module's docstring. A level's crossings along a chord
    have slopes summing to at most ``G + V/2`` (each kink costs its slope jump times
    the crossing's slope) and number at most :data:`CROSSINGS_PER_BRICK` (each jump
    costs its height). ``table``: ``(u, σ, c)`` at the breakpoints, or None for a
    medium whose extinction is its value and which does not emit."""
    zero = np.zeros_like(G)
    if table is None:                      # σ = s, c = 0
        return C * G, zero, zero, zero, np.maximum(lo, 0.0), np.maximum(hi, 0.0)
    V = zero if V is None else V
    pieces, points = tf_pieces(*table)
    if lo.size * len(pieces) > CHUNK:      # bricks × pieces temporaries: in parts
        k = max(CHUNK // len(pieces), 1)
        parts = [brick_rates(lo.ravel()[i:i + k], hi.ravel()[i:i + k], G.ravel()[i:i + k], table, C,
                             V.ravel()[i:i + k])
                 for i in range(0, lo.size, k)]
        return tuple(np.concatenate(p).reshape(lo.shape) for p in zip(*parts))
    u, σ = np.asarray(table[0], np.float64), np.asarray(table[1], np.float64)
    a, b = np.clip(lo, 0.0, 1.0)[..., None], np.clip(hi, 0.0, 1.0)[..., None]
    over = (pieces[:, 0] <= b) & (pieces[:, 1] >= a)                      # pieces the brick's values reach
    S_σ = np.max(np.where(over, pieces[:, 2], 0.0), axis=-1)
    S_c = np.max(np.where(over, pieces[:, 3], 0.0), axis=-1)
    # A breakpoint is crossed only where the value passes it: strictly inside the brick's
    # range (the data's maximum touching 1, the top of the range, crosses nothing)
    inside = (points[:, 0] > lo[..., None]) & (points[:, 0] < hi[..., None])
    # At a crossing the value is the breakpoint's: a colour kink costs σ there (the larger
    # side of a jump), not the brick's largest σ
    σ_at = np.array([max(np.interp(x, u, σ), np.max(σ[u == x], initial=-np.inf)) for x in points[:, 0]])
    kinks = np.sum(np.where(inside, C * points[:, 1] + σ_at * points[:, 2], 0.0), axis=-1)
    jumps = np.sum(np.where(inside, C * points[:, 3] + σ_at * points[:, 4], 0.0), axis=-1)
    # σ over [lo, hi]: at its ends and at the breakpoints inside (both sides of a jump)
    at_ends = np.stack([np.interp(a[..., 0], u, σ), np.interp(b[..., 0], u, σ)], -1)
    within = (u >= a) & (u <= b)
    σ_max = np.maximum(at_ends.max(-1), np.max(np.where(within, σ, -np.inf), axis=-1))
    σ_min = np.minimum(at_ends.min(-1), np.min(np.where(within, σ, np.inf), axis=-1))
    return (C * S_σ * G, σ_max * S_c * G, kinks * (G + 0.5 * V), CROSSINGS_PER_BRICK * 0.5 * jumps, σ_min, σ_max)


# ------------------------------------------------------------------ along rays

def line_maxima(per_brick, per_length, σ_min, brick_to_world, from_outside=False):
    """The largest sums along a line through the brick grid, in any of the 26 lattice
    directions from any brick (``from_outside``: from a brick where the line enters the
    grid, rays that start outside the box), of each array of ``per_brick`` (a term per
    crossing of a brick) and of each ``f(ℓ)`` of ``per_length`` (functions of ``ℓ``, the
    line's length in a brick, giving an array of bricks); each brick weighted by the
    least transmittance in front of it, ``exp(-Σ σ_min ℓ)``. Sums by doubling: the sum
    over ``2k`` bricks from ``b`` is that over ``k`` plus, attenuated, that over the ``k``
    from ``b + k·v``."""
    n = max(σ_min.shape)
    best = np.zeros(len(per_brick) + len(per_length))
    for v in itertools.product((-1, 0, 1), repeat=3):         # (z, y, x) steps
        if v == (0, 0, 0):
            continue
        ℓ = float(np.linalg.norm(brick_to_world @ np.array(v[::-1], np.float64)))
        sums = [np.asarray(p, np.float64) for p in per_brick] + [np.asarray(f(ℓ), np.float64) for f in per_length]
        through = np.exp(-σ_min * ℓ)                          # transmittance across k bricks
        k = 1
        while k < n:
            sums = [s + through * _shifted(s, v, k) for s in sums]
            through = through * _shifted(through, v, k)
            k *= 2
        if from_outside:       # the line's first brick: the one before it is outside the grid
            entering = _shifted(np.ones_like(σ_min), tuple(-x for x in v), 1) == 0.0
            sums = [np.where(entering, s, 0.0) for s in sums]
        best = np.maximum(best, [s.max() for s in sums])
    return best


def _shifted(a, v, k):
    """``a`` at ``b + k·v`` for each brick ``b`` (0 outside the grid)."""
    out = np.zeros_like(a)
    src, dst = [], []
    for step, n in zip(v, a.shape):
        s = step * k
        if abs(s) >= n:
            return out
        src.append(slice(max(s, 0), n + min(s, 0)))
        dst.append(slice(max(-s, 0), n + min(-s, 0)))
    out[tuple(dst)] = a[tuple(src)]
    return out


def _bound(a, b, D, Δ):
    """The step and float32 terms at step ``Δ``."""
    return a * Δ * Δ + b * Δ + FLOAT32_PER_STEP * D / Δ


def _least(a, b, D, max_step):
    """The step in ``(0, max_step]`` where :func:`_bound` is least (it is convex: a
    bisection, in log scale, on its derivative)."""
    lo, hi = 1e-12 * max_step, max_step
    for _ in range(200):
        mid = math.sqrt(lo * hi)
        lo, hi = (mid, hi) if 2.0 * a * mid + b < FLOAT32_PER_STEP * D / (mid * mid) else (lo, mid)
    return hi


def largest_step(a, b, D, budget, max_step):
    """The largest ``Δ ≤ max_step`` with ``aΔ² + bΔ + FLOAT32_PER_STEP·D/Δ ≤ budget``,
    or None where no step reaches it (the float32 floor)."""
    if _bound(a, b, D, max_step) <= budget:
        return max_step
    lo, hi = _least(a, b, D, max_step), max_step
    if _bound(a, b, D, lo) > budget:
        return None
    for _ in range(200):                   # increasing from the least bound on
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if _bound(a, b, D, mid) <= budget else (lo, mid)
    return lo


def floor_of(a, b, D, max_step):
    """The least bound of the step and float32 terms over all steps (what no step beats)."""
    return _bound(a, b, D, _least(a, b, D, max_step))


# ------------------------------------------------------------------ a scene's volumes

class VolumeBound:
    """The data side of one volume's bound (kept across transfer-function edits):
    per brick the value's range and its slope bound ``G``, from its voxels."""

    def __init__(self, voxels: np.ndarray, box_to_world: np.ndarray):
        voxels = np.asarray(voxels, np.float64)
        if voxels.ndim == 3:
            voxels = voxels[..., None]
        self.shape = voxels.shape[:3]
        self.G = np.max([value_slopes(voxels[..., k], box_to_world) for k in range(voxels.shape[3])], axis=0)
        self.V = np.max([slope_variations(voxels[..., k], box_to_world) for k in range(voxels.shape[3])], axis=0)
        self.lo = dilated_brick_reduce(voxels.min(axis=3), BRICK_SIZE, np.minimum)
        self.hi = dilated_brick_reduce(voxels.max(axis=3), BRICK_SIZE, np.maximum)
        J = np.asarray(box_to_world, np.float64)[:3, :3] * (2.0 / np.array(self.shape[::-1], np.float64))
        self.brick_to_world = J * BRICK_SIZE
        self.index_per_world = np.linalg.inv(J)
        per_channel = [face_slopes(voxels[..., k], box_to_world) for k in range(voxels.shape[3])]
        self.faces = [(f[0][0], np.min([c[1] for c in f], axis=0), np.max([c[2] for c in f], axis=0),
                       np.max([c[3] for c in f], axis=0), np.max([c[4] for c in f], axis=0))
                      for f in zip(*per_channel)]

    def coefficients(self, table, C, entry_anywhere=True):
        """``(a, b, D)`` under the classification ``table``: the step terms (see
        :func:`brick_rates` and the module's docstring) and the length ``D`` over which
        float32 round-off accumulates, the transmittance-weighted length of the
        longest line through bricks that are not empty (a step of zero extinction
        rounds nothing: ``α = 0``, ``e⁰ = 1``).

        The end terms are taken on the box's faces, where rays enter and leave (the
        slopes along the faces, :func:`face_slopes`), unless ``entry_anywhere`` (a
        camera inside, a cut): then over all bricks. Every chord's ends also cross the
        clamped half voxels' kinks, up to three at each end. ``∫ T σ·σ|c'| dt`` is at
        most ``max σ|c'|`` (as ``∫ T σ ≤ 1``) and at most the sum along the line of
        ``σ|c'|·(1 - e^{-σ_max ℓ})`` per brick, attenuated in front."""
        slope_σ, slope_c, kinks, jumps, σ_min, σ_max = brick_rates(self.lo, self.hi, self.G, table, C, self.V)
        occupied = σ_max > 0.0
        kink, jump, D, inside = line_maxima(
            [kinks, jumps], [lambda ℓ: occupied * ℓ, lambda ℓ: slope_c * -np.expm1(-σ_max * ℓ)],
            σ_min, self.brick_to_world, from_outside=not entry_anywhere)
        ends = float(np.max(slope_σ + slope_c))
        across = np.zeros(3)                   # per axis: (C|σ_TF'| + σ|c_TF'|)·(difference across)
        along = 0.0
        for axis, lo, hi, G_along, g_across in self.faces:
            rates = brick_rates(lo, hi, G_along, table, C)
            along = max(along, float(np.max(rates[0] + rates[1])))
            rates = brick_rates(lo, hi, g_across, table, C)
            across[axis] = max(across[axis], float(np.max(rates[0] + rates[1])))
        if not entry_anywhere:
            ends = along
        # the kinks at one end: Σ_a across_a·|w_a|, w = J⁻¹d, at most max over signs ‖J⁻ᵀ(±across)‖
        clamp = max(float(np.linalg.norm(across * np.array([1.0, sy, sz]) @ self.index_per_world))
                    for sy, sz in itertools.product((1.0, -1.0), repeat=2))
        smooth = 2.0 * ends + min(float(np.max(slope_c)), inside)
        return smooth / 24.0 + (2.0 * clamp + kink) / 12.0, jump, D


def _medium_field(medium):
    """``(voxels in the classification's value, classification table or None, key)`` of
    a medium behind the EA interface, or None for one without voxels (homogeneous:
    exact at any step). The key changes with the voxels' values
    (:meth:`~mitvol.media.protocol.EAMedium.value_version`)."""
    key = medium.value_version()
    if key is None:
        return None
    table = medium.segment_table()
    if table is not None:
        u, σ, c = (np.array(x, np.float64) for x in table)
        table = (u, σ, c.reshape(len(u), -1))
        if not medium.linear_between_breakpoints:
            table = _sampled(medium, table)
    return medium.value_voxels, table, key


#: Samples of ``σ(u)`` between the breakpoints where it is not linear between them.
ALPHA_SAMPLES = 511


def _sampled(medium, table):
    """``table`` with the classification sampled between the breakpoints as well, for a
    medium not linear between them: with ``opacity_unit = "alpha"`` the extinction
    ``-ln(1 - α)/Δt₀`` of a linear ``α`` is convex between two points, steeper than its
    chord (a fixed number of samples: the evaluation compiles once)."""
    x = np.linspace(0.0, 1.0, ALPHA_SAMPLES + 2)[1:-1]
    σx, cx = medium.classify_value(mi.Float(x))
    σx, cx = np.array(σx, np.float64).ravel(), np.array(cx, np.float64).T
    u, σ, c = table
    order = np.lexsort((np.r_[np.zeros(len(u)), np.ones(len(x))], np.r_[u, x]))    # a jump's rows first
    return np.r_[u, x][order], np.r_[σ, σx][order], np.vstack([c, cx])[order]


def choose(volumes, tolerance: float, L_bg: float, cache: dict, entry_anywhere: bool = True) -> Choice:
    """The step and threshold for ``volumes`` (``raymarch``'s, of one render) to meet
    ``tolerance`` in front of a background of at most ``L_bg``; ``entry_anywhere``: rays
    may start or be cut inside a volume (see :meth:`VolumeBound.coefficients`). ``cache``
    keeps each medium's :class:`VolumeBound` across renders (until its data, range or
    box change), the coefficients of each transfer function seen with it, and the last
    choice (returned again, as a copy, while nothing it depends on changes)."""
    fields = []
    for v in volumes:
        field = _medium_field(v.medium)
        if field is None:
            continue
        if v.to_world is None or v.medium.value_ranges(v.to_world) is None:
            raise ValueError(f"raymarch: tolerance = {tolerance:g} needs grid volumes that fill their cube: "
                             f"volume {v.shape.id()!r} does not (expected a cube whose grid fills it)")
        fields.append((v, *field))
    C = max([L_bg] + [float(np.max(t[2])) for _, _, t, _ in fields if t is not None])
    ε_end = TERMINATION_SHARE * tolerance
    threshold = 1.0 if C <= 0.0 else max(1.0 - ε_end / C, 0.5)
    if not fields:                                         # homogeneous media: exact at any step
        return Choice(math.inf, threshold, 0.0, 0.0, C, 0.0, ε_end)
    a = b = D = 0.0
    max_step = math.inf
    keys = [tolerance, L_bg, entry_anywhere]
    for v, voxels, table, key in fields:
        key = (key, np.asarray(v.to_world, np.float64).tobytes())
        if id(v.medium) not in cache or cache[id(v.medium)][0] != key:    # new data: a new bound
            cache[id(v.medium)] = (key, VolumeBound(voxels(), v.to_world), {})
        _, bound, per_tf = cache[id(v.medium)]
        terms = (None if table is None else tuple(np.asarray(t).tobytes() for t in table), C, entry_anywhere)
        if terms not in per_tf:                            # the transfer function's side, per edit
            per_tf[terms] = bound.coefficients(table, C, entry_anywhere)
        av, bv, Dv = per_tf[terms]
        keys.append((key, terms))
        a, b, D = a + av, b + bv, D + Dv * C        # F was measured at C = 1: round-off scales with C
        max_step = min(max_step, MAX_STEP_VOXELS * 2.0 * v.default_step)
    keys = (tuple(keys), max_step)
    if "choice" in cache and cache["choice"][0] == keys:  # nothing changed: no bisection again
        return dataclasses.replace(cache["choice"][1])
    budget = tolerance - ε_end
    step = largest_step(a, b, D, budget, max_step)
    if step is None:
        least = floor_of(a, b, D, max_step) + ε_end
        raise ValueError(f"raymarch: tolerance = {tolerance:g} is invalid for this scene: below its float32 "
                         f"floor (the bound reaches {least:.3g} at best): expected tolerance >= {least:.3g}")
    bound = _bound(a, b, D, step) + ε_end
    # The probes' reference: the bound's step for a share of the budget, or where the
    # bound is least if that share is below the float32 floor
    reference = largest_step(a, b, D, REFERENCE_SHARE * budget, max_step) or _least(a, b, D, max_step)
    ε_ref = REFERENCE_TERMINATION * tolerance           # the reference terminates later
    choice = Choice(step, threshold, a, b, C, D, bound, bound_step=step, reference_step=reference,
                    reference_threshold=1.0 if C <= 0.0 else max(1.0 - ε_ref / C, 0.5),
                    reference_bound=_bound(a, b, D, reference) + ε_ref,
                    max_step=max_step, entry_anywhere=entry_anywhere, key=keys)
    cache["choice"] = keys, choice
    return dataclasses.replace(choice)


def rays_start_outside(scene, volumes) -> bool:
    """Whether every camera ray of ``scene`` starts outside every volume's box: the
    sensors are perspective cameras whose eye is farther from each box than ten times
    their near clip (rays start up to ``near_clip / cos`` beyond the eye)."""
    for sensor in scene.sensors():
        if sensor.class_name() != "PerspectiveCamera":
            return False
        eye = host_values(sensor.world_transform().matrix)[:3, 3]
        reach = 10.0 * float(sensor.near_clip())
        for v in volumes:
            if v.to_world is None:
                return False
            m = np.asarray(v.to_world, np.float64)
            local = np.linalg.solve(m[:3, :3], eye - m[:3, 3])
            # a point at local distance g beyond the faces is at least g·σ_min(M) away in the world
            if (np.max(np.abs(local)) - 1.0) * np.linalg.svd(m[:3, :3], compute_uv=False).min() <= reach:
                return False
    return True


def background_bound(scene, hidden: bool) -> float:
    """The brightest radiance behind the volumes: the environment's (a ``constant``
    one, or an ``envmap``'s largest texel), 0 when hidden or absent; refused for
    anything else, whose radiance the bound cannot know."""
    env = scene.environment()
    if hidden or env is None:
        return 0.0
    name = env.class_name()
    params = mi.traverse(env)
    if "Constant" in name and "radiance.value" in params.keys():
        return float(np.max(host_values(params["radiance.value"])))
    if "Constant" in name:
        si = dr.zeros(mi.SurfaceInteraction3f)
        si.wi = mi.Vector3f(0.0, 0.0, 1.0)
        return float(np.max(np.array(env.eval(si))))
    if "data" in params.keys():
        scale = float(dr.slice(params["scale"])) if "scale" in params.keys() else 1.0
        return float(np.max(np.array(params["data"]))) * scale
    raise ValueError(f"raymarch: tolerance needs an environment it can bound: found {name} "
                     "(expected a constant or envmap environment, or none)")
