"""The scene's lights as shading sees them: delta lights and a constant ambient.

The ``raymarch`` integrator builds one :class:`SceneLights` per render (a Python
object holding the emitters; nothing is traced) and hands it to mitvol's media in
``EAContext.lights``. Only a medium that shades calls :meth:`SceneLights.incident`
and :meth:`SceneLights.ambient`, so a scene without shading compiles the same
kernel with or without lights.

* ``directional``, ``point`` and ``spot`` emitters (delta lights) light a sample
  from one direction each: ``emitter.sample_direction(it, u)`` returns the unit
  direction towards the light (``ds.d``) and, the sampling density of a delta light
  being 1, its irradiance at ``it.p`` as the weight: a directional light's
  ``irradiance``, a point light's ``intensity / r²``, a spot light's falloff times
  that. The 2-D sample ``u`` is ignored by delta lights.
* A ``constant`` environment gives the ambient radiance ``L_a`` (its ``radiance``,
  read at trace time, so editing it needs no new kernel). Several add up.
* Other emitters (area lights, ``envmap``) do not light the volume: a warning says
  so, once per emitter, when a medium first shades.

The lights are not attenuated by the volume (local shading, no shadows).
"""

from __future__ import annotations

import warnings

import drjit as dr
import mitsuba as mi

#: Emitters already warned about (by id), so that a warning is given once.
_warned: set = set()


def _to_rgb(spectrum):
    """An RGB (or mono) variant's spectrum as ``mi.Color3f``; shading is defined in RGB."""
    if mi.is_spectral:
        raise RuntimeError(f"mitvol shading: variant '{mi.variant()}' is spectral: expected an "
                           "RGB or monochromatic variant (shading colours are RGB)")
    return mi.Color3f(spectrum)


class SceneLights:
    """The delta lights and the ambient radiance of a scene (see the module docstring)."""

    def __init__(self, scene: mi.Scene):
        self.delta = []       # directional, point, spot: one direction per sample
        self.ambient_emitters = []
        self.ignored = []
        for emitter in scene.emitters():
            flags = emitter.flags()
            if mi.has_flag(flags, mi.EmitterFlags.Delta):
                self.delta.append(emitter)
            elif emitter.class_name() == "ConstantBackgroundEmitter":
                self.ambient_emitters.append(emitter)
            else:
                self.ignored.append(emitter)

    def _warn_ignored(self):
        for emitter in self.ignored:
            if id(emitter) not in _warned:
                _warned.add(id(emitter))
                warnings.warn(f"mitvol shading: emitter \"{emitter.id()}\" ({emitter.class_name()}) "
                              "does not light volumes: shading uses directional, point and spot "
                              "lights and a constant environment")

    def incident(self, p, wavelengths, active=True):
        """``[(l, E)]``: per delta light, the unit direction from ``p`` towards it and its
        irradiance at ``p`` (``mi.Color3f``); zero where ``active`` is False."""
        self._warn_ignored()
        it = dr.zeros(mi.Interaction3f)
        it.p = p
        it.wavelengths = wavelengths
        u = mi.Point2f(0.5)
        out = []
        for emitter in self.delta:
            ds, E = emitter.sample_direction(it, u, active)
            out.append((ds.d, dr.select(active, _to_rgb(E), 0.0)))
        return out

    def ambient(self, wavelengths, active=True):
        """``L_a``: the summed radiance of the constant environments (``mi.Color3f``)."""
        L_a = mi.Color3f(0.0)
        if not self.ambient_emitters:
            return L_a
        si = dr.zeros(mi.SurfaceInteraction3f)
        si.wavelengths = wavelengths
        si.wi = mi.Vector3f(0.0, 0.0, 1.0)     # any direction: the radiance is constant
        for emitter in self.ambient_emitters:
            L_a += _to_rgb(emitter.eval(si, active))
        return L_a

    def __len__(self):
        return len(self.delta)
