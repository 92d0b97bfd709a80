"""Blinn–Phong shading of a volume sample: the terms as small pure functions, and
the ``blinn_phong`` plugin that holds their coefficients.

At a sample with classified colour ``c``, shading normal ``n``, unit direction
``v`` towards the viewer, ambient radiance ``L_a`` and lights ``j`` with unit
direction ``l_j`` towards the light and irradiance ``E_j``::

    C = k_a·c·L_a + Σ_j [ k_d·c·E_j·max(n·l_j, 0) + k_s·E_j·max(n·h_j, 0)^α·[n·l_j > 0] ],
    h_j = normalize(l_j + v).

This is Blinn's half-vector form. The original renderer's report wrote the Phong
form ``(r·v)^α`` (``r`` the mirrored light direction) under the name Blinn–Phong;
the two give different highlights (for the same ``α`` the Blinn highlight is wider,
roughly as Phong's with ``α/4``).

The specular term is gated by ``n·l > 0``: a light below the surface's horizon
gives no highlight (OpenGL's convention; without it a light behind an object
would still put a highlight on its rim, where ``n·h > 0`` although ``n·l < 0``).
The specular colour is the light's, not the sample's.
"""

from __future__ import annotations

import drjit as dr
import mitsuba as mi


def half_vector(l, v):
    """``h = normalize(l + v)``; the zero vector where ``l = -v`` (a light exactly
    opposite the viewer), which leaves no highlight rather than a NaN."""
    s = l + v
    s2 = dr.squared_norm(s)
    ok = s2 > 1e-12
    return dr.select(ok, s * dr.rsqrt(dr.select(ok, s2, 1.0)), 0.0)


def ambient_term(k_a, c, L_a):
    """``k_a·c·L_a``."""
    return k_a * c * L_a


def diffuse_term(k_d, c, E, n_dot_l):
    """``k_d·c·E·max(n·l, 0)`` (``fmax``: a NaN cosine counts as 0)."""
    return k_d * c * E * dr.fmax(n_dot_l, 0.0)


def specular_term(k_s, E, n_dot_h, n_dot_l, shininess):
    """``k_s·E·max(n·h, 0)^α`` where ``n·l > 0``, else 0.

    ``max(n·h, 0)^α`` is evaluated only where ``n·h > 0``: ``dr.power`` is
    ``exp2(α·log2 x)``, NaN at ``x = 0, α = 0``.
    """
    lit = (n_dot_l > 0.0) & (n_dot_h > 0.0)
    x = dr.fmin(dr.select(lit, n_dot_h, 1.0), 1.0)
    return dr.select(lit, k_s * E * dr.power(x, shininess), 0.0)


def blinn_phong(n, v, c, lights, L_a, k_a, k_d, k_s, shininess):
    """The shaded colour ``C`` of a sample (see the module docstring).

    ``lights``: a list of ``(l, E)`` pairs, unit direction towards each light and its
    irradiance (``mi.Color3f``); a Python list, unrolled at trace time.
    """
    C = ambient_term(k_a, c, L_a)
    for l, E in lights:
        n_dot_l = dr.dot(n, l)
        C += diffuse_term(k_d, c, E, n_dot_l)
        C += specular_term(k_s, E, dr.dot(n, half_vector(l, v)), n_dot_l, shininess)
    return C


def shading_normal(gradient, threshold):
    """``(n, valid)``: ``n = -∇v/|∇v|`` and whether ``|∇v| > threshold``.

    The minus sign makes ``n`` point from high values to low, i.e. *out* of a dense
    region (the outward normal of an iso-surface of a density or intensity). Below
    the threshold (and for a zero or non-finite gradient) ``valid`` is False and
    ``n`` is zero, never NaN.
    """
    g2 = dr.squared_norm(gradient)
    valid = (g2 > dr.square(threshold)) & (g2 > 0.0) & dr.isfinite(g2)
    n = -gradient * dr.rsqrt(dr.select(valid, g2, 1.0))
    return dr.select(valid, n, 0.0), valid


def headlight(c, gradient, wo):
    """``c·|n·ω|`` with ``n`` along ``gradient`` and ``ω`` towards the eye: a light at
    the eye, for surfaces of media without shading (``c`` where the gradient is 0)."""
    g2 = dr.squared_norm(gradient)
    cos = dr.abs(dr.dot(gradient, wo)) * dr.rsqrt(dr.select(g2 > 0.0, g2, 1.0))
    return c * dr.select(g2 > 0.0, cos, 1.0)


class BlinnPhongShading(mi.Texture):
    r"""
    .. _shading-blinn_phong:

    Blinn–Phong shading (:monosp:`blinn_phong`)
    -------------------------------------------

    .. pluginparameters::

     * - k_a
       - |float|
       - Ambient coefficient: the ambient term is ``k_a·c·L_a``, with ``L_a`` the
         radiance of the scene's ``constant`` environment. (Default: 0.1)
     * - k_d
       - |float|
       - Diffuse coefficient: ``k_d·c·E·max(n·l, 0)`` per light. (Default: 0.7)
     * - k_s
       - |float|
       - Specular coefficient: ``k_s·E·max(n·h, 0)^α`` per light, zero where
         ``n·l <= 0``. (Default: 0.2)
     * - shininess
       - |float|
       - Specular exponent ``α``, >= 0. (Default: 10)
     * - gradient
       - |string|
       - How a grid's gradient is estimated: ``central`` differences, six lookups
         per shaded sample (default), or ``forward`` differences from the sample's
         own value, three lookups: faster, first order (see docs/shading.md for the
         measured normal error). Volumes with an analytic gradient ignore it.
     * - gradient_threshold
       - |float|
       - A sample whose gradient magnitude ``|∇v|`` (value units per world unit)
         is at most this is left unshaded: it keeps its classified colour ``c``.
         >= 0. (Default: 1e-3)

    Shades a sample of a mitvol medium: the medium nests it as
    ``<texture type="blinn_phong" name="shading">`` and calls :meth:`shade` with the
    sample's colour, the gradient of its field and the marcher's
    :class:`~mitvol.media.EAContext`, whose ``lights``
    (:class:`~mitvol.shading.lights.SceneLights`) are the scene's ``directional``,
    ``point`` and ``spot`` emitters and its ``constant`` environment. The shading is
    *local*: lights are not attenuated by the volume (no shadows).

    It is a Mitsuba texture in name only, as mitvol's transfer functions are: that is
    what lets a medium's XML nest it (the parser checks a nested object's type
    against its tag). A phase function would read better but Mitsuba's ``Medium``
    base class adopts any nested phase function as the medium's own. Evaluated as
    a texture it refuses.

    All coefficients are in ``mi.traverse`` and can change between renders without
    a new kernel; ``k_a``, ``k_d``, ``k_s`` and ``shininess`` are differentiable
    (``gradient_threshold`` is not: it only decides which samples are shaded).

    .. tabs::

        .. code-tab:: xml

            <texture type="blinn_phong" name="shading">
                <float name="k_a" value="0.1"/>
                <float name="k_d" value="0.7"/>
                <float name="k_s" value="0.2"/>
                <float name="shininess" value="10"/>
            </texture>
    """

    PARAMETERS = {"k_a": 0.1, "k_d": 0.7, "k_s": 0.2, "shininess": 10.0, "gradient_threshold": 1e-3}

    GRADIENTS = ("central", "forward")

    def __init__(self, props: mi.Properties):
        super().__init__(props)
        self._id = props.id()
        self.gradient = props.get("gradient", "central")
        if self.gradient not in self.GRADIENTS:
            raise ValueError(f'blinn_phong: gradient = "{self.gradient}" is invalid: expected one of {self.GRADIENTS}')
        for name, default in self.PARAMETERS.items():
            value = self._check(name, props.get(name, default))
            setattr(self, name, mi.Float(value))
        self._make_opaque()

    @staticmethod
    def _check(name, value):
        value = float(value)
        if not (value >= 0.0 and value < float("inf")):
            raise ValueError(f"blinn_phong: {name} = {value} is invalid: expected a finite value >= 0")
        return value

    def _make_opaque(self):
        # Values written by params.update() are literals: opaque, or each new value
        # would compile a new kernel.
        dr.make_opaque(*[getattr(self, name) for name in self.PARAMETERS])

    #: The coefficients a fit may move: the shaded colour is linear in k_a, k_d, k_s
    #: and smooth in the shininess. The threshold only decides which samples are shaded.
    DIFFERENTIABLE = ("k_a", "k_d", "k_s", "shininess")

    def traverse(self, cb):
        for name in self.PARAMETERS:
            flag = mi.ParamFlags.Differentiable if name in self.DIFFERENTIABLE else mi.ParamFlags.NonDifferentiable
            cb.put(name, getattr(self, name), flag)

    def parameters_changed(self, keys):
        for name in self.PARAMETERS:
            if name in keys:
                self._check(name, dr.slice(getattr(self, name)))
        self._make_opaque()

    # ------------------------------------------------------------------ shading

    def coefficients(self):
        """``(k_a, k_d, k_s, shininess)``: the differentiable coefficients."""
        return tuple(getattr(self, name) for name in self.DIFFERENTIABLE)

    def shade(self, c, gradient, p, ctx, active=True):
        """Shaded colour of samples at world points ``p`` with classified colour ``c``
        (``mi.Color3f``) and field gradient ``gradient`` (world units); ``ctx`` is the
        marcher's :class:`~mitvol.media.EAContext`. Unshaded samples (gradient at or
        below the threshold) keep ``c``."""
        n, valid = shading_normal(gradient, self.gradient_threshold)
        lights = ctx.lights
        L_a = mi.Color3f(0.0) if lights is None else lights.ambient(ctx.wavelengths, active)
        incident = [] if lights is None else lights.incident(p, ctx.wavelengths, active & valid)
        C = blinn_phong(n, ctx.wo, c, incident, L_a,
                        self.k_a, self.k_d, self.k_s, self.shininess)
        return dr.select(valid, C, c)

    # ------------------------------------------------------------------ not a texture

    def _refuse(self, *args, **kwargs):
        raise RuntimeError("blinn_phong: this is a shading model for mitvol's media (nested as "
                           "<texture type=\"blinn_phong\" name=\"shading\">), not a texture to evaluate")

    eval = eval_1 = eval_3 = sample_spectrum = _refuse

    def id(self):
        return self._id

    def to_string(self):
        values = ", ".join(f"{name}={float(dr.slice(getattr(self, name)))}" for name in self.PARAMETERS)
        return f"BlinnPhongShading[{values}]"


mi.register_texture("blinn_phong", lambda props: BlinnPhongShading(props))
