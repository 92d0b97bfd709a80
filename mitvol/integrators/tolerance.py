r"""The step and the early-termination threshold that ``raymarch``'s ``tolerance``
chooses: small numpy functions, called once per render (cached) and by the tests.

A pixel's error (jitter off, the midpoint rule) is bounded by three terms,

.. math::

    |L - L_Δ| \le \underbrace{a Δ^2 + b Δ}_{\text{step}}
               + \underbrace{(1 - θ)\,C}_{\text{termination}}
               + \underbrace{F\,N}_{\text{float32}},

``C = max(c_max, L_bg)``, ``N = D/Δ`` steps along the longest chord ``D``, ``F`` the
float32 error per step (:data:`FLOAT32_PER_STEP`, measured). ``a`` and ``b`` come
from the data and the transfer function, per brick of 8³ voxels (docs/raymarch.md,
"Choosing the step from a tolerance", derives them):

* ``m`` per unit length, the integrand's second derivative along any ray,
  ``m = C σ'' + 2|c'|(|σ'| + σ²) + σ|c''|`` with ``σ' = S_σ G``, ``σ'' = S_σ H``
  (``S``: the transfer function's largest slope over the brick's values; ``G``, ``H``:
  bounds of the value's first and second derivative along a ray, from the voxels);
* per crossing of a transfer-function kink (slope jump ``J``): ``(C J_σ + σ J_c) G``;
* per crossing of a jump (two points at one value, of height ``K``): ``(C K_σ + σ K_c)/2``.

``a = max_lines Σ T (m ℓ/24 + kinks/8)`` and ``b = max_lines Σ T·jumps`` over lines
through the brick grid in the 26 lattice directions, where ``T = exp(-Σ σ_min ℓ)`` is
the least transmittance in front (:func:`line_maxima`). The largest ``Δ`` meeting
``tolerance`` is then solved for (:func:`largest_step`).
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import drjit as dr
import mitsuba as mi
import numpy as np

from ..skipping import BRICK_SIZE, dilated_brick_reduce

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
    chord ``D``, and the bound at the chosen step."""
    step: float
    threshold: float
    a: float
    b: float
    C: float
    D: float
    bound: float


# ------------------------------------------------------------------ the data

def value_derivatives(v: np.ndarray, box_to_world: np.ndarray):
    """Per brick (z, y, x) of ``v`` (voxels ``(z, y, x)``, the value), bounds along any
    unit-speed ray through the box ``box_to_world·[-1, 1]³`` that the grid fills:
    ``G ≥ |ds/dt|`` and ``H ≥ |d²s/dt²|`` of the trilinear interpolant.

    ``G``: the interpolant's slope along an index axis is a blend of the forward
    differences on the cell's edges (exact bound). ``H``: no pure second derivative
    inside a cell; the mixed ones are the cell's mixed differences; the slope jumps
    at cell faces (and at the clamped half voxel by the faces) are counted as second
    differences spread over a voxel (their mean over a ray)."""
    v = np.asarray(v, np.float64)
    J = np.asarray(box_to_world, np.float64)[:3, :3] * (2.0 / np.array(v.shape[::-1], np.float64))
    Jinv = np.abs(np.linalg.inv(J))                    # index velocity per world velocity, in x, y, z
    reduce = lambda a: dilated_brick_reduce(np.abs(a), BRICK_SIZE, np.maximum)

    def pad(a, axis):                                  # one cell fewer than voxels: pad with 0
        width = [(0, 0)] * 3
        width[axis] = (0, 1)
        return np.pad(a, width)

    g = [reduce(pad(np.diff(v, axis=2 - i), 2 - i)) for i in range(3)]           # x, y, z
    edge = np.pad(v, 1, mode="edge")
    second = [reduce(np.diff(edge, 2, axis=2 - i)[tuple(slice(1, -1) if k != 2 - i else slice(None)
                                                       for k in range(3))]) for i in range(3)]
    mixed = {}
    for i, j in ((0, 1), (0, 2), (1, 2)):
        a = np.diff(np.diff(v, axis=2 - i), axis=2 - j)
        mixed[i, j] = reduce(pad(pad(a, 2 - i), 2 - j))

    # |ds/dt| = |Σ g_a w_a| with w = J⁻¹d: its largest value over unit d is
    # max over signs of ‖J⁻ᵀ(±g)‖ (|J⁻¹| elementwise bounds it for any sign pattern)
    shape = g[0].shape
    G = np.zeros(shape)
    for signs in itertools.product((1.0, -1.0), repeat=2):
        e = np.stack([g[0], signs[0] * g[1], signs[1] * g[2]], -1)
        G = np.maximum(G, np.linalg.norm(e @ np.linalg.inv(J), axis=-1))
    Hm = np.zeros(shape + (3, 3))
    for i in range(3):
        Hm[..., i, i] = second[i]
    for (i, j), a in mixed.items():
        Hm[..., i, j] = Hm[..., j, i] = a
    # |wᵀHw| ≤ |d|ᵀ|J⁻¹|ᵀ|H||J⁻¹||d| ≤ its largest eigenvalue (a non-negative matrix)
    H = np.linalg.eigvalsh(np.einsum("ai,...ab,bj->...ij", Jinv, Hm, Jinv))[..., -1]
    return G, H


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


def brick_rates(lo, hi, G, table, C):
    """Per brick with values in ``[lo, hi]`` and ``|ds/dt| ≤ G``: ``(C|σ'|, σ|c'|,
    kinks, jumps, σ_min)``, bounds of the terms of the module's docstring.
    ``table``: ``(u, σ, c)`` at the breakpoints, or None for a medium whose extinction
    is its value and which does not emit."""
    zero = np.zeros_like(G)
    if table is None:                      # σ = s, c = 0
        return C * G, zero, zero, zero, np.maximum(lo, 0.0)
    pieces, points = tf_pieces(*table)
    u, σ = np.asarray(table[0], np.float64), np.asarray(table[1], np.float64)
    a, b = np.clip(lo, 0.0, 1.0)[..., None], np.clip(hi, 0.0, 1.0)[..., None]
    over = (pieces[:, 0] <= b) & (pieces[:, 1] >= a)                      # pieces the brick's values reach
    S_σ = np.max(np.where(over, pieces[:, 2], 0.0), axis=-1)
    S_c = np.max(np.where(over, pieces[:, 3], 0.0), axis=-1)
    inside = (points[:, 0] >= a) & (points[:, 0] <= b)
    kink_σ, kink_c, jump_σ, jump_c = (np.sum(np.where(inside, points[:, k], 0.0), axis=-1) for k in range(1, 5))
    # σ over [lo, hi]: at its ends and at the breakpoints inside (both sides of a jump)
    at_ends = np.stack([np.interp(a[..., 0], u, σ), np.interp(b[..., 0], u, σ)], -1)
    within = (u >= a) & (u <= b)
    σ_max = np.maximum(at_ends.max(-1), np.max(np.where(within, σ, -np.inf), axis=-1))
    σ_min = np.minimum(at_ends.min(-1), np.min(np.where(within, σ, np.inf), axis=-1))
    return (C * S_σ * G, σ_max * S_c * G, (C * kink_σ + σ_max * kink_c) * G,
            0.5 * (C * jump_σ + σ_max * jump_c), σ_min)


# ------------------------------------------------------------------ along rays

def line_maxima(per_length, per_brick, σ_min, brick_to_world):
    """The largest sums along a line through the brick grid, in any of the 26 lattice
    directions from any brick, of ``per_length·ℓ`` and of each array of ``per_brick``
    (per crossing of a brick), each brick weighted by the least transmittance in front
    of it, ``exp(-Σ σ_min ℓ)`` (``ℓ``: the line's length in a brick). Sums by doubling:
    the sum over ``2k`` bricks from ``b`` is that over ``k`` plus, attenuated, that over
    the ``k`` from ``b + k·v``."""
    n = max(per_length.shape)
    best = np.zeros(1 + len(per_brick))
    for v in itertools.product((-1, 0, 1), repeat=3):         # (z, y, x) steps
        if v == (0, 0, 0):
            continue
        ℓ = float(np.linalg.norm(brick_to_world @ np.array(v[::-1], np.float64)))
        sums = [per_length * ℓ] + [np.asarray(p, np.float64) for p in per_brick]
        through = np.exp(-σ_min * ℓ)                          # transmittance across k bricks
        k = 1
        while k < n:
            sums = [s + through * _shifted(s, v, k) for s in sums]
            through = through * _shifted(through, v, k)
            k *= 2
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


def largest_step(a, b, D, budget, max_step):
    """The largest ``Δ ≤ max_step`` with ``aΔ² + bΔ + FLOAT32_PER_STEP·D/Δ ≤ budget``,
    or None where no step reaches it (the float32 floor)."""
    f = lambda Δ: a * Δ * Δ + b * Δ + FLOAT32_PER_STEP * D / Δ
    if f(max_step) <= budget:
        return max_step
    # f is convex: from its minimum (a bisection on f') up to where it meets the budget
    lo, hi = 1e-12 * max_step, max_step
    for _ in range(200):
        mid = math.sqrt(lo * hi)
        if 2.0 * a * mid + b - FLOAT32_PER_STEP * D / (mid * mid) < 0.0:
            lo = mid
        else:
            hi = mid
    best = hi
    if f(best) > budget:
        return None
    lo, hi = best, max_step
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if f(mid) <= budget else (lo, mid)
    return lo


def floor_of(a, b, D, max_step):
    """The least bound of the step and float32 terms over all steps (what no step beats)."""
    lo, hi = 1e-12 * max_step, max_step
    for _ in range(200):
        mid = math.sqrt(lo * hi)
        if 2.0 * a * mid + b - FLOAT32_PER_STEP * D / (mid * mid) < 0.0:
            lo = mid
        else:
            hi = mid
    return a * hi * hi + b * hi + FLOAT32_PER_STEP * D / hi


# ------------------------------------------------------------------ a scene's volumes

class VolumeBound:
    """The data side of one volume's bound (kept across transfer-function edits):
    per brick the value's range and ``G``, ``H``, from its voxels."""

    def __init__(self, voxels: np.ndarray, box_to_world: np.ndarray):
        voxels = np.asarray(voxels, np.float64)
        if voxels.ndim == 3:
            voxels = voxels[..., None]
        self.shape = voxels.shape[:3]
        G, H = zip(*(value_derivatives(voxels[..., k], box_to_world) for k in range(voxels.shape[3])))
        self.G, self.H = np.max(G, axis=0), np.max(H, axis=0)
        self.lo = dilated_brick_reduce(voxels.min(axis=3), BRICK_SIZE, np.minimum)
        self.hi = dilated_brick_reduce(voxels.max(axis=3), BRICK_SIZE, np.maximum)
        J = np.asarray(box_to_world, np.float64)[:3, :3] * (2.0 / np.array(self.shape[::-1], np.float64))
        self.brick_to_world = J * BRICK_SIZE

    def coefficients(self, table, C):
        """``(a, b)`` of the step terms under the classification ``table`` (see
        :func:`brick_rates` and the module's docstring)."""
        slope_σ, slope_c, kinks, jumps, σ_min = brick_rates(self.lo, self.hi, self.G, table, C)
        _, kink, jump = line_maxima(np.zeros_like(σ_min), [kinks, jumps], σ_min, self.brick_to_world)
        ends = float(np.max(slope_σ + slope_c))
        return (2.0 * ends + float(np.max(slope_c))) / 24.0 + kink / 12.0, jump


def _medium_field(medium):
    """``(voxels in the classification's value, classification table or None, key)`` of
    a medium behind the EA interface, or None for one without voxels (homogeneous:
    exact at any step). The key changes with the data and the value's range."""
    table = medium.segment_table()
    volume = getattr(medium, "volume", None)
    if volume is None or "data" not in mi.traverse(volume).keys():
        return None
    data = mi.traverse(volume)["data"]
    if table is not None:                                  # classified: u = (v - lo)/(hi - lo)
        lo, hi = float(dr.slice(medium.range_min)), float(dr.slice(medium.range_max))
        u, σ, c = (np.array(x, np.float64) for x in table)
        return ((lambda: (dr.detach(data).numpy().astype(np.float64) - lo) / (hi - lo)),
                (u, σ, c.reshape(len(u), -1)), (data.array.index, lo, hi))
    params = mi.traverse(medium.medium)
    scale = float(dr.slice(params["scale"])) if "scale" in params.keys() else 1.0
    return (lambda: dr.detach(data).numpy().astype(np.float64) * scale), None, (data.array.index, scale)


def choose(volumes, tolerance: float, L_bg: float, cache: dict) -> Choice:
    """The step and threshold for ``volumes`` (``raymarch``'s, of one render) to meet
    ``tolerance`` in front of a background of at most ``L_bg``. ``cache`` keeps each
    medium's :class:`VolumeBound` across renders (until its data, range or box change)
    and the coefficients of each transfer function seen with it."""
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
    for v, voxels, table, key in fields:
        key = (key, np.asarray(v.to_world, np.float64).tobytes())
        if id(v.medium) not in cache or cache[id(v.medium)][0] != key:    # new data: a new bound
            cache[id(v.medium)] = (key, VolumeBound(voxels(), v.to_world), {})
        _, bound, per_tf = cache[id(v.medium)]
        terms = (None if table is None else tuple(np.asarray(t).tobytes() for t in table), C)
        if terms not in per_tf:                            # the transfer function's side, per edit
            per_tf[terms] = bound.coefficients(table, C)
        av, bv = per_tf[terms]
        a, b, D = a + av, b + bv, D + v.diagonal
        max_step = min(max_step, MAX_STEP_VOXELS * 2.0 * v.default_step)
    budget = tolerance - ε_end
    step = largest_step(a, b, D, budget, max_step)
    if step is None:
        least = floor_of(a, b, D, max_step) + ε_end
        raise ValueError(f"raymarch: tolerance = {tolerance:g} is invalid for this scene: below its float32 "
                         f"floor (the bound reaches {least:.3g} at best): expected tolerance >= {least:.3g}")
    bound = a * step * step + b * step + FLOAT32_PER_STEP * D / step + ε_end
    return Choice(step, threshold, a, b, C, D, bound)


def background_bound(scene, hidden: bool) -> float:
    """The brightest radiance behind the volumes: the environment's (a ``constant``
    one, or an ``envmap``'s largest texel), 0 when hidden or absent; refused for
    anything else, whose radiance the bound cannot know."""
    env = scene.environment()
    if hidden or env is None:
        return 0.0
    name = env.class_name()
    params = mi.traverse(env)
    if "Constant" in name:
        si = dr.zeros(mi.SurfaceInteraction3f)
        si.wi = mi.Vector3f(0.0, 0.0, 1.0)
        return float(np.max(np.array(env.eval(si))))
    if "data" in params.keys():
        scale = float(dr.slice(params["scale"])) if "scale" in params.keys() else 1.0
        return float(np.max(np.array(params["data"]))) * scale
    raise ValueError(f"raymarch: tolerance needs an environment it can bound: found {name} "
                     "(expected a constant or envmap environment, or none)")
