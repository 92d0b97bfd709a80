r"""A float64 reference for the emission–absorption integral along given rays.

For a ray ``x(t) = o + t·d`` (unit ``d``) through a medium with extinction ``σ`` and
emitted colour ``c`` (per unit extinction),

    L = ∫₀ᴰ T(t) σ(t) c(t) dt + T(D) L_bg,        T(t) = exp(-τ(t)),  τ(t) = ∫₀ᵗ σ,

where ``[0, D]`` is the part of the ray inside the volume's box. This package
computes ``L``, ``T(D)`` and ``τ(D)`` with numpy alone (no Dr.Jit, no Mitsuba, no code
of mitvol's renderer), so that the renderer's error can be measured against it. Its
modules import numpy and the standard library only, and nothing outside this package
(a test loads it on its own and checks).

Modules, one job each
---------------------
* :mod:`.media`: the media (homogeneous, grid, classified, implicit) as float64 data.
* :mod:`.geometry`: the box ``to_world · [-1, 1]³``, its chords (slab test), affine helpers.
* :mod:`.lattice`: Mitsuba's ``gridvolume`` interpolant and its exact cubics on the
  lattice pieces of a ray.
* :mod:`.classification`: the piecewise-linear transfer function, and the split of a
  piece where the intensity crosses its control points.
* :mod:`.quadrature`: Gauss–Legendre rules, spectral integration, the emission term.
* :mod:`.integral`: :func:`integrate`, the chord and the solver per medium (and its cost).
* :mod:`.cameras`: rays of Mitsuba's ``perspective`` sensor, per pixel or sub-pixel.
* :mod:`.projections`: maximum, minimum and mean of the interpolant along rays, and
  the first crossing of a level (MIP, MinIP, average, iso-surfaces), exactly.
* :mod:`.polynomials`, :mod:`.ragged`, :mod:`.checks`: cubic arithmetic, per-ray
  bookkeeping of ragged lists, argument checks.

Typical use::

    from mitvol import reference as R
    medium = R.GridMedium(data, box_to_world, scale=4.0)
    o, d = R.pixel_rays(128, 128, R.look_at([0, 0, 4], [0, 0, 0], [0, 1, 0]), 40.0)
    ref = R.integrate(medium, o, d, background=1.0)      # ref.L, ref.T, ref.tau, ref.hit
"""

from __future__ import annotations

from .cameras import gauss_pixel_offsets, look_at, perspective_rays, pixel_rays, x_fov
from .classification import TransferFunction
from .geometry import box_chord, default_grid_to_world, scale, translate
from .integral import EAResult, integrate
from .lattice import grid_interpolate
from .media import ClassifiedMedium, GridMedium, HomogeneousMedium, ImplicitMedium
from .projections import crossing_count, first_crossing, project
from .shading import BlinnPhong, DirectionalLight, integrate_shaded

__all__ = [
    "TransferFunction", "HomogeneousMedium", "GridMedium", "ClassifiedMedium", "ImplicitMedium",
    "EAResult", "integrate", "box_chord", "grid_interpolate", "default_grid_to_world",
    "look_at", "x_fov", "perspective_rays", "pixel_rays", "gauss_pixel_offsets", "translate", "scale",
    "project", "first_crossing", "crossing_count", "BlinnPhong", "DirectionalLight", "integrate_shaded",
]
