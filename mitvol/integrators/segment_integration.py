r"""Exact integration of a piecewise-linear transfer function within each step
(``raymarch``'s ``integration = "segments"``; pre-integration, Engel et al. 2001,
without its tables).

Within a step of length ``Δ`` the value is taken as linear between the step's two end
samples, ``s(x) = s_a + (s_b - s_a)·x``. The step is split where that line crosses
the transfer function's breakpoints (:meth:`~mitvol.media.protocol.EAMedium.segment_table`);
on each piece of length ``ℓ`` the extinction and the colour are linear,
``σ(y) = σ₀ + (σ₁ - σ₀)·y``, ``c(y) = c₀ + (c₁ - c₀)·y``, so

.. math::

    τ = ℓ·\frac{σ₀ + σ₁}{2}, \qquad
    E = ℓ \int_0^1 σ(y)\,c(y)\,e^{-ℓ(σ₀ y + (σ₁ - σ₀) y²/2)}\,dy,

the transmittance exactly and the emission by a 4-point Gauss–Legendre rule on a
piece whose integrand is smooth (its error falls as ``(ℓσ)⁸``; below 1e-7 for
``ℓσ < 1``). A jump of the transfer function (two control points at one position)
is a breakpoint listed twice: a piece of zero length between its two sides.

At most ``MAX_CROSSINGS`` (4) breakpoints are split at per step; beyond them the rest
of the step is one piece from the 4th breakpoint to the step's end (a sample-based
error, as the midpoint rule's). One lookup per step (the end value is the next start);
no jitter (the lattice starts at the entry); no empty-space skipping; composite mode of
one unshaded, post-classified volume (or a Mitsuba medium, whose extinction is its
value: trapezoidal transmittance, exact for a linear field).

The linear model ignores that the trilinear field is a cubic along the ray: its
deviation within a step is at most ``Δ²/8·max|s''|`` (second order), the error the
benchmark's convergence orders measure.
"""

from __future__ import annotations

import types

import drjit as dr
import mitsuba as mi

from .segments import colour_to_spectrum, segments, step_end

#: Breakpoints split at per step (see the module docstring).
MAX_CROSSINGS = 4

#: Gauss–Legendre nodes and weights on [0, 1] (4 points: exact for degree 7).
_GL_X = (0.0694318442029737, 0.3300094782075719, 0.6699905217924281, 0.9305681557970263)
_GL_W = (0.1739274225687269, 0.3260725774312731, 0.3260725774312731, 0.1739274225687269)


def piece_terms(σ0, σ1, c0, c1, ℓ):
    """``(E, τ)`` of a piece of length ``ℓ`` with linear ``σ`` and ``c`` (module docstring)."""
    dσ, dc = σ1 - σ0, c1 - c0
    E = mi.Color3f(0.0)
    for x, w in zip(_GL_X, _GL_W):
        σ = σ0 + dσ * x
        E += (w * σ * dr.exp(-ℓ * (σ0 * x + 0.5 * dσ * x * x))) * (c0 + dc * x)
    return E * ℓ, ℓ * 0.5 * (σ0 + σ1)


def crossed_breakpoints(positions, n: int, lo, hi):
    """The breakpoints a step whose value runs between ``lo`` and ``hi`` crosses: those
    with ``lo < b < hi``, of the ``n`` sorted ``positions``. Returns ``(first, count)``:
    their indices are ``first … first + count − 1``. A breakpoint at ``lo`` or ``hi``
    is the step's end, not a crossing, and a flat step (``lo = hi``) crosses none."""
    first = dr.binary_search(0, n, lambda i: dr.gather(mi.Float, positions, i) <= lo)
    end = dr.binary_search(0, n, lambda i: dr.gather(mi.Float, positions, i) < hi)
    # A flat step on a breakpoint b gives end = first - 1: the unsigned difference would
    # wrap round to four billion crossings, read from far outside the table
    return first, dr.select(end > first, mi.UInt32(end - first), 0)


@dr.syntax
def march_segments(volume, ray, Δt, t_surface, active, threshold, clipping=None):
    """Composite along ``ray`` through ``volume`` with exact integration per step:
    ``(L, T, o, u_end, t_begin, u)``: the volume's radiance and transmittance, the
    entry point, the chord's length, the distance to the entry and where the march
    stopped."""
    march, t_begin, o, u0s, u1s, u_end = segments([volume], ray, active, t_surface, clipping)
    medium = volume.medium
    table = medium.segment_table()
    n = 0 if table is None else dr.width(table[0])
    u, u_seg, k = mi.Float(0.0), mi.Float(0.0), mi.Float(0.0)
    s_a = medium.eval_value(o, march)
    σ_a, c_a = medium.classify_value(s_a, march)
    L, T = mi.Color3f(0.0), mi.Float(1.0)
    # What the loop only reads, behind one namespace (not traversed): @dr.syntax makes
    # every name the loop reads loop state, and Dr.Jit then recorded the loop twice to
    # drop the 44 of its 57 variables that never change
    fixed = types.SimpleNamespace(Δt=Δt, u_end=u_end, u0s=u0s, u1s=u1s, medium=medium, o=o, d=ray.d, table=table,
                                  n=n, threshold=threshold)
    while dr.hint(march, label="raymarch (segments)"):
        u_b, u_event, in_any = step_end(u, u_seg, k, fixed.Δt, fixed.u_end, fixed.u0s, fixed.u1s)
        Δ = u_b - u
        s_b = fixed.medium.eval_value(fixed.o + u_b * fixed.d, march)
        σ_b, c_b = fixed.medium.classify_value(s_b, march)

        # ----------- Pieces: the step cut where s(x) crosses the breakpoints
        x_p, σ_p, c_p = mi.Float(0.0), mi.Float(σ_a), mi.Color3f(c_a)
        if dr.hint(fixed.n > 0, mode="scalar"):
            positions, σ_table, c_table = fixed.table
            i_lo, count = crossed_breakpoints(positions, fixed.n, dr.minimum(s_a, s_b), dr.maximum(s_a, s_b))
            rising = s_b > s_a
            inv = 1.0 / dr.select(s_b != s_a, s_b - s_a, 1.0)
            for j in range(MAX_CROSSINGS):
                take = march & (count > j)
                index = dr.select(rising, i_lo + j, i_lo + count - 1 - j)
                b = dr.gather(mi.Float, positions, index, take)
                σ_j = dr.gather(mi.Float, σ_table, index, take)
                c_j = dr.gather(mi.Color3f, c_table, index, take)
                x_j = dr.clip((b - s_a) * inv, x_p, 1.0)
                E, τ = piece_terms(σ_p, σ_j, c_p, c_j, (x_j - x_p) * Δ)
                L += dr.select(take, T * E, 0.0)
                T *= dr.select(take, dr.exp(-τ), 1.0)
                x_p = dr.select(take, x_j, x_p)
                σ_p = dr.select(take, σ_j, σ_p)
                c_p = dr.select(take, c_j, c_p)
        E, τ = piece_terms(σ_p, σ_b, c_p, c_b, (1.0 - x_p) * Δ)
        L += dr.select(march, T * E, 0.0)
        T *= dr.select(march, dr.exp(-τ), 1.0)

        s_a, σ_a, c_a = mi.Float(s_b), mi.Float(σ_b), mi.Color3f(c_b)
        at_event = u_b >= u_event
        u_seg = dr.select(at_event, u_b, u_seg)
        k = dr.select(at_event, 0.0, k + 1.0)
        u = mi.Float(u_b)
        march &= (u < fixed.u_end) & (1.0 - T < fixed.threshold)
    return colour_to_spectrum(L), T, o, u_end, t_begin, u


def check_segment_medium(volumes) -> None:
    """Refuse what exact segment integration does not handle, by name."""
    if len(volumes) != 1:
        raise ValueError(f'raymarch: integration = "segments" renders one volume: the scene has {len(volumes)}')
    medium = volumes[0].medium
    if getattr(medium, "shading", None) is not None:
        raise ValueError('raymarch: integration = "segments" integrates unshaded media: this medium has '
                         '"shading" (use integration = "midpoint")')
    if getattr(medium, "classification", "post") != "post":
        raise ValueError('raymarch: integration = "segments" needs classification = "post" (it integrates '
                         "the transfer function of the interpolated value)")

