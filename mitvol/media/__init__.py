"""Media as the ray marcher sees them: extinction and emitted colour at a point.

Two kinds of media live in a mitvol scene:

* Mitsuba's own (``homogeneous``, ``heterogeneous``): extinction ``σ_t`` only. The
  marcher reads it with ``get_scattering_coefficients`` and renders them purely
  absorbing (no emission, no scattering).
* mitvol's own media, which follow the *emission–absorption protocol*: a method
  ``eval_ea(p, ctx, active) -> (σ, c)`` giving the extinction (a ``Float`` or a
  spectrum) and the emitted colour (``Color3f``) at world points ``p``, and
  optionally ``voxel_resolution() -> (nx, ny, nz)`` for the default step size.
  ``ctx`` is an :class:`EAContext`: what a medium may need beyond the point (the
  direction towards the viewer, the scene's lights for shading).
  They are also ordinary Mitsuba media (absorbing, albedo 0), so Mitsuba's
  ``volpath`` renders their transmittance.
"""

from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np

from ..io.finite import finite_tensor


class EAContext:
    """What the marcher knows at a sample besides its position.

    ``wo``: unit direction from the sample towards the ray origin (the viewer);
    ``wavelengths``: the ray's wavelengths; ``scene``: the scene being rendered;
    ``lights``: the scene's lights as prepared once per render by the integrator
    (None until shading exists). Built at trace time: a medium that ignores it
    compiles to the same kernel as before.
    """

    def __init__(self, wo, wavelengths, scene=None, lights=None):
        self.wo = wo
        self.wavelengths = wavelengths
        self.scene = scene
        self.lights = lights


def has_emission(medium) -> bool:
    """Whether ``medium`` follows mitvol's emission–absorption protocol."""
    return hasattr(medium, "eval_ea")


def eval_ea(medium, p, ctx: EAContext, active, grey: bool = False):
    """Extinction ``σ`` and emitted colour ``c`` (a spectrum) of ``medium`` at ``p``.

    ``σ`` is a spectrum, or with ``grey`` (see :func:`grey_extinction`) one ``Float``
    for all channels: a third of the compositing work in the marcher.
    """
    if has_emission(medium):
        sigma, c = medium.eval_ea(p, ctx, active)
        sigma = mi.Float(sigma) if grey else mi.Spectrum(sigma)
        return sigma, colour_to_spectrum(c)
    mei = dr.zeros(mi.MediumInteraction3f)
    mei.p = p
    mei.wavelengths = ctx.wavelengths
    _, _, sigma_t = medium.get_scattering_coefficients(mei, active)
    return (sigma_t[0] if grey else sigma_t), mi.Spectrum(0.0)


def grey_extinction(medium) -> bool:
    """Whether ``medium``'s extinction is the same in every channel, known without
    evaluating it: mitvol's media that say so, and Mitsuba grid media with a
    one-channel ``sigma_t`` grid."""
    if has_emission(medium):
        return not getattr(medium, "m_has_spectral_extinction", True)
    volume = extinction_volume(medium)
    return volume is not None and volume.channel_count() == 1


def colour_to_spectrum(c):
    """An RGB colour in the active variant's ``Spectrum``: itself in RGB variants,
    its luminance in monochrome ones."""
    if mi.is_rgb:
        return mi.Spectrum(c)
    return mi.Spectrum(mi.luminance(mi.Color3f(c)))


def voxel_resolution(medium):
    """``(nx, ny, nz)`` of the grid behind ``medium``, or None for a medium without one."""
    if hasattr(medium, "voxel_resolution"):
        return medium.voxel_resolution()
    if medium.is_homogeneous():
        return None
    params = mi.traverse(medium)
    for key in params.keys():
        if key.endswith("sigma_t.data"):
            shape = params[key].shape        # (z, y, x, channels)
            return int(shape[2]), int(shape[1]), int(shape[0])
    return None


def extinction_volume(medium):
    """The grid volume behind a Mitsuba medium's ``sigma_t``, or None."""
    if has_emission(medium) or medium.is_homogeneous():
        return None
    params = mi.traverse(medium)
    for key in params.keys():
        if key.endswith("sigma_t.data"):
            return params.properties[key][2]      # the object that owns the parameter
    return None


def replace_nonfinite(medium, checked: set) -> None:
    """Non-finite voxels of a Mitsuba grid medium's extinction replaced in place (see
    :mod:`mitvol.io.finite`), once per version of its data (``checked`` holds the
    versions seen). mitvol's own media do it when their data is loaded."""
    volume = extinction_volume(medium)
    if volume is None:
        return
    params = mi.traverse(volume)
    data = params["data"]
    if data.array.index in checked:
        return
    clean = finite_tensor(data, "raymarch: sigma_t data")
    if clean is not None:
        params["data"] = clean
        params.update()
        data = params["data"]
    checked.add(data.array.index)


def scatters(medium) -> bool:
    """Whether a Mitsuba medium has a non-zero albedo somewhere (mitvol ignores it)."""
    if has_emission(medium):
        return False
    params = mi.traverse(medium)
    for key in params.keys():
        if key.split(".")[0] == "albedo":
            if np.max(np.array(params[key])) > 0.0:
                return True
    return False
