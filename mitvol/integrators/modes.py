r"""The rendering modes of ``raymarch`` other than emission–absorption compositing.

All march the same step lattice as ``composite`` (steps of ``step_size`` sampled at
``u_seg + (k + ξ)·Δt``, cut at the volume's entry and exit) through one volume, and
read the medium's *value* ``s`` (:meth:`~mitvol.media.protocol.EAMedium.eval_value`:
the normalised intensity ``u`` of ``classified``, the extinction of Mitsuba's media):

=================  ==========================================================================
mode               per ray
=================  ==========================================================================
``mip``            ``max s`` over the samples and the chord's two ends (maximum intensity
                   projection)
``minip``          ``min s`` over the samples and the chord's two ends
``average``        ``Σ s·Δ / chord``: the mean of ``s`` over the chord, by length (midpoint rule)
``attenuated_mip`` ``max s·exp(-a·W)``, ``W`` the integral of the windowed value ``w`` before
                   the sample, in voxel lengths (napari's / vispy's ``attenuated_mip``, with its
                   per-sample sum replaced by the integral so that it does not change with the
                   step; ``a`` = ``attenuation``)
``additive``       ``Σ α·c`` over the samples, ``α = 1 - e^{-σΔ}`` (napari's colour sum): light
                   added without occlusion
``iso``            the crossings of ``s`` with up to four iso-values (data units), each
                   refined to float32 by bisection between the two samples that bracket
                   it, shaded with the medium's ``blinn_phong`` (or a headlight ``|n·ω|``)
                   at the exact gradient, composited front to back with its colour and
                   opacity, nearest first
=================  ==========================================================================

A projected value ``v`` is shown through the window ``[window_min, window_max]`` (value
units; default: the volume's value range) as ``w = clamp((v - min)/(max - min))``, coloured
by the medium's colour map at ``w`` (a ``classified`` medium's transfer-function colour; grey
for Mitsuba's media). Alpha: 1 where a ray crosses the volume (the projection covers its
footprint), else the background's; ``additive`` has alpha ``min(Σα, 1)`` and adds the
background behind ``1 - min(Σα, 1)``; ``iso`` has alpha ``iso_opacity`` on a hit.

Empty-space skipping stays exact: bricks are left out only where their samples cannot
change the image — ``mip``/``attenuated_mip``: bricks whose values stay at or below
``window_min`` (their samples clamp to ``w = 0`` and never beat a sample above it);
``minip``: at or above ``window_max``; ``average``: bricks whose value is exactly 0
(``s·Δ`` adds nothing; the chord is measured, not summed); ``additive``: the composite
bricks (zero extinction); ``iso``: none (a crossing may lie between the last sample
before a skipped brick and the first after it).
"""

from __future__ import annotations

import math
import types

import drjit as dr
import mitsuba as mi
import numpy as np

from ..compositing import step_opacity
from ..geometry import box_edge_lengths
from ..skipping import BrickGrid, leap
from .segments import colour_to_spectrum, owned, sample_media, segments, step_end

MODES = ("composite", "mip", "minip", "average", "attenuated_mip", "additive", "iso")

#: Iso-surfaces a scene may give: iso_value and iso_value_1 … iso_value_3.
MAX_ISO_SURFACES = 4

#: Bisection steps refining an iso-surface crossing: 2^-24 of a step, float32's resolution.
ISO_BISECTIONS = 24


def check_mode(mode: str) -> str:
    if mode not in MODES:
        raise ValueError(f'raymarch: mode = "{mode}" is invalid: expected one of {", ".join(MODES)}')
    return mode


def mode_bricks(mode: str, medium, box_to_world, window) -> BrickGrid | None:
    """The bricks a ``mode`` may leap over (see the module docstring), or None."""
    if mode == "iso" or box_to_world is None:
        return None
    if mode == "additive":
        return medium.brick_grid(box_to_world)
    ranges = medium.value_ranges(box_to_world)
    res = medium.voxel_resolution()
    if ranges is None or res is None:
        return None
    lo, hi = ranges
    if mode in ("mip", "attenuated_mip"):
        occupied = hi > window[0]
    elif mode == "minip":
        occupied = lo < window[1]
    else:                                         # average
        occupied = (lo != 0.0) | (hi != 0.0)
    return BrickGrid(occupied, (res[2], res[1], res[0]))


def window_value(v, window_min, window_max):
    """``w = clamp((v - min)/(max - min), 0, 1)`` (NaN-free: an infinite ``v`` of a
    ray that took no sample clamps)."""
    return dr.clip((v - window_min) / (window_max - window_min), 0.0, 1.0)


@dr.syntax
def march_projection(mode, volume, ray, ξ, Δt, t_surface, active, ctx, bricks, window_min, window_max,
                     attenuation, voxel, clipping=None, own=None):
    """One of the projection modes along ``ray`` through ``volume``: ``(m, L, A, entered)``
    with ``m`` the projected value before the window (``additive``: ``L`` the colour sum
    and ``A`` the summed opacity). ``own`` (a :class:`~.segments.Clipping` with an own
    box; ``mip``, ``minip``, ``average``: ``Clipping.OWN_MODES``): a sort-last part's share, over the samples
    (and chord ends) it owns on the whole lattice: ``max``/``min`` of them, or their
    ``Σ s·Δ`` over the whole chord (the parts' shares add up to the average)."""
    march, t_begin, o, u0s, u1s, u_end = segments([volume], ray, active, t_surface, clipping)
    u, u_seg, k = mi.Float(0.0), mi.Float(0.0), mi.Float(0.0)
    m = mi.Float(math.inf if mode == "minip" else (0.0 if mode == "average" else -math.inf))
    ray_local = bricks.local_ray(volume.to_local, o, ray.d) if bricks is not None else None
    inv_Δt = 1.0 / Δt
    inv_voxel = 1.0 / voxel
    medium = volume.medium
    if dr.hint(mode in ("mip", "minip"), mode="scalar"):
        # The chord's two ends too: where a cut or the box's face bounds the field, the
        # extremum sits there, and half a step inside it a sample misses it (first order)
        points = [o, o + u_end * ray.d]
        ends = [medium.eval_value(q, march) for q in points]
        extremum = dr.maximum if mode == "mip" else dr.minimum
        if dr.hint(own is not None, mode="scalar"):
            # Each end is one part's (the own boxes are closed at the volume's faces)
            ends = [dr.select(owned(volume, own.own, points[i]), ends[i], m) for i in (0, 1)]
        m = dr.select(march, extremum(m, extremum(ends[0], ends[1])), m)

    # Sort-last: march only the lattice's steps around the owned part (as the composite march)
    k_stop = None
    if dr.hint(own is not None, mode="scalar"):
        k, k_stop, owns = own.own_steps(volume, o, ray.d, Δt)
        u = dr.minimum(k * Δt, u_end)
        march &= owns

    # The loop's state is what it changes: the lattice's place, the mask and the mode's
    # own sums (``acc``). What it only reads sits behind one namespace (not traversed):
    # @dr.syntax makes every name the loop reads loop state, and Dr.Jit then recorded the
    # loop twice to drop the 56 of its 61 variables that never change.
    if dr.hint(mode == "additive", mode="scalar"):
        acc = (mi.Spectrum(0.0), mi.Float(0.0))            # L, A: the colour and opacity sums
    elif dr.hint(mode == "attenuated_mip", mode="scalar"):
        acc = (m, mi.Float(0.0))                           # m, W: ∫ w ds so far, in voxels
    else:
        acc = (m,)
    fixed = types.SimpleNamespace(u_end=u_end, u0s=u0s, u1s=u1s, Δt=Δt, ξ=ξ, bricks=bricks, ray_local=ray_local,
                                  inv_Δt=inv_Δt, o=o, d=ray.d, own=own, volume=volume, medium=medium,
                                  window_min=window_min, window_max=window_max, attenuation=attenuation,
                                  inv_voxel=inv_voxel, ctx=ctx, k_stop=k_stop)
    while dr.hint(march, label=f"raymarch ({mode})"):
        u_b, u_event, in_any = step_end(u, u_seg, k, fixed.Δt, fixed.u_end, fixed.u0s, fixed.u1s)
        Δ = u_b - u
        u_s = u + fixed.ξ * Δ
        skip = mi.Bool(False)
        if dr.hint(fixed.bricks is not None, mode="scalar"):
            skip, u_b, k = leap(fixed.bricks, fixed.ray_local, u_s, u_seg, k, fixed.Δt, fixed.inv_Δt, fixed.ξ, u_b,
                                u_event, march, in_any)
        p = fixed.o + u_s * fixed.d
        sampled = march & ~skip
        if dr.hint(fixed.own is not None, mode="scalar"):
            sampled &= owned(fixed.volume, fixed.own.own, p)
        if sampled:
            if dr.hint(mode == "additive", mode="scalar"):
                σ, c = sample_media([fixed.volume], fixed.u0s, fixed.u1s, p, u, fixed.ctx, sampled, False)
                α = step_opacity(σ * Δ)
                acc = (acc[0] + α * c, acc[1] + dr.mean(α))
            else:
                s = fixed.medium.eval_value(p, sampled)
                if dr.hint(mode == "mip", mode="scalar"):
                    acc = (dr.maximum(acc[0], s),)
                elif dr.hint(mode == "minip", mode="scalar"):
                    acc = (dr.minimum(acc[0], s),)
                elif dr.hint(mode == "average", mode="scalar"):
                    acc = (acc[0] + s * Δ,)
                else:                         # attenuated_mip
                    acc = (dr.maximum(acc[0], s * dr.exp(-fixed.attenuation * acc[1])),
                           acc[1] + window_value(s, fixed.window_min, fixed.window_max) * Δ * fixed.inv_voxel)
        at_event = u_b >= u_event
        u_seg = dr.select(at_event, u_b, u_seg)
        k = dr.select(at_event, 0.0, k + 1.0)
        u = mi.Float(u_b)
        march &= u < fixed.u_end
        if dr.hint(fixed.k_stop is not None, mode="scalar"):
            march &= k < fixed.k_stop

    L, A = (acc[0], acc[1]) if mode == "additive" else (mi.Spectrum(0.0), mi.Float(0.0))
    m = m if mode == "additive" else acc[0]
    entered = u_end > 0.0
    if dr.hint(mode == "average", mode="scalar"):
        m = m / dr.select(entered, u_end, 1.0)
    return m, L, A, entered


def _compare_swap(a, b):
    """``(a, b)`` ordered by their first entry (a crossing's position), per lane."""
    swap = a[0] > b[0]
    return ([dr.select(swap, y, x) for x, y in zip(a, b)],
            [dr.select(swap, x, y) for x, y in zip(a, b)])


@dr.syntax
def march_iso(volume, ray, ξ, Δt, t_surface, active, surfaces, ctx, threshold, clipping=None):
    """Iso-surfaces along ``ray``: every crossing of the medium's value with one of the
    ``surfaces`` (``[(level, colour, opacity)]``, levels in value units) is refined
    between the two samples that bracket it, shaded at the exact gradient there and
    composited front to back, nearest first (within a step too). Returns
    ``(L, T, t_first, hit)``: the surfaces' radiance, what they let through, the
    distance to the first crossing and whether there is one."""
    march, t_begin, o, u0s, u1s, u_end = segments([volume], ray, active, t_surface, clipping)
    medium = volume.medium
    u, u_seg, k = mi.Float(0.0), mi.Float(0.0), mi.Float(0.0)
    # The first sample of the march is at the volume's entry: a crossing between the
    # entry and the first lattice sample counts too
    u_prev = mi.Float(0.0)
    s_prev = medium.eval_value(o, march)
    L, T = mi.Spectrum(0.0), mi.Float(1.0)
    hit, u_first = mi.Bool(False), mi.Float(0.0)
    # What the loop only reads, behind one namespace (not traversed): see march_projection
    fixed = types.SimpleNamespace(u_end=u_end, u0s=u0s, u1s=u1s, Δt=Δt, ξ=ξ, o=o, d=ray.d, medium=medium,
                                  surfaces=surfaces, ctx=ctx, threshold=threshold)
    while dr.hint(march, label="raymarch (iso)"):
        u_b, u_event, in_any = step_end(u, u_seg, k, fixed.Δt, fixed.u_end, fixed.u0s, fixed.u1s)
        u_s = dr.select(u_b >= fixed.u_end, fixed.u_end, u + fixed.ξ * (u_b - u))   # the last sample: at the exit
        s = fixed.medium.eval_value(fixed.o + u_s * fixed.d, march)

        # ----------- Crossings in this step, each refined and shaded
        hits = []
        for level, colour, opacity in fixed.surfaces:
            below_prev, below = s_prev - level, s - level
            crossed = march & (((below_prev <= 0.0) & (below > 0.0)) | ((below_prev >= 0.0) & (below < 0.0)))
            u_x, c_x = mi.Float(math.inf), mi.Spectrum(0.0)
            if crossed:
                lo, hi, s_lo = mi.Float(u_prev), mi.Float(u_s), mi.Float(below_prev)
                for _ in range(ISO_BISECTIONS):          # unrolled: a fixed refinement
                    mid = 0.5 * (lo + hi)
                    s_mid = fixed.medium.eval_value(fixed.o + mid * fixed.d, crossed) - level
                    left = (s_mid > 0.0) != (s_lo > 0.0)
                    hi = dr.select(left, mid, hi)
                    lo = dr.select(left, lo, mid)
                    s_lo = dr.select(left, s_lo, s_mid)
                u_x = 0.5 * (lo + hi)
                p = fixed.o + u_x * fixed.d
                g = fixed.medium.eval_value_gradient(p, crossed)[1]
                c_x = colour_to_spectrum(fixed.medium.shade_surface(colour, g, p, fixed.ctx, crossed))
            hits.append([u_x, c_x, dr.select(crossed, opacity, 0.0)])

        # ----------- Nearest first: a compare-swap network on the crossings' positions
        for i in range(len(hits)):
            for j in range(len(hits) - 1 - i):
                hits[j], hits[j + 1] = _compare_swap(hits[j], hits[j + 1])
        for u_x, c_x, a_x in hits:
            L += T * a_x * c_x
            first = (u_x < math.inf) & ~hit
            u_first = dr.select(first, u_x, u_first)
            hit |= u_x < math.inf
            T *= 1.0 - a_x

        at_event = u_b >= u_event
        u_seg = dr.select(at_event, u_b, u_seg)
        k = dr.select(at_event, 0.0, k + 1.0)
        u = mi.Float(u_b)
        u_prev = mi.Float(u_s)
        s_prev = mi.Float(s)
        march &= (u < fixed.u_end) & (1.0 - T < fixed.threshold)
    return L, T, t_begin + u_first, hit


def value_range(medium, box_to_world) -> tuple[float, float]:
    """The volume's overall value range (the default window), from its brick bounds."""
    ranges = medium.value_ranges(box_to_world)
    if ranges is None:
        return 0.0, 1.0
    lo, hi = float(np.min(ranges[0])), float(np.max(ranges[1]))
    return (lo, hi) if hi > lo else (lo, lo + 1.0)


class ModeSettings:
    """``raymarch``'s ``mode`` (structural) and its parameters (opaque Dr.Jit values in
    ``mi.traverse``: editing them compiles nothing), with what each render derives
    from them (:meth:`prepare`): the window where not set, the mode's bricks, the
    iso-levels in the medium's value units."""

    def __init__(self, props):
        self.mode = check_mode(str(props.get("mode", "composite")))
        window = [props.get("window_min", None), props.get("window_max", None)]
        self.auto_window = [w is None for w in window]
        self.window_min = mi.Float(0.0 if window[0] is None else float(window[0]))
        self.window_max = mi.Float(1.0 if window[1] is None else float(window[1]))
        self.attenuation = mi.Float(float(props.get("attenuation", 0.05)))
        if self.mode == "iso" and "iso_value" not in props:
            raise ValueError('raymarch: mode = "iso" needs iso_value: the level of the surface, in the data\'s units')
        self.surfaces = []                  # (names, [level, colour, opacity]) per iso-surface
        for i in range(MAX_ISO_SURFACES):
            names = tuple(f"iso_{kind}{'' if i == 0 else f'_{i}'}" for kind in ("value", "colour", "opacity"))
            if i > 0 and names[0] not in props:
                continue
            colour = props.get(names[1], None)
            self.surfaces.append((names, [mi.Float(float(props.get(names[0], 0.0))),
                                          mi.Color3f(1.0) if colour is None else mi.Color3f(colour),
                                          mi.Float(float(props.get(names[2], 1.0)))]))
        self.bricks, self.iso, self.voxel = None, [], 1.0
        self._check()

    def _values(self):
        return [self.window_min, self.window_max, self.attenuation] + [v for _, vs in self.surfaces for v in vs]

    def _check(self):
        dr.make_opaque(*self._values())     # first: reading a colour literal would compile a kernel per edit
        lo, hi = float(dr.slice(self.window_min)), float(dr.slice(self.window_max))
        if not all(self.auto_window) and not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
            raise ValueError(f"raymarch: window [{lo:.7g}, {hi:.7g}] is invalid: expected finite "
                             "window_min < window_max")
        a = float(dr.slice(self.attenuation))
        if not (math.isfinite(a) and a >= 0.0):
            raise ValueError(f"raymarch: attenuation = {a} is invalid: expected a finite value >= 0")
        for (value, _, opacity), (v, _, o) in self.surfaces:
            o, v = float(dr.slice(o)), float(dr.slice(v))
            if not 0.0 <= o <= 1.0:
                raise ValueError(f"raymarch: {opacity} = {o} is invalid: expected a value in [0, 1]")
            if not math.isfinite(v):
                raise ValueError(f"raymarch: {value} = {v} is invalid: expected a finite value")

    def traverse(self, cb):
        if self.mode == "composite":
            return
        for name in ("window_min", "window_max", "attenuation"):
            cb.put(name, getattr(self, name), mi.ParamFlags.NonDifferentiable)
        for names, values in self.surfaces:
            for name, value in zip(names, values):
                cb.put(name, value, mi.ParamFlags.NonDifferentiable)

    def parameters_changed(self, keys):
        for k, name in enumerate(("window_min", "window_max")):
            if name in keys:
                self.auto_window[k] = False     # the user's from now on
        self._check()

    def prepare(self, volumes, skip_empty: bool):
        if len(volumes) != 1:
            raise ValueError(f'raymarch: mode = "{self.mode}" renders one volume: the scene has {len(volumes)}')
        v = volumes[0]
        lo, hi = value_range(v.medium, v.to_world)
        for k, (variable, value) in enumerate(((self.window_min, lo), (self.window_max, hi))):
            if self.auto_window[k] and float(dr.slice(variable)) != value:
                mi.set_property(variable, mi.Float(value))      # in place: traversed handles stay live
        self._check()
        window = (float(dr.slice(self.window_min)), float(dr.slice(self.window_max)))
        self.bricks = mode_bricks(self.mode, v.medium, v.to_world, window) if skip_empty else None
        self.iso = []
        for _, (value, colour, opacity) in self.surfaces:
            level = mi.Float(v.medium.value_of_data(float(dr.slice(value))))
            dr.make_opaque(level)
            self.iso.append((level, colour, opacity))
        res = v.medium.voxel_resolution()
        if res is not None and v.to_world is not None:
            self.voxel = float(np.min(box_edge_lengths(v.to_world) / np.asarray(res, np.float64)))
