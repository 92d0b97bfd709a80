"""Media as the ray marcher sees them: extinction and emitted colour at a point.

The marcher talks to every medium through one interface, the emission–absorption
protocol of :mod:`mitvol.media.protocol`. mitvol's own media implement it
(:mod:`mitvol.media.classified`, whose two classification orders live in
:mod:`mitvol.media.classification`); Mitsuba's own media are wrapped by
:mod:`mitvol.media.mitsuba_media` (absorbing only). :func:`as_ea_medium` gives
either.
"""

from __future__ import annotations

from .protocol import EAContext, EAMedium, as_ea_medium

__all__ = ["EAContext", "EAMedium", "as_ea_medium", "voxel_resolution"]


def voxel_resolution(medium):
    """``(nx, ny, nz)`` of the grid behind ``medium``, or None for a medium without one."""
    return as_ea_medium(medium).voxel_resolution()
