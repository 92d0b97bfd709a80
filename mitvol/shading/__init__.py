"""Shading of volume samples by the scene's lights: Blinn–Phong with gradient normals.

* :mod:`.blinn_phong`: the Blinn–Phong terms as pure Dr.Jit functions and the
  ``blinn_phong`` plugin holding their coefficients (``shade(c, ∇v, p, ctx)``);
* :mod:`.lights`: :class:`SceneLights`, the scene's delta lights and constant
  ambient as the ``raymarch`` integrator hands them to media;
* :mod:`.gradient`: the field's gradient (analytic for implicit volumes, central
  differences for grids) and the normal ``n = -∇v/|∇v|``.

Shading is local: the lights are not attenuated by the volume (no shadows).
See ``docs/shading.md``.
"""
