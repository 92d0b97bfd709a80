"""The emission–absorption interface: everything the marcher asks of a medium.

The ``raymarch`` integrator talks to media through this interface alone. mitvol's
own media (``classified``) implement it themselves; Mitsuba's media
(``homogeneous``, ``heterogeneous``) are wrapped by
:class:`~mitvol.media.mitsuba_media.MitsubaMedium`. :func:`as_ea_medium` gives
either. A new medium implements :class:`EAMedium` and is a ``mi.Medium`` too
(absorbing, albedo 0), so that ``volpath`` renders its transmittance.

==============================  ===============================================================
member                          what
==============================  ===============================================================
``grey``                        the extinction is the same in every channel: the marcher
                                composites one transmittance (a third of the work)
``eval_ea(p, ctx, active)``     ``(σ, c)``: extinction (``Float`` if grey, else a spectrum)
                                and emitted colour (``Color3f``) at world points ``p``
``voxel_resolution()``          ``(nx, ny, nz)`` of the grid behind the medium, or None: the
                                default step is half the smallest voxel
``brick_grid(box_to_world)``    a :class:`~mitvol.skipping.BrickGrid` of the bricks whose
                                extinction is zero, in the frame of the box
                                ``box_to_world·[-1, 1]³``; None where the grid does not fill
                                that box or has no voxels (every step is then sampled). A
                                grid that is a piece of one filling the box may give a
                                window of the whole grid's bricks, exact where its lookups
                                are the whole grid's (``classified``'s ``piece_offset``)
``eval_value(p, active)``       the scalar field the medium is built on (normalised intensity
                                ``u`` of ``classified``; the extinction of Mitsuba's media):
                                what projection modes (MIP, average) and iso-surfaces see
``eval_value_gradient(p, …)``   ``(value, ∇value)`` in world units (shading, iso normals)
``value_ranges(box_to_world)``  per brick (z, y, x), ``(low, high)`` numpy bounds of
                                ``eval_value`` over the brick's trilinear footprint (skipping
                                in any mode), or None as for ``brick_grid``
``breakpoints()``               the values of ``eval_value`` where the classification's
                                pieces meet (a transfer function's control points), sorted:
                                between two, ``σ`` and ``c`` are polynomials of the value
                                (exact segment integration); empty for a linear medium
``value_of_data(x)``            a value in the data's units (an iso-value in HU) as a value of
                                ``eval_value``
``value_colour(w, active)``     the medium's colour map at ``w ∈ [0, 1]`` (``Color3f``): how
                                projection modes colour a windowed value
``shade_surface(c, g, p, …)``   colour ``c`` of a surface point ``p`` with value gradient ``g``,
                                lit as the medium shades (iso-surfaces)
``classify_value(s, active)``   ``(σ, c)`` of a value ``s``, without a lookup (exact segment
                                integration classifies the values at a step's ends)
``segment_table()``             the classification at its breakpoints as Dr.Jit arrays
                                ``(s, σ, c)`` (a jump: the breakpoint twice), or None for a
                                medium linear in its value
``linear_between_breakpoints``  ``σ`` and ``c`` are linear in the value between consecutive
                                breakpoints: ``segment_table()`` is then the classification
                                itself (False: opacity as per-sample alpha, convex between)
``value_voxels()``              numpy float64 ``(z, y, x, channels)``: the grid's voxels as
                                values of ``eval_value`` (per channel for a medium whose
                                channels classify apart: Mitsuba's RGB extinction), or None
                                without a grid (``tolerance``'s bound reads it)
``value_version()``             a hashable key that changes whenever ``value_voxels()`` would
                                (new data, range or scale), None without a grid
``grid_frame(box_to_world)``    the map (``Matrix4f``, opaque) from world points to voxel
                                coordinates of the medium's grid where the grid fills the
                                box, else None: the marcher hands it back in ``ctx.to_grid``
                                while sampling that box, so the medium may read voxels itself
``read_brick(index, halo)``     numpy voxels of brick ``index = (bz, by, bx)`` of
                                ``BRICK_SIZE³`` with ``halo`` voxels around it (clamped to
                                the grid), the raw data: a piece for distributed rendering
==============================  ===============================================================

Optional (the marcher asks with ``getattr``; a medium without them is marched plainly):

==============================  ===============================================================
``splits_ea()``                 whether ``eval_ea`` is offered in two halves, for the
                                software-pipelined march (``raymarch``'s ``march_pipelined``:
                                each iteration reads the next step's value while it
                                classifies the step before); ``classified``: post-classified
                                and unshaded
``ea_value(p, ctx, active)``    the first half: the value at ``p`` that ``eval_ea`` interpolates
``eval_ea_from(p, v, ctx, …)``  the second: ``eval_ea(p, ctx, active)`` bit for bit from
                                ``v = ea_value(p, ctx, active)``
==============================  ===============================================================

``ctx`` is an :class:`EAContext`: what a medium may need beyond the point.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

from .mitsuba_media import MitsubaMedium


class EAContext:
    """What the marcher knows at a sample besides its position.

    ``wo``: unit direction from the sample towards the ray origin (the viewer);
    ``wavelengths``: the ray's wavelengths; ``scene``: the scene being rendered;
    ``lights``: the scene's lights as prepared once per render by the integrator;
    ``to_grid``: the medium's own ``grid_frame`` for the box being sampled, or None.
    Built at trace time: a medium that ignores it compiles to the same kernel.
    """

    def __init__(self, wo, wavelengths, scene=None, lights=None, to_grid=None):
        self.wo = wo
        self.wavelengths = wavelengths
        self.scene = scene
        self.lights = lights
        self.to_grid = to_grid

    def in_grid(self, to_grid) -> "EAContext":
        """The same context while sampling a volume whose grid frame is ``to_grid``."""
        if to_grid is self.to_grid:
            return self
        return EAContext(self.wo, self.wavelengths, self.scene, self.lights, to_grid)


@runtime_checkable
class EAMedium(Protocol):
    """The emission–absorption interface (see the module's table)."""

    @property
    def grey(self) -> bool: ...

    def eval_ea(self, p, ctx: EAContext, active): ...

    def voxel_resolution(self): ...

    def brick_grid(self, box_to_world): ...

    def eval_value(self, p, active=True): ...

    def eval_value_gradient(self, p, active=True): ...

    def value_ranges(self, box_to_world): ...

    def breakpoints(self): ...

    def value_of_data(self, x: float) -> float: ...

    def value_colour(self, w, active=True): ...

    def shade_surface(self, c, gradient, p, ctx, active=True): ...

    def classify_value(self, s, active=True): ...

    def segment_table(self): ...

    @property
    def linear_between_breakpoints(self) -> bool: ...

    def value_voxels(self): ...

    def value_version(self): ...

    def grid_frame(self, box_to_world): ...

    def read_brick(self, index, halo: int = 1): ...


def as_ea_medium(medium, wrappers: dict | None = None, name: str = "") -> EAMedium:
    """``medium`` as the marcher sees it: mitvol's media as they are, Mitsuba's
    wrapped (one wrapper per medium in ``wrappers``, which keeps their caches;
    ``name`` names the shape in the wrapper's warnings)."""
    if isinstance(medium, EAMedium):
        return medium
    if wrappers is None:
        return MitsubaMedium(medium, name)
    if id(medium) not in wrappers:
        wrappers[id(medium)] = MitsubaMedium(medium, name)
    return wrappers[id(medium)]
